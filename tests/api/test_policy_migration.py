"""Migration 0007: the job kind `policy` is allowed from it on, and its downgrade deletes policy jobs only."""

from __future__ import annotations

from pathlib import Path

import pytest
import sqlalchemy as sa

from server import migrate
from server.db import make_engine


@pytest.fixture(params=["sqlite", "postgresql"])
def empty_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'empty.db'}"
    return request.getfixturevalue("pg_schema")


def _insert_job(connection: sa.Connection, kind: str) -> None:
    connection.execute(sa.text(
        "INSERT INTO jobs (kind, status, dataset_id, parameters, progress, message, attempts, created_by, created_at) "
        "VALUES (:kind, 'queued', 1, '{}', 0, 'queued', 0, 'root', CURRENT_TIMESTAMP)"), {"kind": kind})


def _kinds(engine: sa.Engine) -> list[str]:
    with engine.connect() as connection:
        return list(connection.execute(sa.text("SELECT kind FROM jobs ORDER BY id")).scalars())


def test_0007_allows_policy_jobs_and_its_downgrade_deletes_only_them(empty_url: str) -> None:
    engine = make_engine(empty_url)
    try:
        migrate.upgrade(engine, "0006")
        with engine.begin() as connection:
            connection.execute(sa.text(
                "INSERT INTO datasets (name, sha256, size_bytes, blob_key, num_demos, total_steps, obs_keys, "
                "created_at, created_by) VALUES ('d', :sha, 1, 'k', 0, 0, '{}', CURRENT_TIMESTAMP, 'root')"),
                {"sha": "0" * 64})
            _insert_job(connection, "export")
        with pytest.raises(sa.exc.IntegrityError), engine.begin() as connection:
            _insert_job(connection, "policy")

        migrate.upgrade(engine, "0007")
        with engine.begin() as connection:
            _insert_job(connection, "policy")
        with pytest.raises(sa.exc.IntegrityError), engine.begin() as connection:
            _insert_job(connection, "bogus")  # the CHECK still names every kind
        assert _kinds(engine) == ["export", "policy"]

        migrate.downgrade(engine, "0006")
        assert migrate.current_revision(engine) == "0006" and _kinds(engine) == ["export"]
        with pytest.raises(sa.exc.IntegrityError), engine.begin() as connection:
            _insert_job(connection, "policy")
        if empty_url.startswith("sqlite"):
            with engine.connect() as connection:
                assert connection.execute(sa.text("PRAGMA integrity_check")).scalar_one() == "ok"
        migrate.upgrade(engine, "0007")  # and up again
        assert migrate.current_revision(engine) == "0007"
    finally:
        engine.dispose()
