"""suggested scores: a dataset's demos ordered by a label-free method, computed once

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-16
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "suggested_scores",
        sa.Column("dataset_id", sa.Integer(), nullable=False),
        sa.Column("method", sa.String(length=32), nullable=False),
        sa.Column("demo_id", sa.Integer(), nullable=False),
        sa.Column("rank", sa.Integer(), nullable=False),
        sa.Column("score", sa.Float(), nullable=True),
        sa.Column("problem", sa.String(length=500), nullable=True),
        sa.ForeignKeyConstraint(["dataset_id"], ["datasets.id"], name=op.f("fk_suggested_scores_dataset_id_datasets"),
                                ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["demo_id"], ["demos.id"], name=op.f("fk_suggested_scores_demo_id_demos"),
                                ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("dataset_id", "method", "demo_id", name=op.f("pk_suggested_scores")),
        sa.UniqueConstraint("dataset_id", "method", "rank", name="uq_suggested_scores_dataset_id_method_rank"),
    )
    op.create_index(op.f("ix_suggested_scores_demo_id"), "suggested_scores", ["demo_id"])


def downgrade() -> None:
    op.drop_table("suggested_scores")
