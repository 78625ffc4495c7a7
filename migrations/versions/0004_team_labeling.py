"""team labeling: blind mode and consensus rule per dataset, label actions (what undo takes back)

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-17
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    # Existing datasets become blind for labelers too: the default protects labels given from now on.
    op.add_column("datasets", sa.Column("blind_labeling", sa.Boolean(), server_default=sa.true(), nullable=False))
    op.add_column("datasets", sa.Column("label_consensus", sa.String(length=16), server_default="latest",
                                        nullable=False))
    op.create_table(
        "label_actions",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("dataset_id", sa.Integer(), nullable=False),
        sa.Column("labeler", sa.String(length=100), nullable=False),
        sa.Column("kind", sa.String(length=16), nullable=False),
        sa.Column("undoes", sa.Integer(), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(["dataset_id"], ["datasets.id"], name=op.f("fk_label_actions_dataset_id_datasets"),
                                ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["undoes"], ["label_actions.id"], name=op.f("fk_label_actions_undoes_label_actions"),
                                ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_label_actions")),
        sa.UniqueConstraint("undoes", name=op.f("uq_label_actions_undoes")),
        sqlite_autoincrement=True,
    )
    op.create_index(op.f("ix_label_actions_dataset_id"), "label_actions", ["dataset_id"])
    # A plain column: SQLite adds no foreign key to an existing table without rebuilding it (see the model).
    op.add_column("label_events", sa.Column("action_id", sa.Integer(), nullable=True))
    op.create_index(op.f("ix_label_events_action_id"), "label_events", ["action_id"])


def downgrade() -> None:
    op.drop_index(op.f("ix_label_events_action_id"), table_name="label_events")
    with op.batch_alter_table("label_events") as batch:
        batch.drop_column("action_id")
    op.drop_table("label_actions")
    with op.batch_alter_table("datasets") as batch:
        batch.drop_column("label_consensus")
        batch.drop_column("blind_labeling")
