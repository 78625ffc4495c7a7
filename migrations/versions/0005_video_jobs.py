"""video jobs: the job kind `video` (an MP4 of each of a dataset's demos, cached in the blob store)

Revision ID: 0005
Revises: 0004
Create Date: 2026-12-17
"""

from __future__ import annotations

from alembic import op

from migrations.jobs_table import set_job_kinds

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None

OLD_KINDS = ("train", "score", "export", "recording")
NEW_KINDS = (*OLD_KINDS, "video")


def upgrade() -> None:
    set_job_kinds(OLD_KINDS, NEW_KINDS)


def downgrade() -> None:
    op.execute("DELETE FROM jobs WHERE kind = 'video'")
    set_job_kinds(NEW_KINDS, OLD_KINDS)
