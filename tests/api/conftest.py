"""Fixtures for the service tests: the same test bodies run against SQLite and PostgreSQL.

Each backend is migrated once per session (SQLite: a template file copied per test; PostgreSQL: a schema of
its own, emptied before each test), so every test starts from an empty, fully migrated database. The
PostgreSQL URL comes from DISCERN_TEST_POSTGRES_URL; when that server is unreachable the PostgreSQL tests
fail rather than skip, since CI provides it.
"""

from __future__ import annotations

import os
import secrets
import shutil
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import sqlalchemy as sa
from fastapi import FastAPI
from fastapi.testclient import TestClient
from moto.server import ThreadedMotoServer

from server import migrate
from server.app import create_app
from server.auth.service import create_token
from server.db import Database, make_engine
from server.jobs.runner import JobRunner
from server.models import Base, Role
from server.settings import Settings
from tests.mh_layout import set_mh_masks
from worker.demofile import DemoWriter

DEFAULT_PG_URL = "postgresql+psycopg://postgres@127.0.0.1:5432/test"
PG_URL = os.environ.get("DISCERN_TEST_POSTGRES_URL", DEFAULT_PG_URL)
BACKENDS = ["sqlite", "postgresql"]


def with_search_path(url: str, schema: str) -> str:
    """The URL with libpq's search_path option, so everything (alembic_version too) lands in schema."""
    parsed = sa.make_url(url)
    return parsed.update_query_dict({"options": f"-csearch_path={schema}"}).render_as_string(hide_password=False)


@pytest.fixture(scope="session")
def pg_server() -> Iterator[sa.Engine]:
    engine = make_engine(PG_URL)
    try:
        with engine.connect() as connection:
            connection.execute(sa.text("SELECT 1"))
    except Exception as exc:  # noqa: BLE001 - any failure to connect means the same thing here
        engine.dispose()
        pytest.fail(f"PostgreSQL at {sa.make_url(PG_URL).render_as_string()} is unreachable ({exc}); "
                    "start it or point DISCERN_TEST_POSTGRES_URL at one")
    yield engine
    engine.dispose()


@pytest.fixture
def pg_schema(pg_server: sa.Engine) -> Iterator[str]:
    """A fresh, empty schema (no migrations applied), dropped afterwards; yields its URL."""
    name = f"discern_t_{secrets.token_hex(4)}"
    with pg_server.begin() as connection:
        connection.execute(sa.text(f'CREATE SCHEMA "{name}"'))
    yield with_search_path(PG_URL, name)
    with pg_server.begin() as connection:
        connection.execute(sa.text(f'DROP SCHEMA "{name}" CASCADE'))


@pytest.fixture(scope="session")
def _pg_migrated(pg_server: sa.Engine) -> Iterator[str]:
    name = f"discern_s_{secrets.token_hex(4)}"
    with pg_server.begin() as connection:
        connection.execute(sa.text(f'CREATE SCHEMA "{name}"'))
    url = with_search_path(PG_URL, name)
    engine = make_engine(url)
    migrate.upgrade(engine)
    engine.dispose()
    yield url
    with pg_server.begin() as connection:
        connection.execute(sa.text(f'DROP SCHEMA "{name}" CASCADE'))


@pytest.fixture(scope="session")
def _sqlite_template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("sqlite") / "template.db"
    engine = make_engine(f"sqlite:///{path}")
    migrate.upgrade(engine)
    with engine.connect() as connection:
        connection.exec_driver_sql("PRAGMA wal_checkpoint(TRUNCATE)")
    engine.dispose()
    return path


@pytest.fixture(params=BACKENDS)
def database_url(request: pytest.FixtureRequest, tmp_path: Path) -> str:
    """An empty, migrated database of each backend."""
    if request.param == "sqlite":
        target = tmp_path / "discern.db"
        shutil.copyfile(request.getfixturevalue("_sqlite_template"), target)
        return f"sqlite:///{target}"
    url = request.getfixturevalue("_pg_migrated")
    engine = make_engine(url)
    tables = ", ".join(f'"{t.name}"' for t in Base.metadata.sorted_tables)
    with engine.begin() as connection:
        connection.execute(sa.text(f"TRUNCATE {tables} RESTART IDENTITY CASCADE"))
    engine.dispose()
    return url


def make_settings(tmp_path: Path, database_url: str, **overrides: Any) -> Settings:
    # No label check unless a test asks for one (api_running_jobs does): its folds are extra fits in every job.
    values: dict[str, Any] = {"data_dir": tmp_path / "data", "database_url": database_url,
                              "auto_migrate": False, "auth_enabled": True, "agreement_folds": 0}
    values.update(overrides)
    return Settings(_env_file=None, **values)


