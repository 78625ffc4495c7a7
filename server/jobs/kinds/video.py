"""Video jobs: an H.264 MP4 of each of a dataset's demos, rendered from its states or encoded from its image obs.

Each video is cached in the blob store under the dataset's hash, the renderer's version and the video's size
and stride (`video_key`), not under the job: two datasets of the same bytes (never stored twice) or a second job
reuse it, and the job's one output is a small manifest of what it made. A job renders the demos it names (one,
when a person opens a demo whose video is not there yet) or all of them (`POST /datasets/{id}/videos`, or after
an upload when `DISCERN_RENDER_VIDEOS_AFTER_UPLOAD` is on), skipping those already cached, on worker processes
on every core (`worker/video.py`). Whether a file can be filmed at all is checked at submit, from its attributes:
a file with neither image obs nor robosuite states and model XML is refused with a 422 saying what it lacks.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.auth.service import Principal
from server.blobstore import BlobStore
from server.db import Database
from server.errors import Unprocessable
from server.jobs import store
from server.jobs.context import JobContext
from server.jobs.queue import JobQueue
from server.jobs.service import ACTIVE, enqueue_after_commit
from server.models import Dataset, IndexedDemo, Job, JobKind
from server.settings import Settings
from worker.demofile import DemoFile, DemoFileError
from worker.video import RENDERER_VERSION, RenderUnavailable, VideoSource, VideoSpec, video_source

FILENAME = "videos.json"
PREFIX = "videos/"


def spec_of(settings: Settings) -> VideoSpec:
    return VideoSpec(size=settings.video_size, stride=settings.video_stride)


def dataset_prefix(dataset: Dataset) -> str:
    return f"{PREFIX}{dataset.sha256}/"


def video_key(dataset: Dataset, demo: str, spec: VideoSpec) -> str:
    """The cached video of one demo: the same bytes, renderer, size and stride give the same video."""
    return f"{dataset_prefix(dataset)}r{RENDERER_VERSION}-{spec.size}px-stride{spec.stride}-{spec.camera}/{demo}.mp4"


@dataclass(frozen=True)
class Timing:
    """What a player needs to map its clock to the demo's steps: video frame k is step k * stride."""

    fps: float
    stride: int
    frames: int
    source: str  # "dataset" (image obs) or "rendered"


def source_of(blobs: BlobStore, dataset: Dataset, demos: list[str] | None, spec: VideoSpec) -> VideoSource:
    """Where the dataset's videos come from; 422 saying what is missing where they cannot be made."""
    try:
        with DemoFile(blobs.local_path(dataset.blob_key)) as f:
            return video_source(f, demos, spec.camera)
    except (RenderUnavailable, DemoFileError) as exc:
        raise Unprocessable(f"dataset {dataset.id} ({dataset.name}) has no video: {exc}") from exc


def timing(source: VideoSource, spec: VideoSpec, length: int) -> Timing:
    return Timing(source.control_freq / spec.stride, spec.stride, math.ceil(length / spec.stride), source.kind)


def active_job_for(session: Session, dataset: Dataset, demo: str) -> Job | None:
    """The oldest queued or running video job of the dataset that will make `demo`'s video."""
    for job in session.scalars(select(Job).where(Job.kind == JobKind.video, Job.dataset_id == dataset.id,
                                                 Job.status.in_(ACTIVE)).order_by(Job.id)):
        demos = job.parameters.get("demos")
        if demos is None or demo in demos:
            return job
    return None


def latest_job_for(session: Session, dataset: Dataset, demo: str) -> Job | None:
    """The newest video job of the dataset that made, or tried to make, `demo`'s video."""
    for job in session.scalars(select(Job).where(Job.kind == JobKind.video, Job.dataset_id == dataset.id)
                               .order_by(Job.id.desc()).limit(50)):
        demos = job.parameters.get("demos")
        if demos is None or demo in demos:
            return job
    return None


def submit(session: Session, queue: JobQueue, blobs: BlobStore, settings: Settings, principal: Principal,
           dataset: Dataset, demos: list[str] | None = None) -> Job:
    """Queue the videos of `demos` (None: every demo) of `dataset`; 422 when the file cannot be filmed."""
    spec = spec_of(settings)
    source_of(blobs, dataset, demos, spec)
    job = store.new_job(session, kind=JobKind.video, dataset_id=dataset.id, created_by=principal.name,
                        parameters={"demos": demos, "size": spec.size, "stride": spec.stride, "camera": spec.camera})
    enqueue_after_commit(session, queue, job.id)
    return job


