"""job summaries: what a job's answer shows of its parameters, stored beside them, so a job's status and the job
list no longer read the label snapshot and the demos to rank (140 KB of JSON for a ranking of 10,000 demos)

Revision ID: 0010
Revises: 0009
Create Date: 2026-12-24
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

from server.models import job_summary

revision = "0010"
down_revision = "0009"
branch_labels = None
depends_on = None

BATCH = 100  # jobs read at a time: each may hold 140 KB of parameters


def upgrade() -> None:
    # ADD COLUMN with a default: SQLite adds it in place (a rebuilt jobs table would cascade into the rankings).
    op.add_column("jobs", sa.Column("summary", sa.JSON(), server_default=sa.text("'{}'"), nullable=False))
    jobs = sa.table("jobs", sa.column("id", sa.Integer), sa.column("parameters", sa.JSON),
                    sa.column("summary", sa.JSON))
    bind = op.get_bind()
    last = 0
    while rows := bind.execute(sa.select(jobs.c.id, jobs.c.parameters).where(jobs.c.id > last)
                               .order_by(jobs.c.id).limit(BATCH)).all():
        for job_id, parameters in rows:
            bind.execute(sa.update(jobs).where(jobs.c.id == job_id).values(summary=job_summary(parameters or {})))
        last = rows[-1][0]


def downgrade() -> None:
    op.drop_column("jobs", "summary")
