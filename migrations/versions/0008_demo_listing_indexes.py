"""demo listing indexes: a page of demos sorted by length, or filtered by label in name order, is read in index
order instead of sorting every demo of the dataset for each page

Revision ID: 0008
Revises: 0007
Create Date: 2026-12-23
"""

from __future__ import annotations

from alembic import op

revision = "0008"
down_revision = "0007"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_index("ix_demos_dataset_id_length_number", "demos", ["dataset_id", "length", "number"])
    # (dataset_id, label) is a prefix of the new one, which also keeps each label's demos in name order.
    op.create_index("ix_demos_dataset_id_label_number", "demos", ["dataset_id", "label", "number"])
    op.drop_index("ix_demos_dataset_id_label", table_name="demos")


def downgrade() -> None:
    op.create_index("ix_demos_dataset_id_label", "demos", ["dataset_id", "label"])
    op.drop_index("ix_demos_dataset_id_label_number", table_name="demos")
    op.drop_index("ix_demos_dataset_id_length_number", table_name="demos")
