from __future__ import annotations

from datetime import datetime
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from server.bounds import Id
from server.models import Job, JobKind, JobStatus, Label
from server.paging import Page

Scope = Literal["unlabeled", "all"]


class JobCreate(BaseModel):
    """A training job (the default) or a scoring job with the model of an earlier training job."""

    model_config = ConfigDict(extra="forbid")

    kind: JobKind = Field(default=JobKind.train, description="`train` or `score` (exports: POST /exports).")
    dataset_id: Id = Field(description="train: the dataset whose labeled demos train the model; score: the "
                                        "dataset whose demos are ranked.")
    target_dataset_id: Id | None = Field(
        default=None, description="train only: rank this dataset's demos (it needs the same obs keys) instead "
                                  "of the training dataset's.")
    model_job_id: Id | None = Field(default=None, description="score only: the succeeded train job whose "
                                                               "model ranks the demos.")
    method: str | None = Field(default=None, description="train only: `l2d` (default), `preference`, or a "
                                                          "label-free method (`sparc`, `jerk`, `psd`, `length`, "
                                                          "`action_variance`): no labels needed, no model kept.")
    hyperparameters: dict[str, Any] = Field(
        default_factory=dict, description="train only: L2DConfig fields, e.g. {\"critic_steps\": 2000, "
                                          "\"seed\": 1}; unnamed ones keep their defaults.")
    scope: Scope | None = Field(
        default=None, description="Which demos of the ranked dataset to rank: `unlabeled` (default for train on "
                                  "its own dataset) or `all` (default otherwise). Fixed at submit time.")
    agreement_folds: int | None = Field(
        default=None, ge=0, le=10,
        description="train only: check the ranking against the labels by cross-validation over this many folds "
                    "of the labeled demos, each fitted with a reduced budget (ensemble of one, half the steps); "
                    "0 = no check; default: the server's DISCERN_AGREEMENT_FOLDS (3) when the job runs. "
                    "A label-free method fits nothing, so its "
                    "check ranks the labeled demos directly whatever this says, unless it is 0.")


class HyperparameterDefaults(BaseModel):
    defaults: dict[str, Any] = Field(description="Every L2DConfig field with its default value.")
    limits: dict[str, dict[str, Any]] = Field(
        description="Every L2DConfig field's type and limits, as the config checks them (worker/l2d/config.LIMITS): "
                    "`type` (integer, number, boolean, string, array), `nullable`, `minimum`, `exclusive_minimum`, "
                    "`maximum`, `choices`; an array's `items`, `min_items`, `max_items`, and `ordered` for a "
                    "(low, high) pair, whose bounds hold for both.")
    methods: list[str] = Field(description="The methods a train job can train, the first one the default.")
    label_free: list[str] = Field(description="Those of `methods` that need no labels, take no hyperparameters "
                                              "and keep no model (a score job cannot reuse them).")


class JobOut(BaseModel):
    id: int
    kind: JobKind
    status: JobStatus
    dataset_id: int | None = Field(description="The dataset the job reads; none for a sample job, which makes "
                                                "one (its id is `metrics.dataset_id` once it has succeeded).")
    target_dataset_id: int | None
    parent_job_id: int | None = Field(description="score: the train job whose model it uses; export: the "
                                                  "ranking it selects from.")
    method: str | None
    scope: str | None
    config: dict[str, Any] | None = Field(description="The full L2DConfig the job trains or scores with (none for "
                                                      "a label-free method).")
    hyperparameters: dict[str, Any] = Field(description="The hyperparameters as requested.")
    label_counts: dict[str, int] | None = Field(description="The label snapshot taken at submit time, counted.")
    demos_to_rank: int | None
    progress: float = Field(description="0..1")
    message: str
    metrics: dict[str, Any] | None
    error: str | None
    attempts: int = Field(description="How many times a worker claimed the job.")
    worker: str | None
    output_bytes: int | None = Field(description="Size of the job's stored result (model or file).")
    created_by: str
    created_at: datetime
    started_at: datetime | None
    heartbeat_at: datetime | None
    finished_at: datetime | None

    @classmethod
    def build(cls, job: Job) -> JobOut:
        """From the job's summary, not its parameters (which the job's own queries may leave unread)."""
        summary = job.summary
        return cls(
            id=job.id, kind=job.kind, status=job.status, dataset_id=job.dataset_id,
            target_dataset_id=job.target_dataset_id, parent_job_id=job.parent_job_id, method=job.method,
            scope=summary.get("scope"), config=summary.get("config"),
            hyperparameters=summary.get("hyperparameters", {}), label_counts=summary.get("label_counts"),
            demos_to_rank=summary.get("demos_to_rank"),
            progress=job.progress, message=job.message, metrics=job.metrics, error=job.error,
            attempts=job.attempts, worker=job.worker, output_bytes=job.output_bytes, created_by=job.created_by,
            created_at=job.created_at, started_at=job.started_at, heartbeat_at=job.heartbeat_at,
            finished_at=job.finished_at,
        )


