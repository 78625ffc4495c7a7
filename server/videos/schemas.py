from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field


class VideoOut(BaseModel):
    """A demo's video, or how far its making is. Frame k of the video is step `k * stride` of the demo, shown
    at `k / fps` seconds."""

    dataset_id: int
    demo: str
    status: Literal["ready", "queued", "running"]
    url: str = Field(description="The MP4 (GET and HEAD; `Range` requests answer 206).")
    fps: float
    stride: int = Field(description="Steps per video frame.")
    frames: int = Field(description="Video frames: the demo's steps over the stride, rounded up.")
    length: int = Field(description="The demo's steps.")
    source: Literal["dataset", "rendered"] = Field(description="Image obs of the file, or rendered from its states.")
    bytes: int | None = Field(description="The video's size, once ready.")
    job_id: int | None = Field(description="The video job making it, or that made it.")
    progress: float | None = Field(description="That job's progress, 0..1, while it runs.")
    message: str | None = Field(description="That job's latest progress message.")
