"""The SQL schema as SQLAlchemy 2 typed models. Tables are created only by migrations/ (a test compares them)."""

from __future__ import annotations

import enum
from collections import Counter
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    DateTime,
    Enum,
    Float,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
    text,
    true,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship, validates

# Stable constraint names, so migrations can refer to them on every backend.
NAMING = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING)


def utcnow() -> datetime:
    return datetime.now(UTC)


class UTCDateTime(TypeDecorator[datetime]):
    """Aware UTC datetimes in and out; SQLite stores no zone, so it is put back on the way out."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("naive datetime: pass an aware (UTC) datetime")
        return value.astimezone(UTC)

    def process_result_value(self, value: datetime | None, dialect: Any) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


class Label(enum.StrEnum):
    """A whole demo's quality, in the user's words."""

    good = "good"
    okay = "okay"
    bad = "bad"


class Role(enum.StrEnum):
    admin = "admin"  # everything
    labeler = "labeler"  # read and label


class JobKind(enum.StrEnum):
    train = "train"  # fit a model on a dataset's labeled demos, then rank demos with it
    score = "score"  # rank a dataset's demos with the model of an earlier train job
    export = "export"  # write the selected demos of a ranking into a new HDF5 file
    recording = "recording"  # a Rerun .rrd of a ranking's score timelines
    video = "video"  # an MP4 of each of a dataset's demos, cached in the blob store
    sample = "sample"  # the sample dataset generated in the simulator and stored as an upload would be
    policy = "policy"  # BC-RNN trained on a selection of demos and rolled out in robosuite: its success rate


class JobStatus(enum.StrEnum):
    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"

    @property
    def finished(self) -> bool:
        return self in (JobStatus.succeeded, JobStatus.failed, JobStatus.cancelled)


LabelColumn = Enum(Label, name="label", native_enum=False, create_constraint=True, length=8,
                   values_callable=lambda e: [m.value for m in e])
RoleColumn = Enum(Role, name="role", native_enum=False, create_constraint=True, length=16,
                  values_callable=lambda e: [m.value for m in e])
JobKindColumn = Enum(JobKind, name="job_kind", native_enum=False, create_constraint=True, length=16,
                     values_callable=lambda e: [m.value for m in e])
JobStatusColumn = Enum(JobStatus, name="job_status", native_enum=False, create_constraint=True, length=16,
                       values_callable=lambda e: [m.value for m in e])


class Dataset(Base):
    """An uploaded robomimic file; the file itself is immutable and lives in the blob store."""

    __tablename__ = "datasets"
    __table_args__ = ({"sqlite_autoincrement": True},)  # ids never reused: old links cannot point elsewhere

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(255))
    sha256: Mapped[str] = mapped_column(String(64), unique=True)
    size_bytes: Mapped[int] = mapped_column(BigInteger)
    blob_key: Mapped[str] = mapped_column(String(512))
    num_demos: Mapped[int] = mapped_column(Integer)
    total_steps: Mapped[int] = mapped_column(BigInteger)
    env_name: Mapped[str | None] = mapped_column(String(255))
    env_args: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    obs_keys: Mapped[dict[str, Any]] = mapped_column(JSON)
    """obs key -> {"shape", "dtype"}, over all demos (the first demo's shape where they differ)."""
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    created_by: Mapped[str] = mapped_column(String(100))
    blind_labeling: Mapped[bool] = mapped_column(Boolean, default=True, server_default=true())
    """Labelers (not admins) see no demo's source, operator or filter keys: those would give the answer away."""
    label_consensus: Mapped[str] = mapped_column(String(16), default="latest", server_default="latest")
    """How a train job turns each labeler's label into one (`server.labeler_labels.CONSENSUS_RULES`)."""

    # passive_deletes: ON DELETE CASCADE removes children the session has not loaded.
    demos: Mapped[list[IndexedDemo]] = relationship(back_populates="dataset", cascade="all, delete-orphan",
                                                    passive_deletes=True, order_by="IndexedDemo.number")
    filter_keys: Mapped[list[FilterKey]] = relationship(back_populates="dataset", cascade="all, delete-orphan",
                                                        passive_deletes=True, order_by="FilterKey.name")


class IndexedDemo(Base):
    """One demo_N group of a dataset, indexed from shapes and attributes only (not `worker.l2d.data.Demo`, the
    arrays the method reads)."""

    __tablename__ = "demos"
    __table_args__ = (
        UniqueConstraint("dataset_id", "name", name="uq_demos_dataset_id_name"),
        Index("ix_demos_dataset_id_number", "dataset_id", "number"),
        # A page sorted by length, or of one label in name order, reads in index order (no sort of every demo).
        Index("ix_demos_dataset_id_length_number", "dataset_id", "length", "number"),
        Index("ix_demos_dataset_id_label_number", "dataset_id", "label", "number"),
        Index("ix_demos_dataset_id_source", "dataset_id", "source"),
        {"sqlite_autoincrement": True},
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    dataset_id: Mapped[int] = mapped_column(ForeignKey("datasets.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(String(64))
    number: Mapped[int] = mapped_column(BigInteger)
    length: Mapped[int] = mapped_column(Integer)
    source: Mapped[str | None] = mapped_column(String(255))
    """The `*_operator_N` filter key the demo belongs to, e.g. `better_operator_1`."""
    obs: Mapped[dict[str, Any]] = mapped_column(JSON)
    """obs key -> {"shape": per-step shape, "dtype": name}."""
    action: Mapped[dict[str, Any]] = mapped_column(JSON)
    label: Mapped[Label | None] = mapped_column(LabelColumn)
    """The value of the demo's latest label row, kept here (under a row lock) for filtering and sorting."""

    dataset: Mapped[Dataset] = relationship(back_populates="demos")


# A page sorted longest first keeps ties in name order, which the ascending index read backwards cannot give.
Index("ix_demos_dataset_id_length_desc_number", IndexedDemo.dataset_id, IndexedDemo.length.desc(),
      IndexedDemo.number)


class FilterKey(Base):
    """A robomimic `mask/<key>` of the uploaded file."""

    __tablename__ = "filter_keys"
    __table_args__ = (
        UniqueConstraint("dataset_id", "name", name="uq_filter_keys_dataset_id_name"),
        {"sqlite_autoincrement": True},
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    dataset_id: Mapped[int] = mapped_column(ForeignKey("datasets.id", ondelete="CASCADE"))
    name: Mapped[str] = mapped_column(String(255))
    size: Mapped[int] = mapped_column(Integer)

    dataset: Mapped[Dataset] = relationship(back_populates="filter_keys")


class FilterKeyDemo(Base):
    __tablename__ = "filter_key_demos"

    filter_key_id: Mapped[int] = mapped_column(ForeignKey("filter_keys.id", ondelete="CASCADE"),
                                               primary_key=True)
    demo_id: Mapped[int] = mapped_column(ForeignKey("demos.id", ondelete="CASCADE"), primary_key=True,
                                         index=True)


class LabelEvent(Base):
    """One labeling act: who, when, what (None clears). The latest row per demo is its label."""

    __tablename__ = "label_events"
    __table_args__ = (Index("ix_label_events_demo_id_id", "demo_id", "id"), {"sqlite_autoincrement": True})

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    demo_id: Mapped[int] = mapped_column(ForeignKey("demos.id", ondelete="CASCADE"))
    label: Mapped[Label | None] = mapped_column(LabelColumn)
    labeler: Mapped[str] = mapped_column(String(100))
    token_id: Mapped[int | None] = mapped_column(ForeignKey("tokens.id", ondelete="SET NULL"), index=True)
    origin: Mapped[str] = mapped_column(String(300))
    """`api`, or `mask:<filter key>` for labels imported from the file."""
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    action_id: Mapped[int | None] = mapped_column(Integer, index=True)
    """The `label_actions` row this event is part of (None before actions were recorded). No foreign key: SQLite
    cannot add one to an existing table without rebuilding it, and an action goes only with its dataset, whose
    demos and so these events go with it."""


class LabelAction(Base):
    """One request that labeled demos (one label, a batch, an import, an undo): what an undo takes back whole."""

    __tablename__ = "label_actions"
    __table_args__ = ({"sqlite_autoincrement": True},)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    dataset_id: Mapped[int] = mapped_column(ForeignKey("datasets.id", ondelete="CASCADE"), index=True)
    labeler: Mapped[str] = mapped_column(String(100))
    kind: Mapped[str] = mapped_column(String(16))
    """`label`, `batch`, `import` or `undo`."""
    undoes: Mapped[int | None] = mapped_column(ForeignKey("label_actions.id", ondelete="CASCADE"), unique=True)
    """For an undo, the action it took back; unique, so two concurrent undos cannot take back the same one."""
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


class Token(Base):
    """A bearer token, stored as its SHA-256 (tokens are 256 random bits, so a fast hash is enough)."""

    __tablename__ = "tokens"
    __table_args__ = ({"sqlite_autoincrement": True},)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(100), unique=True)
    role: Mapped[Role] = mapped_column(RoleColumn)
    token_hash: Mapped[str] = mapped_column(String(64), unique=True)
    prefix: Mapped[str] = mapped_column(String(16))
    """The first characters of the token, so people can tell their tokens apart."""
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)


class Job(Base):
    """One unit of work for a worker. This row is the truth about it; the queue only carries its id.

    A worker claims a queued job by setting it running with a fresh `claim_token` in one conditional UPDATE;
    every later write of that worker (heartbeat, results) names the token, so a worker that lost the job
    (cancelled, or reclaimed after its heartbeat went stale) can no longer change it.
    """

    __tablename__ = "jobs"
    __table_args__ = (
        Index("ix_jobs_status_heartbeat_at", "status", "heartbeat_at"),
        {"sqlite_autoincrement": True},
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    kind: Mapped[JobKind] = mapped_column(JobKindColumn)
    status: Mapped[JobStatus] = mapped_column(JobStatusColumn, default=JobStatus.queued)
    dataset_id: Mapped[int | None] = mapped_column(ForeignKey("datasets.id", ondelete="CASCADE"), index=True)
    """train: the dataset whose labeled demos train the model; score: the dataset ranked; export: the file
    copied. None only for a sample job, which makes a dataset (its id is in the job's metrics) instead of
    reading one."""
    target_dataset_id: Mapped[int | None] = mapped_column(ForeignKey("datasets.id", ondelete="CASCADE"),
                                                          index=True)
    """train only: another dataset (same obs keys) whose demos are ranked instead of the training dataset's."""
    parent_job_id: Mapped[int | None] = mapped_column(ForeignKey("jobs.id", ondelete="SET NULL"), index=True)
    """score: the train job whose model is used; export and recording: the ranking job."""
    method: Mapped[str | None] = mapped_column(String(32))
    parameters: Mapped[dict[str, Any]] = mapped_column(JSON)
    """Everything the job needs, fixed at submit time: config, label snapshot, demos to rank, selection."""
    progress: Mapped[float] = mapped_column(Float, default=0.0)
    message: Mapped[str] = mapped_column(String(500), default="")
    metrics: Mapped[dict[str, Any] | None] = mapped_column(JSON)
    error: Mapped[str | None] = mapped_column(Text)
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    """How many times a worker claimed the job; reclaiming stops at DISCERN_JOB_MAX_ATTEMPTS."""
    claim_token: Mapped[str | None] = mapped_column(String(64))
    worker: Mapped[str | None] = mapped_column(String(255))
    output_key: Mapped[str | None] = mapped_column(String(512))
    """The job's blob: the model (train), the HDF5 file (export), the .rrd (recording), the results (policy, its
    rollout videos beside it in the same folder)."""
    output_bytes: Mapped[int | None] = mapped_column(BigInteger)
    created_by: Mapped[str] = mapped_column(String(100))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    heartbeat_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime)
    summary: Mapped[dict[str, Any]] = mapped_column(JSON, server_default=text("'{}'"))
    """What a job's answer shows of its parameters (`job_summary`), set with them: its status and the job list
    read this, not the parameters, whose label snapshot and demos to rank are 140 KB of JSON at 10,000 demos."""

    @validates("parameters")
    def _summarise(self, _key: str, parameters: dict[str, Any]) -> dict[str, Any]:
        self.summary = job_summary(parameters)
        return parameters


def job_summary(parameters: dict[str, Any]) -> dict[str, Any]:
    """A job's scope, config and hyperparameters, its label snapshot counted by label and its demos to rank
    counted (None where the kind has none)."""
    labels, rank_demos = parameters.get("labels"), parameters.get("rank_demos")
    return {"scope": parameters.get("scope"), "config": parameters.get("config"),
            "hyperparameters": parameters.get("hyperparameters", {}),
            "label_counts": dict(sorted(Counter(labels.values()).items())) if labels is not None else None,
            "demos_to_rank": len(rank_demos) if rank_demos is not None else None}


class RankedDemo(Base):
    """One demo's place in a job's ranking: score, share of good segments, predicted label, rank (1 = best)."""

    __tablename__ = "ranked_demos"
    __table_args__ = (UniqueConstraint("job_id", "rank", name="uq_ranked_demos_job_id_rank"),)

    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True)
    demo_id: Mapped[int] = mapped_column(ForeignKey("demos.id", ondelete="CASCADE"), primary_key=True, index=True)
    rank: Mapped[int] = mapped_column(Integer)
    score: Mapped[float] = mapped_column(Float)
    fraction_good: Mapped[float | None] = mapped_column(Float)
    label: Mapped[Label | None] = mapped_column(LabelColumn)
    """The label the model predicts for the demo."""
    tiebreak: Mapped[float] = mapped_column(Float, default=0.0)


class RankedSegment(Base):
    """One scored segment of a ranked demo: frames [start_frame, end_frame), critic score, GMM component (a row of
    the `worker.l2d.data.SegmentScores` timeline the job stored)."""

    __tablename__ = "segment_scores"

    job_id: Mapped[int] = mapped_column(ForeignKey("jobs.id", ondelete="CASCADE"), primary_key=True)
    demo_id: Mapped[int] = mapped_column(ForeignKey("demos.id", ondelete="CASCADE"), primary_key=True, index=True)
    index: Mapped[int] = mapped_column(Integer, primary_key=True)
    start_frame: Mapped[int] = mapped_column(Integer)
    end_frame: Mapped[int] = mapped_column(Integer)
    critic: Mapped[float] = mapped_column(Float)
    component: Mapped[Label | None] = mapped_column(LabelColumn)
    """The quality label of the GMM component the segment's critic score falls in."""


class SuggestedScore(Base):
    """One demo's place in a dataset's suggested order by a label-free method (`sparc`, ...), computed once.

    The uploaded file never changes, so an order never goes stale; its rows go with the dataset. All rows of a
    (dataset, method) are written in one transaction: any row there means the order is complete. A change to a
    method's formula needs a migration that deletes that method's rows.
    """

    __tablename__ = "suggested_scores"
    __table_args__ = (
        UniqueConstraint("dataset_id", "method", "rank", name="uq_suggested_scores_dataset_id_method_rank"),
    )

    dataset_id: Mapped[int] = mapped_column(ForeignKey("datasets.id", ondelete="CASCADE"), primary_key=True)
    method: Mapped[str] = mapped_column(String(32), primary_key=True)
    demo_id: Mapped[int] = mapped_column(ForeignKey("demos.id", ondelete="CASCADE"), primary_key=True, index=True)
    rank: Mapped[int] = mapped_column(Integer)
    """1 is the best; demos the method could not score come after every scored one, by number."""
    score: Mapped[float | None] = mapped_column(Float)
    """Higher is better; None when the method could not score the demo (`problem` says why)."""
    problem: Mapped[str | None] = mapped_column(String(500))
