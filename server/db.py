"""Engine and sessions. The request's session dependency is the one place that commits and rolls back.

Services only flush; they register work that must follow the transaction's outcome (delete a blob once
the rows are gone, remove a blob stored for rows that were rolled back, later: enqueue a job) with
`after_commit` / `after_rollback`, and the owner of the transaction runs it.
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator, Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any, cast

import anyio
import anyio.to_thread
from fastapi import Depends, Request
from sqlalchemy import Connection, CursorResult, Engine, Result, create_engine, event, make_url
from sqlalchemy.orm import Session, sessionmaker

from server.sqlite_writers import WriterTurn

log = logging.getLogger(__name__)

_AFTER_COMMIT = "discern_after_commit"
_AFTER_ROLLBACK = "discern_after_rollback"
# Execution option read by the SQLite "begin" hook: BEGIN IMMEDIATE takes the write lock up front, so two
# writers queue on busy_timeout instead of one failing with "database is locked" when it upgrades a read.
_SQLITE_BEGIN = "discern_sqlite_begin"
_HOLDS_WRITER = "discern_holds_writer"  # in a DBAPI connection's info: it holds the writer turn
# Connections kept open: more than the requests served at once (DISCERN_MAX_CONCURRENT_REQUESTS, at most 32), so
# a busy API reuses them instead of opening and closing one per request beyond the default five.
POOL_SIZE = 40
WRITE_WAIT_SECONDS = 30.0  # SQLite's busy_timeout: how long a writer waits for the one before it


def rowcount(result: Result[Any]) -> int:
    """The rows an UPDATE or DELETE matched. `Session.execute` is typed to return any `Result`; for those
    statements it is a `CursorResult`, the one that counts them."""
    return cast(CursorResult[Any], result).rowcount


def make_engine(url: str) -> Engine:
    """An engine with the settings each backend needs to behave the same under the service."""
    if url.startswith("sqlite"):
        engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": WRITE_WAIT_SECONDS},
                               pool_size=POOL_SIZE, max_overflow=0, pool_timeout=WRITE_WAIT_SECONDS)
        # Writers queue for their turn (server/sqlite_writers.py). It is taken where SQLite's write lock is
        # (BEGIN IMMEDIATE, at a session's first statement, not when a request's session opens: an upload holds
        # its session while the body streams in) and given back when the connection returns to the pool, which
        # a session's commit or rollback does once SQLite has committed or rolled back.
        database = make_url(url).database
        writer = WriterTurn(Path(f"{database}.writers") if database and database != ":memory:" else None)

        @event.listens_for(engine, "connect")
        def _sqlite_connect(dbapi_connection: Any, _record: Any) -> None:
            # Let SQLAlchemy emit BEGIN itself (pysqlite's own transaction handling defers it past reads).
            dbapi_connection.isolation_level = None
            cursor = dbapi_connection.cursor()
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute("PRAGMA synchronous=NORMAL")
            cursor.execute(f"PRAGMA busy_timeout={int(WRITE_WAIT_SECONDS * 1000)}")
            cursor.close()

        @event.listens_for(engine, "begin")
        def _sqlite_begin(conn: Connection) -> None:
            mode = conn.get_execution_options().get(_SQLITE_BEGIN, "DEFERRED")
            # Past the wait, go on: SQLite's busy_timeout then answers as it would without the queue.
            if mode == "IMMEDIATE" and not conn.info.get(_HOLDS_WRITER) and writer.acquire(
                    timeout=WRITE_WAIT_SECONDS):
                conn.info[_HOLDS_WRITER] = True
            conn.exec_driver_sql(f"BEGIN {mode}")

        def _end_turn(record: Any) -> None:
            if record.info.pop(_HOLDS_WRITER, False):
                writer.release()

        event.listen(engine.pool, "checkin", lambda _dbapi, record: _end_turn(record))
        # A connection found broken is closed without a checkin, and its info is cleared with it.
        event.listen(engine.pool, "invalidate", lambda _dbapi, record, _error: _end_turn(record))

        return engine
    return create_engine(url, pool_pre_ping=True, pool_size=POOL_SIZE, max_overflow=0,
                         pool_timeout=WRITE_WAIT_SECONDS)


def after_commit(session: Session, action: Callable[[], None]) -> None:
    """Run action once the session's transaction has committed (errors are logged, not raised)."""
    session.info.setdefault(_AFTER_COMMIT, []).append(action)


def after_rollback(session: Session, action: Callable[[], None]) -> None:
    """Run action if the session's transaction is rolled back: undo side effects outside SQL."""
    session.info.setdefault(_AFTER_ROLLBACK, []).append(action)