@dataclass
class Api:
    """A test client plus the things tests look at: tokens, the database, the blob store."""

    app: FastAPI
    client: TestClient
    settings: Settings
    admin: dict[str, str] = field(default_factory=dict)
    labeler: dict[str, str] = field(default_factory=dict)

    @property
    def database(self) -> Database:
        return self.app.state.database

    def token(self, name: str, role: str) -> dict[str, str]:
        with self.database.transaction() as session:
            _, value = create_token(session, name, Role(role))
        return {"Authorization": f"Bearer {value}"}

    def upload(self, path: Path, name: str | None = None, *, multipart: bool = False) -> dict[str, Any]:
        response = self.upload_response(path, name, multipart=multipart)
        assert response.status_code in (200, 201), response.text
        return response.json()

    def upload_response(self, path: Path, name: str | None = None, *, multipart: bool = False):  # type: ignore[no-untyped-def]
        data = Path(path).read_bytes()
        if multipart:
            return self.client.post("/api/v1/datasets", headers=self.admin,
                                    files={"file": (name or Path(path).name, data, "application/x-hdf5")})
        return self.client.post("/api/v1/datasets", params={"name": name or Path(path).name}, content=data,
                                headers={**self.admin, "Content-Type": "application/x-hdf5"})

    def run_jobs_here(self) -> Any:
        """The app's queue with a JobRunner bound to it, so `queue.run_pending()` runs the queued jobs (and the
        ones they queue) in this process, one after another, instead of a worker doing it."""
        queue = self.app.state.queue
        queue.bind(JobRunner(self.database, self.app.state.blobs, self.settings, enqueue=queue.enqueue))
        return queue

    def snapshot(self) -> dict[str, Any]:
        """Every row of every table, the blob keys and the staging folder: what bad input must not change."""
        with self.database.engine.connect() as connection:
            rows = {
                table.name: sorted(map(repr, connection.execute(sa.select(table)).all()))
                for table in Base.metadata.sorted_tables
            }
        staging = self.settings.upload_dir
        return {
            "rows": rows,
            "blobs": self.app.state.blobs.keys(),
            "staging": sorted(p.name for p in staging.iterdir()) if staging.exists() else [],
        }


def start_api(settings: Settings, **app_kwargs: Any) -> Api:
    app = create_app(settings, **app_kwargs)
    api = Api(app=app, client=TestClient(app), settings=settings)
    api.admin = api.token("root", "admin")
    api.labeler = api.token("lena", "labeler")
    return api


@pytest.fixture
def api_running_jobs(tmp_path: Path, database_url: str) -> Iterator[Api]:
    """An API whose jobs run in this process (`Api.run_jobs_here`), with the server's default label check and
    without recordings of its rankings."""
    api = start_api(make_settings(tmp_path, database_url, record_rankings=False,
                                  agreement_folds=Settings.model_fields["agreement_folds"].default))
    api.run_jobs_here()
    yield api
    api.client.close()
    api.database.dispose()


@pytest.fixture
def api(tmp_path: Path, database_url: str) -> Iterator[Api]:
    api = start_api(make_settings(tmp_path, database_url))
    yield api
    api.client.close()
    api.database.dispose()


# --------------------------------------------------------------------------- files


def write_demo_file(path: Path, n_demos: int = 12, *, seed: int = 0) -> Path:
    """A small robomimic file with the MH layout's filter keys: quality sets, operators, known/unknown split."""
    rng = np.random.default_rng(seed)
    with DemoWriter(path, {"env_name": "Lift", "type": 1, "env_kwargs": {}}) as writer:
        for i in range(n_demos):
            steps = 20 + 3 * i
            pos = rng.normal(size=(steps, 3))
            if i == 1:
                pos[0, 0] = np.nan  # a gap in a recording; the API must still return valid JSON
            writer.add_demo(
                {"robot0_eef_pos": pos, "object": rng.normal(size=(steps, 10)),
                 "agentview_image": rng.integers(0, 255, size=(steps, 8, 8, 3), dtype=np.uint8)},
                rng.uniform(-1, 1, size=(steps, 7)),
                rewards=np.zeros(steps), dones=np.r_[np.zeros(steps - 1), 1.0],
                states=rng.normal(size=(steps, 5)),
            )
        set_mh_masks(writer, writer.demo_names)
    return path


@pytest.fixture(scope="session")
def demo_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """12 demos (demo_0..demo_11, lengths 20..53): better 0-3, okay 4-7, worse 8-11, two operators each."""
    return write_demo_file(tmp_path_factory.mktemp("files") / "small_mh.hdf5")


@pytest.fixture(scope="session")
def other_demo_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_demo_file(tmp_path_factory.mktemp("files") / "other_mh.hdf5", n_demos=6, seed=1)


# --------------------------------------------------------------------------- S3


S3_CREDENTIALS = {"s3_access_key_id": "discern-test", "s3_secret_access_key": "discern-test-secret",
                  "s3_region": "us-east-1"}


@pytest.fixture(scope="module")
def s3_endpoint() -> Iterator[str]:
    """moto's S3 server on a free local port, for the S3 blob store tests."""
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    yield f"http://{host}:{port}"
    server.stop()
