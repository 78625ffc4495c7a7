"""datasets, demos, filter keys, label events, tokens

Revision ID: 0001
Revises:
Create Date: 2026-12-13
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None

LABELS = ("good", "okay", "bad")
ROLES = ("admin", "labeler")


def _label_column(table: str) -> tuple[sa.Column, sa.CheckConstraint]:
    column = sa.Column("label", sa.Enum(*LABELS, name="label", native_enum=False, length=8), nullable=True)
    check = sa.CheckConstraint("label IN ('good', 'okay', 'bad')", name=op.f(f"ck_{table}_label"))
    return column, check


# sqlite_autoincrement: SQLite would otherwise reuse the id of the last row after it is deleted.


def upgrade() -> None:
    op.create_table(
        "datasets",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=255), nullable=False),
        sa.Column("sha256", sa.String(length=64), nullable=False),
        sa.Column("size_bytes", sa.BigInteger(), nullable=False),
        sa.Column("blob_key", sa.String(length=512), nullable=False),
        sa.Column("num_demos", sa.Integer(), nullable=False),
        sa.Column("total_steps", sa.BigInteger(), nullable=False),
        sa.Column("env_name", sa.String(length=255), nullable=True),
        sa.Column("env_args", sa.JSON(), nullable=True),
        sa.Column("obs_keys", sa.JSON(), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("created_by", sa.String(length=100), nullable=False),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_datasets")),
        sa.UniqueConstraint("sha256", name=op.f("uq_datasets_sha256")),
        sqlite_autoincrement=True,
    )
    op.create_table(
        "tokens",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=100), nullable=False),
        sa.Column("role", sa.Enum(*ROLES, name="role", native_enum=False, length=16), nullable=False),
        sa.Column("token_hash", sa.String(length=64), nullable=False),
        sa.Column("prefix", sa.String(length=16), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.CheckConstraint("role IN ('admin', 'labeler')", name=op.f("ck_tokens_role")),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_tokens")),
        sa.UniqueConstraint("name", name=op.f("uq_tokens_name")),
        sa.UniqueConstraint("token_hash", name=op.f("uq_tokens_token_hash")),
        sqlite_autoincrement=True,
    )
    op.create_table(
        "demos",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("dataset_id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=64), nullable=False),
        sa.Column("number", sa.BigInteger(), nullable=False),
        sa.Column("length", sa.Integer(), nullable=False),
        sa.Column("source", sa.String(length=255), nullable=True),
        sa.Column("obs", sa.JSON(), nullable=False),
        sa.Column("action", sa.JSON(), nullable=False),
        *_label_column("demos"),
        sa.ForeignKeyConstraint(["dataset_id"], ["datasets.id"], name=op.f("fk_demos_dataset_id_datasets"),
                                ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_demos")),
        sa.UniqueConstraint("dataset_id", "name", name="uq_demos_dataset_id_name"),
        sqlite_autoincrement=True,
    )
    op.create_index("ix_demos_dataset_id_label", "demos", ["dataset_id", "label"])
    op.create_index("ix_demos_dataset_id_number", "demos", ["dataset_id", "number"])
    op.create_index("ix_demos_dataset_id_source", "demos", ["dataset_id", "source"])

    op.create_table(
        "filter_keys",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("dataset_id", sa.Integer(), nullable=False),
        sa.Column("name", sa.String(length=255), nullable=False),
        sa.Column("size", sa.Integer(), nullable=False),
        sa.ForeignKeyConstraint(["dataset_id"], ["datasets.id"], name=op.f("fk_filter_keys_dataset_id_datasets"),
                                ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_filter_keys")),
        sa.UniqueConstraint("dataset_id", "name", name="uq_filter_keys_dataset_id_name"),
        sqlite_autoincrement=True,
    )
    op.create_table(
        "filter_key_demos",
        sa.Column("filter_key_id", sa.Integer(), nullable=False),
        sa.Column("demo_id", sa.Integer(), nullable=False),
        sa.ForeignKeyConstraint(["demo_id"], ["demos.id"], name=op.f("fk_filter_key_demos_demo_id_demos"),
                                ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["filter_key_id"], ["filter_keys.id"],
                                name=op.f("fk_filter_key_demos_filter_key_id_filter_keys"), ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("filter_key_id", "demo_id", name=op.f("pk_filter_key_demos")),
    )
    op.create_index(op.f("ix_filter_key_demos_demo_id"), "filter_key_demos", ["demo_id"])

    op.create_table(
        "label_events",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("demo_id", sa.Integer(), nullable=False),
        *_label_column("label_events"),
        sa.Column("labeler", sa.String(length=100), nullable=False),
        sa.Column("token_id", sa.Integer(), nullable=True),
        sa.Column("origin", sa.String(length=300), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.ForeignKeyConstraint(["demo_id"], ["demos.id"], name=op.f("fk_label_events_demo_id_demos"),
                                ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["token_id"], ["tokens.id"], name=op.f("fk_label_events_token_id_tokens"),
                                ondelete="SET NULL"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_label_events")),
        sqlite_autoincrement=True,
    )
    op.create_index("ix_label_events_demo_id_id", "label_events", ["demo_id", "id"])
    op.create_index(op.f("ix_label_events_token_id"), "label_events", ["token_id"])


def downgrade() -> None:
    op.drop_table("label_events")
    op.drop_table("filter_key_demos")
    op.drop_table("filter_keys")
    op.drop_table("demos")
    op.drop_table("tokens")
    op.drop_table("datasets")
