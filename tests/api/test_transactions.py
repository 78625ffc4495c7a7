"""One place owns commit and rollback: follow-ups outside SQL (blobs) go with the transaction's outcome."""

from __future__ import annotations

import hashlib
import multiprocessing
import shutil
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path

import pytest
from sqlalchemy import func, make_url, select

from server.auth.service import ANONYMOUS, create_token
from server.blobstore import LocalBlobStore
from server.datasets.service import add_dataset, delete_dataset
from server.datasets.upload import StagedUpload
from server.db import Database, after_commit, after_rollback
from server.models import Dataset, IndexedDemo, Role, Token


class Boom(RuntimeError):
    pass


def _staged(tmp_path, demo_file) -> StagedUpload:
    path = tmp_path / "staged.part"
    shutil.copyfile(demo_file, path)
    return StagedUpload(path=path, name="small", size=path.stat().st_size,
                        sha256=hashlib.sha256(path.read_bytes()).hexdigest())


def _count(database: Database, model) -> int:  # type: ignore[no-untyped-def]
    with database.transaction(write=False) as session:
        return session.scalar(select(func.count()).select_from(model)) or 0


@pytest.fixture
def database(database_url: str):  # type: ignore[no-untyped-def]
    database = Database(database_url)
    yield database
    database.dispose()


def test_hooks_follow_the_outcome(database: Database) -> None:
    calls: list[str] = []
    with database.transaction() as session:
        after_commit(session, lambda: calls.append("commit"))
        after_rollback(session, lambda: calls.append("rollback"))
    assert calls == ["commit"]
    calls.clear()
    with pytest.raises(Boom), database.transaction() as session:
        after_commit(session, lambda: calls.append("commit"))
        after_rollback(session, lambda: calls.append("rollback"))
        raise Boom
    assert calls == ["rollback"]


def test_an_upload_rolled_back_after_storing_leaves_no_blob(database: Database, tmp_path, demo_file) -> None:
    blobs = LocalBlobStore(tmp_path / "blobs")
    with pytest.raises(Boom), database.transaction() as session:
        dataset, created = add_dataset(session, blobs, _staged(tmp_path, demo_file), ANONYMOUS)
        assert created
        assert blobs.keys() == [dataset.blob_key]
        raise Boom  # e.g. the commit fails
    assert blobs.keys() == []
    assert _count(database, Dataset) == _count(database, IndexedDemo) == 0


def test_a_delete_rolled_back_keeps_the_blob(database: Database, tmp_path, demo_file) -> None:
    blobs = LocalBlobStore(tmp_path / "blobs")
    with database.transaction() as session:
        dataset, _ = add_dataset(session, blobs, _staged(tmp_path, demo_file), ANONYMOUS)
    with pytest.raises(Boom), database.transaction() as session:
        delete_dataset(session, blobs, dataset.id, [])
        raise Boom
    assert blobs.keys() == [dataset.blob_key]
    assert _count(database, IndexedDemo) == 12
    with database.transaction() as session:
        delete_dataset(session, blobs, dataset.id, [])
    assert blobs.keys() == []
    assert _count(database, IndexedDemo) == 0


def test_a_duplicate_upload_stores_nothing_new(database: Database, tmp_path, demo_file) -> None:
    blobs = LocalBlobStore(tmp_path / "blobs")
    with database.transaction() as session:
        first, _ = add_dataset(session, blobs, _staged(tmp_path, demo_file), ANONYMOUS)
    staged = _staged(tmp_path, demo_file)
    with database.transaction() as session:
        again, created = add_dataset(session, blobs, staged, ANONYMOUS)
    assert (again.id, created) == (first.id, False)
    assert blobs.keys() == [first.blob_key]
    assert not staged.path.exists()


def _add_token(database: Database, name: str) -> None:
    with database.transaction() as session:
        create_token(session, name, Role.labeler)


def test_writers_take_turns_and_a_failed_one_lets_the_next_in(database: Database) -> None:
    """Sixteen threads writing at once all commit (on SQLite they queue for its one writer); a write that
    fails, and one whose follow-up writes again, leave the way free for the next writer at once."""
    with ThreadPoolExecutor(16) as pool:
        list(pool.map(lambda n: [_add_token(database, f"t{n}-{i}") for i in range(10)], range(16)))
    with database.transaction(write=False) as session:
        assert session.scalar(select(func.count()).select_from(Token)) == 160

    with pytest.raises(Boom), database.transaction() as session:
        create_token(session, "rolled back", Role.labeler)
        raise Boom
    with database.transaction() as session:
        create_token(session, "first", Role.labeler)
        after_commit(session, lambda: _add_token(database, "written by the follow-up"))
    started = time.monotonic()
    with ThreadPoolExecutor(1) as pool:  # another thread, as the next request would be
        pool.submit(_add_token, database, "next").result(timeout=20)
    assert time.monotonic() - started < 5
    with database.transaction(write=False) as session:
        names = set(session.scalars(select(Token.name)))
    assert {"first", "written by the follow-up", "next"} <= names and "rolled back" not in names


def _write_tokens(url: str, prefix: str, count: int) -> None:  # in a process of its own
    database = Database(url)
    try:
        for i in range(count):
            _add_token(database, f"{prefix}-{i}")
    finally:
        database.dispose()


def test_writers_of_several_processes_take_turns(database: Database, database_url: str) -> None:
    """Several API processes (and the worker) write to one SQLite file: each commits all it writes, the
    processes queueing on the lock beside the file (server/sqlite_writers.py) as the threads of one do."""
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(2, mp_context=context) as pool:
        for done in [pool.submit(_write_tokens, database_url, f"p{n}", 40) for n in range(2)]:
            done.result(timeout=120)
    with database.transaction(write=False) as session:
        assert session.scalar(select(func.count()).select_from(Token)) == 80
    if database.is_sqlite:
        assert Path(f"{make_url(database_url).database}.writers").is_file()
