from __future__ import annotations

from datetime import datetime
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from server.bounds import Id
from server.jobs.kinds.recording import DEFAULT_FRAME_STRIDE, DEFAULT_IMAGE_SIZE
from server.jobs.service import ranked_dataset_id
from server.models import Job, JobStatus
from server.paging import Page


class RecordingCreate(BaseModel):
    """Which ranking, which of its demos, and whether to render frames from the stored states."""

    model_config = ConfigDict(extra="forbid")

    job_id: Id = Field(description="A succeeded train or score job whose ranking (segment scores) is recorded.")
    demos: list[str] | None = Field(default=None, min_length=1, max_length=100_000,
                                    description="These ranked demos; unset means the whole ranking.")
    render: bool | None = Field(
        default=None, description="Where the dataset has no image obs: true renders frames from the stored "
                                  "states with robosuite (about 0.1 s a frame) and fails if it cannot; false "
                                  "never renders; unset renders when it can.")
    frame_stride: int = Field(default=DEFAULT_FRAME_STRIDE, ge=1, le=10_000, description="Show every Nth frame (and the last).")
    image_size: int = Field(default=DEFAULT_IMAGE_SIZE, ge=8, le=1024, description="Rendered frames' width and height.")
    max_frames: int | None = Field(default=None, ge=1, le=100_000, description="At most this many per demo.")


class RecordingOut(BaseModel):
    id: int
    status: JobStatus
    job_id: int | None = Field(description="The ranking job whose scores are recorded.")
    dataset_id: int
    demos: list[str] | None = Field(description="The recorded demos, best first; null: the whole ranking.")
    render: bool | None
    frame_stride: int
    image_size: int
    max_frames: int | None
    size_bytes: int | None
    progress: float
    message: str
    error: str | None
    metrics: dict[str, Any] | None = Field(description="Demos, frames and where they came from, seconds.")
    rrd_url: str | None = Field(description="The .rrd file, once it has succeeded.")
    created_by: str
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None

    @classmethod
    def build(cls, job: Job, prefix: str) -> RecordingOut:
        params = job.parameters
        return cls(
            id=job.id, status=job.status, job_id=job.parent_job_id, dataset_id=ranked_dataset_id(job),
            demos=params.get("demos"), render=params.get("render"), frame_stride=params["frame_stride"],
            image_size=params["image_size"], max_frames=params.get("max_frames"), size_bytes=job.output_bytes,
            progress=job.progress, message=job.message, error=job.error, metrics=job.metrics,
            rrd_url=f"{prefix}/recordings/{job.id}/recording.rrd" if job.status == JobStatus.succeeded else None,
            created_by=job.created_by, created_at=job.created_at, started_at=job.started_at,
            finished_at=job.finished_at,
        )


RecordingPage = Page[RecordingOut]
