from __future__ import annotations

import math
from datetime import datetime
from typing import Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

from server.bounds import Count, Id
from server.jobs.service import ranked_dataset_id
from server.models import Job, JobStatus
from server.paging import Page

ExportMode = Literal["subset", "mask"]


class ExportCreate(BaseModel):
    """Which ranking, which demos of it (exactly one rule), and what file to write."""

    model_config = ConfigDict(extra="forbid")

    job_id: Id = Field(description="A succeeded train or score job: its ranking is what the rule selects from.")
    top_k: Count | None = Field(default=None, description="The K best-ranked demos.")
    min_score: float | None = Field(default=None, description="Every ranked demo scoring at least this.")
    demos: list[str] | None = Field(default=None, min_length=1, max_length=1_000_000,
                                    description="These demos of the ranked dataset, in this order.")
    mode: ExportMode = Field(
        default="subset",
        description="`subset`: a new file with only the selected demos (attributes, compression, `data` attrs "
                    "kept and `total` updated, masks restricted) plus a `discern_selected` filter key; "
                    "`mask`: a copy of the whole file with only the `discern_selected` filter key added.")

    @model_validator(mode="after")
    def _one_rule(self) -> Self:
        given = [name for name in ("top_k", "min_score", "demos") if getattr(self, name) is not None]
        if len(given) != 1:
            raise ValueError("give exactly one rule: top_k, min_score or demos"
                             + (f" (got {', '.join(given)})" if given else ""))
        if self.min_score is not None and not math.isfinite(self.min_score):
            raise ValueError("min_score must be a finite number")
        return self


class ExportOut(BaseModel):
    id: int = Field(description="The export's job id, numbered with every kind of job.")
    number: int = Field(description="The export's number among the exports of its ranking, 1 for the first: what "
                                    "a person calls it (\"Export 1 of job 3\").")
    status: JobStatus
    job_id: int | None = Field(description="The ranking job the demos were selected from.")
    dataset_id: int = Field(description="The dataset whose file is exported.")
    mode: ExportMode
    rule: dict[str, Any]
    demos: list[str] = Field(description="The selected demos, in the order they are written.")
    filter_key: str
    filename: str
    size_bytes: int | None
    progress: float
    message: str
    error: str | None
    metrics: dict[str, Any] | None
    download_url: str | None = Field(description="Where to download the file, once it has succeeded.")
    created_by: str
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None

    @classmethod
    def build(cls, job: Job, prefix: str, number: int) -> ExportOut:
        params = job.parameters
        return cls(
            id=job.id, number=number, status=job.status, job_id=job.parent_job_id, dataset_id=ranked_dataset_id(job),
            mode=params["mode"], rule=params["rule"], demos=params["demos"], filter_key=params["filter_key"],
            filename=params["filename"], size_bytes=job.output_bytes, progress=job.progress, message=job.message,
            error=job.error, metrics=job.metrics,
            download_url=f"{prefix}/exports/{job.id}/download" if job.status == JobStatus.succeeded else None,
            created_by=job.created_by, created_at=job.created_at, started_at=job.started_at,
            finished_at=job.finished_at,
        )


ExportPage = Page[ExportOut]
