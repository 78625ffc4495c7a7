"""policy jobs: the job kind `policy` (BC-RNN trained on a selection and rolled out in robosuite)

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-17
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None

CHECK = "ck_jobs_job_kind"
OLD_KINDS = ("train", "score", "export", "recording", "video", "sample")
NEW_KINDS = (*OLD_KINDS, "policy")


def _in(values: tuple[str, ...]) -> str:
    return f"kind IN ({', '.join(repr(v) for v in values)})"


def _set_kinds(old: tuple[str, ...], new: tuple[str, ...]) -> None:
    bind = op.get_bind()
    if bind.dialect.name != "sqlite":
        op.drop_constraint(op.f(CHECK), "jobs", type_="check")
        op.create_check_constraint(op.f(CHECK), "jobs", _in(new))
        return
    # As 0005 and 0006: SQLite changes a CHECK only by rebuilding the table, which with foreign keys on would
    # cascade into every ranking and job that points at `jobs`; the constraint's text changes in place instead
    # (SQLite's ALTER TABLE, section 7), which leaves the stored rows valid either way round once no policy job
    # is left.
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
    op.execute("DELETE FROM jobs WHERE kind = 'policy'")
    _set_kinds(NEW_KINDS, OLD_KINDS)
