"""jobs, ranked demos, segment scores

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-13
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None

KINDS = ("train", "score", "export", "recording")
STATUSES = ("queued", "running", "succeeded", "failed", "cancelled")
LABELS = ("good", "okay", "bad")


def _in(column: str, values: tuple[str, ...]) -> str:
    return f"{column} IN ({', '.join(repr(v) for v in values)})"


def _label(name: str, table: str) -> tuple[sa.Column, sa.CheckConstraint]:
    column = sa.Column(name, sa.Enum(*LABELS, name="label", native_enum=False, length=8), nullable=True)
    return column, sa.CheckConstraint(_in(name, LABELS), name=op.f(f"ck_{table}_label"))


def upgrade() -> None:
    op.create_table(
        "jobs",
        sa.Column("id", sa.Integer(), nullable=False),
        sa.Column("kind", sa.Enum(*KINDS, name="job_kind", native_enum=False, length=16), nullable=False),
        sa.Column("status", sa.Enum(*STATUSES, name="job_status", native_enum=False, length=16), nullable=False),
        sa.Column("dataset_id", sa.Integer(), nullable=False),
        sa.Column("target_dataset_id", sa.Integer(), nullable=True),
        sa.Column("parent_job_id", sa.Integer(), nullable=True),
        sa.Column("method", sa.String(length=32), nullable=True),
        sa.Column("parameters", sa.JSON(), nullable=False),
        sa.Column("progress", sa.Float(), nullable=False),
        sa.Column("message", sa.String(length=500), nullable=False),
        sa.Column("metrics", sa.JSON(), nullable=True),
        sa.Column("error", sa.Text(), nullable=True),
        sa.Column("attempts", sa.Integer(), nullable=False),
        sa.Column("claim_token", sa.String(length=64), nullable=True),
        sa.Column("worker", sa.String(length=255), nullable=True),
        sa.Column("output_key", sa.String(length=512), nullable=True),
        sa.Column("output_bytes", sa.BigInteger(), nullable=True),
        sa.Column("created_by", sa.String(length=100), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("started_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("heartbeat_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("finished_at", sa.DateTime(timezone=True), nullable=True),
        sa.CheckConstraint(_in("kind", KINDS), name=op.f("ck_jobs_job_kind")),
        sa.CheckConstraint(_in("status", STATUSES), name=op.f("ck_jobs_job_status")),
        sa.ForeignKeyConstraint(["dataset_id"], ["datasets.id"], name=op.f("fk_jobs_dataset_id_datasets"),
                                ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["target_dataset_id"], ["datasets.id"],
                                name=op.f("fk_jobs_target_dataset_id_datasets"), ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["parent_job_id"], ["jobs.id"], name=op.f("fk_jobs_parent_job_id_jobs"),
                                ondelete="SET NULL"),
        sa.PrimaryKeyConstraint("id", name=op.f("pk_jobs")),
        sqlite_autoincrement=True,
    )
    op.create_index(op.f("ix_jobs_dataset_id"), "jobs", ["dataset_id"])
    op.create_index(op.f("ix_jobs_target_dataset_id"), "jobs", ["target_dataset_id"])
    op.create_index(op.f("ix_jobs_parent_job_id"), "jobs", ["parent_job_id"])
    op.create_index("ix_jobs_status_heartbeat_at", "jobs", ["status", "heartbeat_at"])

    op.create_table(
        "ranked_demos",
        sa.Column("job_id", sa.Integer(), nullable=False),
        sa.Column("demo_id", sa.Integer(), nullable=False),
        sa.Column("rank", sa.Integer(), nullable=False),
        sa.Column("score", sa.Float(), nullable=False),
        sa.Column("fraction_good", sa.Float(), nullable=True),
        *_label("label", "ranked_demos"),
        sa.Column("tiebreak", sa.Float(), nullable=False),
        sa.ForeignKeyConstraint(["job_id"], ["jobs.id"], name=op.f("fk_ranked_demos_job_id_jobs"),
                                ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["demo_id"], ["demos.id"], name=op.f("fk_ranked_demos_demo_id_demos"),
                                ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("job_id", "demo_id", name=op.f("pk_ranked_demos")),
        sa.UniqueConstraint("job_id", "rank", name="uq_ranked_demos_job_id_rank"),
    )
    op.create_index(op.f("ix_ranked_demos_demo_id"), "ranked_demos", ["demo_id"])

    op.create_table(
        "segment_scores",
        sa.Column("job_id", sa.Integer(), nullable=False),
        sa.Column("demo_id", sa.Integer(), nullable=False),
        sa.Column("index", sa.Integer(), nullable=False),
        sa.Column("start_frame", sa.Integer(), nullable=False),
        sa.Column("end_frame", sa.Integer(), nullable=False),
        sa.Column("critic", sa.Float(), nullable=False),
        *_label("component", "segment_scores"),
        sa.ForeignKeyConstraint(["job_id"], ["jobs.id"], name=op.f("fk_segment_scores_job_id_jobs"),
                                ondelete="CASCADE"),
        sa.ForeignKeyConstraint(["demo_id"], ["demos.id"], name=op.f("fk_segment_scores_demo_id_demos"),
                                ondelete="CASCADE"),
        sa.PrimaryKeyConstraint("job_id", "demo_id", "index", name=op.f("pk_segment_scores")),
    )
    op.create_index(op.f("ix_segment_scores_demo_id"), "segment_scores", ["demo_id"])


def downgrade() -> None:
    op.drop_table("segment_scores")
    op.drop_table("ranked_demos")
    op.drop_table("jobs")
