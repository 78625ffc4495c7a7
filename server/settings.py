"""Discern's settings, read from the environment (prefix `DISCERN_`) and an optional `.env` file."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="DISCERN_", env_file=".env", extra="ignore")

    data_dir: Path = Path("discern-data")
    """Where the embedded default keeps its files: datasets, generated demos, later the database and blobs."""


@lru_cache
def get_settings() -> Settings:
    return Settings()