def queue_after_upload(session: Session, queue: JobQueue, blobs: BlobStore, settings: Settings,
                       principal: Principal, dataset: Dataset) -> Job | None:
    """Where `DISCERN_RENDER_VIDEOS_AFTER_UPLOAD` is on, a new upload's videos, all of them; None when it is off
    or the file cannot be filmed (an upload is never refused for want of a video: asking for one says why)."""
    if not settings.render_videos_after_upload:
        return None
    try:
        return submit(session, queue, blobs, settings, principal, dataset)
    except Unprocessable:
        return None


# ------------------------------------------------------------------ body and output


def _to_make(database: Database, blobs: BlobStore, dataset_id: int, demos: list[str] | None,
             spec: VideoSpec) -> tuple[Dataset, list[str], int]:
    """The dataset, the demos whose videos are not cached yet (in the order asked), and how many are."""
    with database.transaction(write=False) as session:
        dataset = session.get(Dataset, dataset_id)
        if dataset is None:
            raise store.InputsGone(f"dataset {dataset_id} is gone")
        names = list(session.scalars(select(IndexedDemo.name).where(IndexedDemo.dataset_id == dataset_id)
                                     .order_by(IndexedDemo.number)))
        session.expunge(dataset)
    if demos is not None:
        missing = sorted(set(demos) - set(names))
        if missing:
            raise store.InputsGone(f"dataset {dataset_id} no longer has demos {', '.join(missing[:5])}")
        names = demos
    todo = [name for name in names if not blobs.exists(video_key(dataset, name, spec))]
    return dataset, todo, len(names) - len(todo)


def store_video(database: Database, blobs: BlobStore, dataset: Dataset, key: str, path: Path) -> None:
    """Store one made video, unless its dataset was deleted while it rendered (cancelled, then deleted: the
    worker hears of the cancel only at its next heartbeat). The row is read after the blob is stored, so a
    deletion either commits first, and the video is taken back here (InputsGone ends the job), or commits after,
    and its own sweep of the dataset's videos (`server.videos.service.delete_dataset_videos`) lists this one."""
    blobs.put_file(key, path)  # a move, on a local blob store
    with database.transaction(write=False) as session:
        # by the file's hash, as the key is: the same bytes uploaded again are a dataset these videos show
        alive = session.scalar(select(Dataset.id).where(Dataset.sha256 == dataset.sha256))
    if alive is None:
        blobs.delete(key)
        raise store.InputsGone(f"dataset {dataset.id} was deleted while its videos were made")


def run(job: JobContext) -> None:
    from worker.video import VideoReport, render_videos

    params = job.parameters
    spec = VideoSpec(size=params["size"], stride=params["stride"], camera=params["camera"])
    job.beat.report(0.0, "finding the demos without a video")
    dataset, todo, cached = _to_make(job.database, job.blobs, job.claim.read_dataset_id, params.get("demos"), spec)
    made: dict[str, dict[str, Any]] = {}

    def keep(report: VideoReport, path: Path) -> None:
        store_video(job.database, job.blobs, dataset, video_key(dataset, report.demo, spec), path)
        made[report.demo] = report.as_dict()

    if todo:
        job.beat.report(0.01, f"rendering {len(todo)} video(s)" + (f", {cached} already made" if cached else ""))
        try:
            render_videos(job.dataset_path(dataset.blob_key), todo, job.work / "videos", spec,
                          workers=job.settings.video_workers or None, progress=job.beat.scaled(0.02, 0.99),
                          on_video=keep)
        except RenderUnavailable as exc:  # the file or this machine cannot render: said in the job's error
            raise ValueError(str(exc)) from exc
    job.beat.check()
    manifest = job.work / FILENAME
    manifest.write_text(json.dumps({"dataset_sha256": dataset.sha256, "spec": vars(spec), "made": made,
                                    "already_made": cached}, indent=1))
    job.store_output(manifest, FILENAME, {
        "videos": len(made), "already_made": cached, "frames": sum(r["frames"] for r in made.values()),
        "bytes": sum(r["bytes"] for r in made.values()),
        "seconds": round(sum(r["seconds"] for r in made.values()), 3)})
