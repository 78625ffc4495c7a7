"""policy jobs: the job kind `policy` (BC-RNN trained on a selection and rolled out in robosuite)

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-17
"""

from __future__ import annotations

from alembic import op

from migrations.jobs_table import set_job_kinds

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None

OLD_KINDS = ("train", "score", "export", "recording", "video", "sample")
NEW_KINDS = (*OLD_KINDS, "policy")


def upgrade() -> None:
    set_job_kinds(OLD_KINDS, NEW_KINDS)


def downgrade() -> None:
    op.execute("DELETE FROM jobs WHERE kind = 'policy'")
    set_job_kinds(NEW_KINDS, OLD_KINDS)
