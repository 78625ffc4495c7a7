"""video jobs: the job kind `video` (an MP4 of each of a dataset's demos, cached in the blob store)

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-17
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None

CHECK = "ck_jobs_job_kind"
OLD_KINDS = ("train", "score", "export", "recording")
NEW_KINDS = (*OLD_KINDS, "video")


def _in(values: tuple[str, ...]) -> str:
    return f"kind IN ({', '.join(repr(v) for v in values)})"


def _set_kinds(old: tuple[str, ...], new: tuple[str, ...]) -> None:
    bind = op.get_bind()
    if bind.dialect.name != "sqlite":
        op.drop_constraint(op.f(CHECK), "jobs", type_="check")
        op.create_check_constraint(op.f(CHECK), "jobs", _in(new))
        return
    # SQLite changes a CHECK only by rebuilding the table, and dropping `jobs` with foreign keys on would
    # cascade into every ranking and job that points at it. The constraint's text changes instead, the way
    # SQLite's documentation gives for changes that leave the stored rows as they are (ALTER TABLE, section 7).
    sql = bind.execute(sa.text("SELECT sql FROM sqlite_master WHERE type = 'table' AND name = 'jobs'")).scalar_one()
    if sql.count(_in(old)) != 1:
        raise RuntimeError(f"jobs: expected one CHECK ({_in(old)}), the table reads: {sql}")
    version = bind.execute(sa.text("PRAGMA schema_version")).scalar_one()
    bind.execute(sa.text("PRAGMA writable_schema = ON"))
    bind.execute(sa.text("UPDATE sqlite_master SET sql = :sql WHERE type = 'table' AND name = 'jobs'"),
                 {"sql": sql.replace(_in(old), _in(new))})
    bind.execute(sa.text(f"PRAGMA schema_version = {int(version) + 1}"))
    bind.execute(sa.text("PRAGMA writable_schema = OFF"))


def upgrade() -> None:
    _set_kinds(OLD_KINDS, NEW_KINDS)


def downgrade() -> None:
    op.execute("DELETE FROM jobs WHERE kind = 'video'")
    _set_kinds(NEW_KINDS, OLD_KINDS)
