"""Changes to the `jobs` table that several revisions make: its job kinds' CHECK, and its definition on SQLite.

Kept apart from the revisions so each says only what it changes; what is here must never change behaviour,
since every revision that calls it runs it again on a new database.
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

CHECK = "ck_jobs_job_kind"


def kinds_in(values: tuple[str, ...]) -> str:
    """The CHECK's condition for these job kinds, as the revisions write it."""
    return f"kind IN ({', '.join(repr(v) for v in values)})"


def rewrite_sqlite_jobs(replacements: list[tuple[str, str]]) -> None:
    """Change the text of `jobs`' definition in place, the way SQLite's documentation gives for changes that
    leave the stored rows valid (ALTER TABLE, section 7: removing CHECK or NOT NULL constraints among them).
    Rebuilding the table instead would, with foreign keys on, cascade into every ranking that points at it.
    Each `old` text must appear exactly once."""
    bind = op.get_bind()
    sql = bind.execute(sa.text("SELECT sql FROM sqlite_master WHERE type = 'table' AND name = 'jobs'")).scalar_one()
    for old, new in replacements:
        if sql.count(old) != 1:
            raise RuntimeError(f"jobs: expected {old!r} once, the table reads: {sql}")
        sql = sql.replace(old, new)
    version = bind.execute(sa.text("PRAGMA schema_version")).scalar_one()
    bind.execute(sa.text("PRAGMA writable_schema = ON"))
    bind.execute(sa.text("UPDATE sqlite_master SET sql = :sql WHERE type = 'table' AND name = 'jobs'"), {"sql": sql})
    bind.execute(sa.text(f"PRAGMA schema_version = {int(version) + 1}"))
    bind.execute(sa.text("PRAGMA writable_schema = OFF"))


def set_job_kinds(old: tuple[str, ...], new: tuple[str, ...]) -> None:
    """Replace the job kinds' CHECK `old` by `new`: dropped and made again, or on SQLite rewritten in place."""
    if op.get_bind().dialect.name == "sqlite":
        rewrite_sqlite_jobs([(kinds_in(old), kinds_in(new))])
        return
    op.drop_constraint(op.f(CHECK), "jobs", type_="check")
    op.create_check_constraint(op.f(CHECK), "jobs", kinds_in(new))
