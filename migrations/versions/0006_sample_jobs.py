"""sample jobs: the job kind `sample` (the sample dataset made on the server), and jobs without a dataset

A sample job makes a dataset rather than reading one, so `jobs.dataset_id` may be NULL from here on.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-17
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from migrations.jobs_table import CHECK, kinds_in, rewrite_sqlite_jobs

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None

OLD_KINDS = ("train", "score", "export", "recording", "video")
NEW_KINDS = (*OLD_KINDS, "sample")
# The column's line as SQLAlchemy wrote it in 0002; the tab keeps `target_dataset_id INTEGER,` from matching.
REQUIRED = "\tdataset_id INTEGER NOT NULL,"
OPTIONAL = "\tdataset_id INTEGER,"


def upgrade() -> None:
    if op.get_bind().dialect.name == "sqlite":
        rewrite_sqlite_jobs([(kinds_in(OLD_KINDS), kinds_in(NEW_KINDS)), (REQUIRED, OPTIONAL)])
        return
    op.drop_constraint(op.f(CHECK), "jobs", type_="check")
    op.create_check_constraint(op.f(CHECK), "jobs", kinds_in(NEW_KINDS))
    op.alter_column("jobs", "dataset_id", existing_type=sa.Integer(), nullable=True)


def downgrade() -> None:
    op.execute("DELETE FROM jobs WHERE kind = 'sample'")
    bind = op.get_bind()
    left = bind.execute(sa.text("SELECT count(*) FROM jobs WHERE dataset_id IS NULL")).scalar_one()
    if left:  # restoring NOT NULL over such rows would leave SQLite's table contradicting its definition
        raise RuntimeError(f"jobs: {left} job(s) of other kinds have no dataset; 0005 cannot hold them")
    if bind.dialect.name == "sqlite":
        rewrite_sqlite_jobs([(kinds_in(NEW_KINDS), kinds_in(OLD_KINDS)), (OPTIONAL, REQUIRED)])
        return
    op.alter_column("jobs", "dataset_id", existing_type=sa.Integer(), nullable=False)
    op.drop_constraint(op.f(CHECK), "jobs", type_="check")
    op.create_check_constraint(op.f(CHECK), "jobs", kinds_in(OLD_KINDS))