JobPage = Page[JobOut]


class RankedDemoOut(BaseModel):
    rank: int = Field(description="1 is the best.")
    demo: str
    score: float = Field(description="The score that ranks; higher is better. The ranking's `score_meaning` says "
                                     "what it is for the scoring the job used (L2D by default: the mean critic "
                                     "score, standardised and joined by the labels' task cues and propagation).")
    fraction_good: float | None
    predicted_label: Label | None
    label: Label | None = Field(description="The demo's current human label, if any.")
    source: str | None
    length: int


class ScaleBoundary(BaseModel):
    at: float = Field(description="The critic score at which the component above takes over.")
    below: Label
    above: Label


class SegmentScale(BaseModel):
    """One scale for every segment plot of a ranking, so two demos' plots compare."""

    low: float = Field(description="The lowest segment critic score of the ranking (or boundary, if lower).")
    high: float = Field(description="The highest segment critic score of the ranking (or boundary, if higher).")
    boundaries: list[ScaleBoundary] = Field(
        description="The GMM's boundaries between neighbouring components, lowest first; none for a method "
                    "without a GMM.")
    assignment: str | None = Field(description="How segments get their component: `monotone` (by these "
                                               "boundaries) or `most_probable` (the paper's).")
    units: str = Field(description="What the critic score is measured in.")


class AgreementFigure(BaseModel):
    value: float
    low: float = Field(description="Lower end of the bootstrap interval.")
    high: float = Field(description="Upper end of the bootstrap interval.")


class AgreementOut(BaseModel):
    demos: int = Field(description="Demos compared.")
    good: int = Field(description="Of them, labeled good.")
    groups: int = Field(description="Folds (1 against quality masks).")
    cut_fraction: float = Field(description="Precision is of the top this share of each group.")
    k: list[int] = Field(description="The cut in each group, in demos.")
    roc_auc: AgreementFigure | None = Field(description="Good against okay and bad; 0.5 is chance.")
    precision_at_k: AgreementFigure | None = Field(description="Share of good demos at the cut.")
    interval: float = Field(description="Coverage of the bootstrap intervals.")
    note: str = Field(description="Why a figure is missing, if one is.")


class RankingChecks(BaseModel):
    """What says how far to trust a ranking: agreement with the user's labels and with the file's masks."""

    labels: AgreementOut | None = Field(description="The ranking's method cross-validated on the labeled demos "
                                                    "(a label-free one: the labeled demos ranked directly).")
    labels_note: str = Field(default="", description="Why there is no label check, if there is none.")
    labels_folds: int = Field(default=0, description="Folds of the label check; 0 for a label-free method.")
    masks: AgreementOut | None = Field(description="The ranking against the file's quality masks (better / okay "
                                                   "/ worse), over the ranked demos the model was not fitted on.")
    masks_note: str = Field(default="", description="Why there is no mask check, if there is none.")
    seconds: float | None = Field(default=None, description="What the label check added to the job.")


class RankingPage(BaseModel):
    job_id: int
    dataset_id: int
    method: str | None
    score_meaning: str | None = Field(description="What the score that ranks is, in one sentence.")
    score_in_critic_units: bool = Field(default=False, description="Whether the score is in the units of the "
                                                                   "segment scale, so its boundaries apply to it.")
    default_top_k: int | None = Field(description="Where a top-K selection starts: the demos the GMM predicts "
                                                  "good, or the labels' share of good demos.")
    scale: SegmentScale | None = Field(description="The scale of every segment plot of this ranking.")
    checks: RankingChecks | None = Field(description="Agreement with labels and masks; none for jobs made "
                                                     "before it was measured.")
    items: list[RankedDemoOut]
    total: int
    offset: int
    limit: int


class SegmentOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    index: int
    start: int = Field(description="First frame of the segment.")
    end: int = Field(description="One past its last frame.")
    critic: float
    component: Label | None = Field(description="The quality label of the GMM component it falls in.")


class SegmentTimeline(BaseModel):
    job_id: int
    demo: str
    rank: int
    score: float
    fraction_good: float | None
    predicted_label: Label | None
    length: int
    scale: SegmentScale | None = Field(description="The ranking's scale, the same for every demo of it.")
    segments: list[SegmentOut]
