"""Demo videos from the API's side: is a demo's video there, on its way, or impossible; queue what is missing.

A demo's video is made on first view: asking for it queues a video job of that one demo unless one is queued
or running already, and answers with the job's progress until the video is in the blob store. A dataset's
videos are made all at once by `render_all` (and after an upload, where the setting says so). The job kind
itself, and where videos are cached, is `server/jobs/kinds/video.py`.
"""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy.orm import Session

from server.auth.service import Principal
from server.blobstore import BlobStore
from server.datasets.service import get_dataset
from server.db import after_commit
from server.demos.service import get_demo
from server.errors import Unprocessable
from server.jobs.kinds import video as kind
from server.jobs.queue import JobQueue
from server.models import Dataset, IndexedDemo, Job, JobStatus
from server.settings import Settings


@dataclass(frozen=True)
class VideoState:
    """One demo's video as the page sees it: ready (with its blob), or the job making it."""

    dataset: Dataset
    demo: IndexedDemo
    timing: kind.Timing
    key: str
    size: int | None  # bytes, when ready
    job: Job | None  # the job making it (or that made it)

    @property
    def ready(self) -> bool:
        return self.size is not None


def video_state(session: Session, queue: JobQueue, blobs: BlobStore, settings: Settings, principal: Principal,
                dataset_id: int, demo_name: str, *, retry: bool = False) -> VideoState:
    """The demo's video, queueing its job if none is on its way: 404 for no such dataset or demo, 422 for a file
    that cannot be filmed or a video whose last job failed (`retry` queues it again)."""
    dataset = get_dataset(session, dataset_id)
    demo = get_demo(session, dataset_id, demo_name)
    spec = kind.spec_of(settings)
    source = kind.source_of(blobs, dataset, [demo.name], spec)
    timing = kind.timing(source, spec, demo.length)
    key = kind.video_key(dataset, demo.name, spec)
    if blobs.exists(key):
        return VideoState(dataset, demo, timing, key, blobs.size(key), kind.latest_job_for(session, dataset, demo.name))
    job = kind.active_job_for(session, dataset, demo.name)
    if job is None:
        last = kind.latest_job_for(session, dataset, demo.name)
        if last is not None and last.status == JobStatus.failed and not retry:
            raise Unprocessable(f"the video of {demo.name} could not be made (job {last.id}): {last.error}; "
                                "ask again with ?retry=true to try once more")
        job = kind.submit(session, queue, blobs, settings, principal, dataset, [demo.name])
    return VideoState(dataset, demo, timing, key, None, job)


def render_all(session: Session, queue: JobQueue, blobs: BlobStore, settings: Settings, principal: Principal,
               dataset_id: int) -> Job:
    """Queue the videos of every demo of the dataset (those already made are skipped by the job)."""
    return kind.submit(session, queue, blobs, settings, principal, get_dataset(session, dataset_id))


def delete_dataset_videos(session: Session, blobs: BlobStore, dataset: Dataset) -> None:
    """A dataset's videos go with it, once its deletion commits (a dataset hook, `app.state`)."""
    prefix = kind.dataset_prefix(dataset)

    def delete_blobs() -> None:
        for key in blobs.keys(prefix):
            blobs.delete(key)

    after_commit(session, delete_blobs)
