"""sample jobs: the job kind `sample` (the sample dataset made on the server), and jobs without a dataset

A sample job makes a dataset rather than reading one, so `jobs.dataset_id` may be NULL from here on.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-17
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None

CHECK = "ck_jobs_job_kind"
OLD_KINDS = ("train", "score", "export", "recording", "video")
NEW_KINDS = (*OLD_KINDS, "sample")
# The column's line as SQLAlchemy wrote it in 0002; the tab keeps `target_dataset_id INTEGER,` from matching.
REQUIRED = "\tdataset_id INTEGER NOT NULL,"
OPTIONAL = "\tdataset_id INTEGER,"


def _in(values: tuple[str, ...]) -> str:
    return f"kind IN ({', '.join(repr(v) for v in values)})"


def _rewrite_sqlite(replacements: list[tuple[str, str]]) -> None:
    """Change the text of `jobs`' definition in place, the way SQLite's documentation gives for changes that
    leave the stored rows valid (ALTER TABLE, section 7: removing CHECK or NOT NULL constraints among them).
    Rebuilding the table instead would, with foreign keys on, cascade into every ranking that points at it."""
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


def upgrade() -> None:
    if op.get_bind().dialect.name == "sqlite":
        _rewrite_sqlite([(_in(OLD_KINDS), _in(NEW_KINDS)), (REQUIRED, OPTIONAL)])
        return
    op.drop_constraint(op.f(CHECK), "jobs", type_="check")
    op.create_check_constraint(op.f(CHECK), "jobs", _in(NEW_KINDS))
    op.alter_column("jobs", "dataset_id", existing_type=sa.Integer(), nullable=True)


def downgrade() -> None:
    op.execute("DELETE FROM jobs WHERE kind = 'sample'")
    bind = op.get_bind()
    left = bind.execute(sa.text("SELECT count(*) FROM jobs WHERE dataset_id IS NULL")).scalar_one()
    if left:  # restoring NOT NULL over such rows would leave SQLite's table contradicting its definition
        raise RuntimeError(f"jobs: {left} job(s) of other kinds have no dataset; 0005 cannot hold them")
    if bind.dialect.name == "sqlite":
        _rewrite_sqlite([(_in(NEW_KINDS), _in(OLD_KINDS)), (OPTIONAL, REQUIRED)])
        return
    op.alter_column("jobs", "dataset_id", existing_type=sa.Integer(), nullable=False)
    op.drop_constraint(op.f(CHECK), "jobs", type_="check")
    op.create_check_constraint(op.f(CHECK), "jobs", _in(OLD_KINDS))
