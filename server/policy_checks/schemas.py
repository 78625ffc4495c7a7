from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from server.bounds import Count, Id
from server.jobs.kinds.policy import MAX_EPISODES, video_name
from server.models import Job, JobStatus
from server.paging import Page
from worker.policy.check import MAX_VIDEOS


class PolicyCheckCreate(BaseModel):
    """What trains (an export's demos, or a ranking's top K), the budget, and what to compare with."""

    model_config = ConfigDict(extra="forbid")

    export_id: Id | None = Field(default=None, description="Train on the demos this export chose.")
    job_id: Id | None = Field(default=None, description="Or train on the top K of this train or score job's "
                                                        "ranking (with `top_k`).")
    top_k: Count | None = Field(default=None, description="With `job_id`: how many of its best demos.")
    episodes: int = Field(default=50, ge=1, le=MAX_EPISODES, description="Rollouts the success rate is over.")
    seed: int = Field(default=0, ge=-(2**31), le=2**31 - 1,
                      description="Seeds the episodes' initial states, the random subset of `compare`, and the "
                                  "training unless `hyperparameters` set `seed`.")
    hyperparameters: dict[str, Any] = Field(
        default_factory=dict, description="BCRNNConfig fields (worker/policy/config.py; robomimic's low-dim MH "
                                          "defaults), e.g. `{\"epochs\": 50}`.")
    compare: bool = Field(default=False, description="Also run the same check on every demo of the dataset and on "
                                                     "a random subset of the selection's size.")
    videos: int = Field(default=0, ge=0, le=MAX_VIDEOS, description="Film this many of the selection's first "
                                                                  "episodes (MP4, rendered from their states).")
    horizon: int | None = Field(default=None, ge=1, le=100_000, description="Steps per episode; unset: the file's "
                                                                           "env_kwargs horizon, else its task's.")


class PolicyCheckOut(BaseModel):
    id: int = Field(description="The check's job id.")
    status: JobStatus
    dataset_id: int
    source: dict[str, Any] = Field(description="`{\"export_id\"}` or `{\"job_id\", \"top_k\"}`: what chose the demos.")
    demos: list[str] = Field(description="The demos the selection trains on.")
    compare: bool
    episodes: int
    seed: int
    horizon: int
    horizon_from: str = Field(description="`request`, `file` (env_kwargs) or `task` (the generator's).")
    config: dict[str, Any] = Field(description="The full BCRNNConfig it trains with.")
    progress: float
    message: str
    error: str | None
    results: dict[str, Any] | None = Field(
        description="Once succeeded, per run (`selection`, and with `compare` `all` and `random`): `success_rate`, "
                    "`successes`, `episodes`, `interval_95` (Wilson), `mean_length`, `rollout_lengths`, "
                    "`final_loss`, `training_curve` (mean loss per epoch), `seconds` per stage, `demos`.")
    video_urls: list[str] = Field(description="The rollout videos, once succeeded.")
    created_by: str
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None

    @classmethod
    def build(cls, job: Job, prefix: str) -> PolicyCheckOut:
        params = job.parameters
        assert job.dataset_id is not None  # a policy check reads the dataset it trains on
        done = job.status == JobStatus.succeeded and job.metrics is not None
        metrics = job.metrics or {}
        videos = metrics.get("videos", []) if done else []
        return cls(
            id=job.id, status=job.status, dataset_id=job.dataset_id, source=params["source"],
            demos=params["runs"]["selection"], compare=params["compare"], episodes=params["episodes"],
            seed=params["seed"], horizon=params["horizon"], horizon_from=params["horizon_from"],
            config=params["config"], progress=job.progress, message=job.message, error=job.error,
            results=metrics.get("runs") if done else None,
            video_urls=[f"{prefix}/policy-checks/{job.id}/videos/{video_name(v['episode'])}" for v in videos],
            created_by=job.created_by, created_at=job.created_at, started_at=job.started_at,
            finished_at=job.finished_at,
        )


PolicyCheckPage = Page[PolicyCheckOut]
