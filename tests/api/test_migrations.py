"""The schema exists only through migrations: they must build exactly what the models describe."""

from __future__ import annotations

import json

import pytest
import sqlalchemy as sa
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from typer.testing import CliRunner

from server import migrate
from server.app import create_app
from server.db import make_engine
from server.migrate import SchemaOutOfDate
from server.models import Base
from tests.api.conftest import make_settings


@pytest.fixture(params=["sqlite", "postgresql"])
def empty_url(request: pytest.FixtureRequest, tmp_path) -> str:
    """A database with nothing in it."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'empty.db'}"
    return request.getfixturevalue("pg_schema")


def _shape(engine: sa.Engine) -> dict:
    """Tables, columns, keys, indexes and named constraints as the database reports them."""
    inspector = sa.inspect(engine)
    shape = {}
    for table in sorted(inspector.get_table_names()):
        if table in ("alembic_version", "sqlite_sequence"):
            continue
        shape[table] = {
            "columns": [(c["name"], str(c["type"]), c["nullable"]) for c in inspector.get_columns(table)],
            "pk": inspector.get_pk_constraint(table)["constrained_columns"],
            "fks": sorted((fk["name"], tuple(fk["constrained_columns"]), fk["referred_table"],
                           fk["options"].get("ondelete")) for fk in inspector.get_foreign_keys(table)),
            "indexes": sorted((i["name"], tuple(i["column_names"]), bool(i["unique"]))
                              for i in inspector.get_indexes(table)),
            "unique": sorted((u["name"], tuple(u["column_names"])) for u in inspector.get_unique_constraints(table)),
            "checks": sorted(c["name"] for c in inspector.get_check_constraints(table)),
        }
    return shape


def test_migrations_match_the_models(empty_url, tmp_path, request) -> None:
    engine = make_engine(empty_url)
    try:
        migrate.upgrade(engine)
        with engine.connect() as connection:
            diff = compare_metadata(MigrationContext.configure(connection), Base.metadata)
        assert diff == [], f"models and migrations disagree; add a migration: {diff}"
        migrated = _shape(engine)
        assert migrate.current_revision(engine) == migrate.head_revision()
    finally:
        engine.dispose()

    # What create_all would build from the models, on the same backend, must look the same.
    if empty_url.startswith("sqlite"):
        reference_url = f"sqlite:///{tmp_path / 'reference.db'}"
    else:
        reference_url = request.getfixturevalue("pg_schema")
    reference = make_engine(reference_url)
    try:
        Base.metadata.create_all(reference)
        assert _shape(reference) == migrated
    finally:
        reference.dispose()


def test_downgrade_to_base_removes_every_table(empty_url) -> None:
    engine = make_engine(empty_url)
    try:
        migrate.upgrade(engine)
        migrate.downgrade(engine, "base")
        assert set(sa.inspect(engine).get_table_names()) <= {"alembic_version", "sqlite_sequence"}
        assert migrate.current_revision(engine) is None
        migrate.upgrade(engine)  # and back
        assert migrate.current_revision(engine) == migrate.head_revision()
    finally:
        engine.dispose()


def test_embedded_sqlite_migrates_at_start(tmp_path) -> None:
    settings = make_settings(tmp_path, None, auto_migrate=None)  # the embedded default
    app = create_app(settings)
    try:
        assert (tmp_path / "data" / "discern.db").is_file()
        assert migrate.current_revision(app.state.database.engine) == migrate.head_revision()
    finally:
        app.state.database.dispose()


def test_postgresql_is_not_migrated_implicitly(pg_schema, tmp_path, monkeypatch) -> None:
    settings = make_settings(tmp_path, pg_schema, auto_migrate=None)
    with pytest.raises(SchemaOutOfDate, match=r"has no Discern schema.*run `discern db upgrade`"):
        create_app(settings)

    from server.cli import app as cli
    from server.settings import get_settings

    monkeypatch.setenv("DISCERN_DATABASE_URL", pg_schema)
    monkeypatch.setenv("DISCERN_DATA_DIR", str(tmp_path / "data"))
    get_settings.cache_clear()
    try:
        runner = CliRunner()
        refused = runner.invoke(cli, ["token", "create", "--name", "x"])
        assert refused.exit_code == 2
        assert "discern db upgrade" in refused.output
        result = runner.invoke(cli, ["db", "upgrade"])
        assert result.exit_code == 0, result.output
        assert f"empty -> {migrate.head_revision()}" in result.output
        again = runner.invoke(cli, ["db", "upgrade"])
        assert "already at" in again.output
        current = runner.invoke(cli, ["db", "current"])
        assert f"current: {migrate.head_revision()}" in current.stdout
    finally:
        get_settings.cache_clear()
    app = create_app(settings)  # now it starts
    app.state.database.dispose()


def _insert_job(connection: sa.Connection, kind: str, dataset_id: int | None) -> None:
    connection.execute(sa.text(
        "INSERT INTO jobs (kind, status, dataset_id, parameters, progress, message, attempts, created_by, created_at) "
        "VALUES (:kind, 'queued', :dataset_id, '{}', 0, 'queued', 0, 'root', CURRENT_TIMESTAMP)"),
        {"kind": kind, "dataset_id": dataset_id})


def _jobs(engine: sa.Engine) -> list[tuple[str, int | None]]:
    with engine.connect() as connection:
        return [tuple(r) for r in connection.execute(sa.text("SELECT kind, dataset_id FROM jobs ORDER BY id"))]


def test_0006_adds_sample_jobs_without_a_dataset_and_takes_them_back(empty_url) -> None:
    """0006: kind `sample` and a NULL dataset_id are allowed; the downgrade deletes sample jobs and forbids both
    again, and refuses (changing nothing) while a job of another kind has no dataset."""
    engine = make_engine(empty_url)
    try:
        migrate.upgrade(engine, "0005")
        with engine.begin() as connection:
            connection.execute(sa.text(
                "INSERT INTO datasets (name, sha256, size_bytes, blob_key, num_demos, total_steps, obs_keys, "
                "created_at, created_by) VALUES ('d', :sha, 1, 'k', 0, 0, '{}', CURRENT_TIMESTAMP, 'root')"),
                {"sha": "0" * 64})
            _insert_job(connection, "video", 1)
        for kind, dataset_id in (("sample", 1), ("video", None)):  # 0005 holds neither
            with pytest.raises(sa.exc.IntegrityError), engine.begin() as connection:
                _insert_job(connection, kind, dataset_id)

        migrate.upgrade(engine, "0006")
        with engine.begin() as connection:
            _insert_job(connection, "sample", None)
        with pytest.raises(sa.exc.IntegrityError), engine.begin() as connection:
            _insert_job(connection, "policy", None)  # the CHECK still names every kind
        assert _jobs(engine) == [("video", 1), ("sample", None)]
        with engine.begin() as connection:
            _insert_job(connection, "export", None)
        with pytest.raises(RuntimeError, match="1 job.*of other kinds have no dataset"):
            migrate.downgrade(engine, "0005")
        assert migrate.current_revision(engine) == "0006"
        assert _jobs(engine) == [("video", 1), ("sample", None), ("export", None)]
        with engine.begin() as connection:
            connection.execute(sa.text("DELETE FROM jobs WHERE kind = 'export'"))

        migrate.downgrade(engine, "0005")
        assert migrate.current_revision(engine) == "0005"
        assert _jobs(engine) == [("video", 1)]
        nullable = {c["name"]: c["nullable"] for c in sa.inspect(engine).get_columns("jobs")}
        assert nullable["dataset_id"] is False
        for kind, dataset_id in (("sample", 1), ("video", None)):
            with pytest.raises(sa.exc.IntegrityError), engine.begin() as connection:
                _insert_job(connection, kind, dataset_id)
        if empty_url.startswith("sqlite"):
            with engine.connect() as connection:
                assert connection.execute(sa.text("PRAGMA integrity_check")).scalar_one() == "ok"
        migrate.upgrade(engine, "0006")  # and up again
        nullable = {c["name"]: c["nullable"] for c in sa.inspect(engine).get_columns("jobs")}
        assert nullable["dataset_id"] is True
    finally:
        engine.dispose()


def test_0010_summarises_the_jobs_already_stored(empty_url) -> None:
    """0010: every stored job gets the summary its answer shows (label snapshot and demos to rank counted), so a
    job submitted before the upgrade answers as it did."""
    engine = make_engine(empty_url)
    parameters = {"labels": {"demo_0": "good", "demo_1": "bad", "demo_2": "good"}, "scope": "unlabeled",
                  "rank_demos": ["demo_3", "demo_4"], "hyperparameters": {"critic_steps": 10}, "config": {"k": 1}}
    try:
        migrate.upgrade(engine, "0009")
        with engine.begin() as connection:
            _insert_job(connection, "sample", None)
            _insert_job(connection, "sample", None)
            connection.execute(sa.text("UPDATE jobs SET parameters = :p WHERE id = 2"), {"p": json.dumps(parameters)})
        migrate.upgrade(engine)
        with engine.connect() as connection:
            stored = [json.loads(s) if isinstance(s, str) else s
                      for s in connection.execute(sa.text("SELECT summary FROM jobs ORDER BY id")).scalars()]
        assert stored == [
            {"scope": None, "config": None, "hyperparameters": {}, "label_counts": None, "demos_to_rank": None},
            {"scope": "unlabeled", "config": {"k": 1}, "hyperparameters": {"critic_steps": 10},
             "label_counts": {"bad": 1, "good": 2}, "demos_to_rank": 2},
        ]
    finally:
        engine.dispose()