def analyze_after_commit(session: Session, tables: Sequence[type[Any]]) -> None:
    """Once the session's transaction has committed, refresh PostgreSQL's planner statistics of the tables of
    these models: for a bulk insert (an upload's demos, a ranking's rows), as PostgreSQL's manual says
    ("Populating a Database": run ANALYZE afterwards).

    Until autovacuum gets to it (a minute later by default, never where it is off) the planner takes a table
    of 10,000 new demos to hold a few dozen: it sorted every demo page on disk and hash-joined every demo for
    a filter key's page (a page at offset 5,000 sorted by length: 22.9 ms before, 2.1 ms after; a filter
    key's page 5.7 ms and 0.4 ms, `EXPLAIN ANALYZE` once on PostgreSQL 15). SQLite's planner reads no
    statistics unless ANALYZE ran once, and its page queries follow their indexes as they are (a test reads
    their plans), so it is left as it is. Its own short transaction; a failure is logged, not raised."""
    bind = session.get_bind()
    if bind.dialect.name != "postgresql" or not isinstance(bind, Engine):
        return
    engine = bind
    names = ", ".join(engine.dialect.identifier_preparer.quote(model.__tablename__) for model in tables)

    def analyze() -> None:
        with engine.connect() as connection:
            connection.exec_driver_sql(f"ANALYZE {names}")
            connection.commit()

    after_commit(session, analyze)


def _run(session: Session, key: str) -> None:
    actions = session.info.pop(key, [])
    session.info.pop(_AFTER_ROLLBACK if key == _AFTER_COMMIT else _AFTER_COMMIT, None)
    for action in actions:
        try:
            action()
        except Exception:  # the transaction's outcome is settled; a failed follow-up must not hide it
            log.exception("follow-up of a transaction failed")


class Database:
    """One engine and its session factory; the app holds one, tests make one per backend."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.engine = make_engine(url)
        self._sessions = sessionmaker(self.engine, expire_on_commit=False)
        self._write_engine = (
            self.engine.execution_options(**{_SQLITE_BEGIN: "IMMEDIATE"})
            if self.is_sqlite else self.engine
        )
        self._write_sessions = sessionmaker(self._write_engine, expire_on_commit=False)

    @property
    def is_sqlite(self) -> bool:
        return self.engine.dialect.name == "sqlite"

    @contextmanager
    def transaction(self, *, write: bool = True) -> Iterator[Session]:
        """A session whose work commits when the block ends and rolls back if it raises."""
        session = (self._write_sessions if write else self._sessions)()
        try:
            yield session
            session.commit()
        except BaseException:
            session.rollback()
            _run(session, _AFTER_ROLLBACK)
            raise
        else:
            _run(session, _AFTER_COMMIT)
        finally:
            session.close()

    def dispose(self) -> None:
        self.engine.dispose()


async def get_database(request: Request) -> Database:  # app state only: no thread hop (server/deps.py)
    return request.app.state.database


async def get_session(request: Request, database: Annotated[Database, Depends(get_database)]
                      ) -> AsyncIterator[Session]:
    """The request's session: commits after the route returns and before the response is sent.

    `async`, with only the end of the transaction on a thread: making a session does no I/O (it connects at its
    first statement, in the route), and a plain generator cost a thread hop to enter as well as to leave. The end
    runs as FastAPI runs a plain generator's: shielded from cancellation, so a client that goes away cannot leave
    a transaction open, and on a thread of its own beyond the pool's limit, so requests that hold every pool
    thread waiting for a connection cannot stop the one that would give its connection back."""
    transaction = database.transaction(write=request.method not in ("GET", "HEAD", "OPTIONS"))
    session = transaction.__enter__()
    try:
        yield session
    except BaseException as exc:
        with anyio.CancelScope(shield=True):  # rolls back; the exception goes on
            await anyio.to_thread.run_sync(transaction.__exit__, type(exc), exc, exc.__traceback__,
                                           limiter=anyio.CapacityLimiter(1))
        raise
    with anyio.CancelScope(shield=True):  # commits
        await anyio.to_thread.run_sync(transaction.__exit__, None, None, None, limiter=anyio.CapacityLimiter(1))


# scope="function": the exit (commit) runs before the response goes out, so a failed commit is a 500,
# never a 201 for rows that do not exist.
SessionDep = Annotated[Session, Depends(get_session, scope="function")]
DatabaseDep = Annotated[Database, Depends(get_database)]
