"""App-wide dependencies (settings, blob store, dataset usage checks), swappable per app in tests."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from server.blobstore import BlobStore
from server.datasets.service import UsageCheck
from server.settings import Settings


def get_settings_dep(request: Request) -> Settings:
    return request.app.state.settings


def get_blobs(request: Request) -> BlobStore:
    return request.app.state.blobs


def get_usage_checks(request: Request) -> list[UsageCheck]:
    return request.app.state.dataset_usage_checks


SettingsDep = Annotated[Settings, Depends(get_settings_dep)]
BlobsDep = Annotated[BlobStore, Depends(get_blobs)]
UsageChecksDep = Annotated[list[UsageCheck], Depends(get_usage_checks)]
