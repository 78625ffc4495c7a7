"""Recording jobs: a Rerun `.rrd` of a ranking's segment scores, for its whole ranking or the demos asked for.

A recording's parent is the ranking job, and every succeeded train or score job queues one of its whole
ranking (`DISCERN_RECORD_RANKINGS`, `queue_ranking_recording`). Asked-for recordings cost worker time
(rendering is about 0.1 s a frame), so each person may have only `DISCERN_MAX_ACTIVE_RECORDINGS_PER_USER`
queued or running (429 beyond), frames only up to `DISCERN_MAX_RECORDING_IMAGE_SIZE` pixels and
`DISCERN_MAX_RECORDING_FRAMES` per demo (422 beyond; the schema's bounds stay the hard ceiling). Admins too:
the limits protect the one queue everybody shares, and an admin who needs more raises the setting. The
automatic recordings of rankings count against no one. The body reads the stored segment scores, draws them
(`worker/recording.py`) and stores the one file.
"""

from __future__ import annotations

import hashlib
from collections import Counter
from typing import TYPE_CHECKING, Any, Literal

from sqlalchemy import select, text
from sqlalchemy.orm import Session

from server.auth.service import Principal
from server.db import Database
from server.errors import ServiceError, TooManyRequests, Unprocessable
from server.jobs import store
from server.jobs.context import JobContext
from server.jobs.queue import JobQueue
from server.jobs.service import ACTIVE, enqueue_after_commit, ranked_dataset_id, ranking_job
from server.models import IndexedDemo, Job, JobKind, JobStatus, RankedDemo, RankedSegment
from server.settings import Settings
from worker.demofile import abbreviated

if TYPE_CHECKING:  # worker.recording loads rerun: only the body, in a worker, imports it
    from worker.recording import DemoRecord

FILENAME = "recording.rrd"
AUTOMATIC = "automatic"
"""The parameter that marks the recording the system queues after a ranking: it counts against no one."""
DEFAULT_FRAME_STRIDE = 5
DEFAULT_IMAGE_SIZE = 128


# ------------------------------------------------------------------ submit


def recorded_ranking(session: Session, job_id: int, error: type[ServiceError] = Unprocessable,
                     field: str = "job_id: ") -> Job:
    """The succeeded ranking job a recording shows (`ranking_job`, in a recording's words)."""
    return ranking_job(session, job_id, error=error, field=field,
                       wrong_kind="; recordings show the ranking of a train or score job",
                       then="record its ranking", show_progress=False)


def _has_segments(session: Session, job_id: int) -> bool:
    return session.scalar(select(RankedSegment.job_id).where(RankedSegment.job_id == job_id).limit(1)) is not None


def _check_demos(session: Session, job: Job, demos: list[str]) -> list[str]:
    """The asked-for demos in ranking order; 422 naming any that the ranking lacks or that repeat."""
    repeated = sorted(d for d, n in Counter(demos).items() if n > 1)
    if repeated:
        raise Unprocessable(f"demos: listed more than once: {abbreviated(repeated)}")
    ranked = dict(session.execute(select(IndexedDemo.name, RankedDemo.rank)
                                  .join(RankedDemo, RankedDemo.demo_id == IndexedDemo.id)
                                  .where(RankedDemo.job_id == job.id, IndexedDemo.name.in_(demos))).all())
    unknown = [d for d in demos if d not in ranked]
    if unknown:
        raise Unprocessable(f"demos: not in job {job.id}'s ranking: {abbreviated(unknown)}")
    return sorted(demos, key=ranked.__getitem__)


def _new_recording(session: Session, job: Job, demos: list[str] | None, created_by: str, **options: Any) -> Job:
    return store.new_job(session, kind=JobKind.recording, dataset_id=ranked_dataset_id(job), parent_job_id=job.id,
                         method=job.method, created_by=created_by, parameters={"demos": demos, **options})


def _check_size(settings: Settings, image_size: int | None, max_frames: int | None) -> tuple[int, int]:
    """422 past this server's frame limits. Returns the image size and frames per demo to record: what was asked
    for, or where nothing was (None), the default within the limits (no frame limit asked for: the server's)."""
    if image_size is None:
        image_size = min(DEFAULT_IMAGE_SIZE, settings.max_recording_image_size)
    elif image_size > settings.max_recording_image_size:
        raise Unprocessable(f"image_size: {image_size} is larger than this server allows, "
                            f"{settings.max_recording_image_size} pixels (DISCERN_MAX_RECORDING_IMAGE_SIZE)")
    if max_frames is not None and max_frames > settings.max_recording_frames:
        raise Unprocessable(f"max_frames: {max_frames} is more than this server allows, "
                            f"{settings.max_recording_frames} frames per demo (DISCERN_MAX_RECORDING_FRAMES)")
    return image_size, settings.max_recording_frames if max_frames is None else max_frames


def _lock_person(session: Session, name: str) -> None:
    """Serialise one person's recording requests until the transaction ends, so two at once cannot both pass
    the count. SQLite's write transactions are serialised already (BEGIN IMMEDIATE)."""
    if session.get_bind().dialect.name == "postgresql":
        key = int.from_bytes(hashlib.sha256(f"discern-recordings:{name}".encode()).digest()[:8], "big", signed=True)
        session.execute(text("SELECT pg_advisory_xact_lock(:key)"), {"key": key})


def _check_active(session: Session, principal: Principal, settings: Settings) -> None:
    """429 when the caller already has as many recordings queued or running as one person may."""
    _lock_person(session, principal.name)
    limit = settings.max_active_recordings_per_user
    asked: list[dict[str, Any]] = list(session.scalars(
        select(Job.parameters).where(Job.kind == JobKind.recording, Job.status.in_(ACTIVE),
                                     Job.created_by == principal.name)))
    active = sum(1 for params in asked if not params.get(AUTOMATIC))
    if active >= limit:
        raise TooManyRequests(f"{principal.name!r} already has {active} recording(s) queued or running, the most "
                              f"one person may have at once ({limit}, DISCERN_MAX_ACTIVE_RECORDINGS_PER_USER): "
                              "wait for one to finish, or cancel one")


def submit(session: Session, queue: JobQueue, principal: Principal, settings: Settings, *, job_id: int,
           demos: list[str] | None = None, render: bool | None = None, frame_stride: int = DEFAULT_FRAME_STRIDE,
           image_size: int | None = None, max_frames: int | None = None) -> Job:
    """Queue a recording of job `job_id`'s ranking (of `demos` only, if given); `image_size` None: the default."""
    job = recorded_ranking(session, job_id)
    if not _has_segments(session, job.id):
        raise Unprocessable(f"job_id: job {job.id}'s ranking ({job.method}) has no segment scores to record")
    chosen = None if demos is None else _check_demos(session, job, demos)
    image_size, max_frames = _check_size(settings, image_size, max_frames)
    _check_active(session, principal, settings)
    recording = _new_recording(session, job, chosen, principal.name, render=render, frame_stride=frame_stride,
                               image_size=image_size, max_frames=max_frames)
    enqueue_after_commit(session, queue, recording.id)
    return recording


def queue_ranking_recording(database: Database, job_id: int) -> int | None:
    """After a ranking job succeeded: queue the recording of its whole ranking (no rendered frames), unless it
    has no segment scores. The caller enqueues the returned id; if it cannot, the worker's sweep will."""
    with database.transaction() as session:
        job = session.get(Job, job_id)
        if job is None or job.status != JobStatus.succeeded or not _has_segments(session, job_id):
            return None
        return _new_recording(session, job, None, job.created_by, render=False, frame_stride=DEFAULT_FRAME_STRIDE,
                              image_size=DEFAULT_IMAGE_SIZE, max_frames=None, **{AUTOMATIC: True}).id


# ------------------------------------------------------------------ body and output


def load_records(database: Database, job_id: int, demos: list[str] | None) -> list[DemoRecord]:
    """What the body draws, per demo best first: its rank, score, fraction good and predicted label, and its
    segments' start and end frames, critic scores and GMM labels, as `worker/recording.py` takes them."""
    import numpy as np

    from worker.recording import DemoRecord

    with database.transaction(write=False) as session:
        query = (select(IndexedDemo.id, IndexedDemo.name, RankedDemo.rank, RankedDemo.score,
                        RankedDemo.fraction_good, RankedDemo.label)
                 .join(RankedDemo, RankedDemo.demo_id == IndexedDemo.id)
                 .where(RankedDemo.job_id == job_id).order_by(RankedDemo.rank))
        if demos is not None:
            query = query.where(IndexedDemo.name.in_(demos))
        rows = session.execute(query).all()
        if demos is not None and len(rows) != len(demos):
            found = {r.name for r in rows}
            raise store.InputsGone(f"job {job_id}'s ranking no longer has demos "
                                   f"{abbreviated([d for d in demos if d not in found])}")
        if not rows:
            raise store.InputsGone(f"job {job_id}'s ranking is gone")
        segments: dict[int, list[RankedSegment]] = {r.id: [] for r in rows}
        for segment in session.scalars(select(RankedSegment)
                                       .where(RankedSegment.job_id == job_id,
                                              RankedSegment.demo_id.in_(list(segments)))
                                       .order_by(RankedSegment.demo_id, RankedSegment.index)):
            segments[segment.demo_id].append(segment)
        return [
            DemoRecord(r.name, np.asarray([s.start_frame for s in segments[r.id]]),
                       np.asarray([s.end_frame for s in segments[r.id]]),
                       np.asarray([s.critic for s in segments[r.id]]),
                       [s.component.value if s.component else "" for s in segments[r.id]], r.score,
                       r.fraction_good, r.label.value if r.label else None, r.rank)
            for r in rows if segments[r.id]
        ]


def run(job: JobContext) -> None:
    from worker.recording import RenderUnavailable, write_recording

    params, claim = job.parameters, job.claim
    inputs = job.inputs()
    assert claim.parent_job_id is not None  # a recording is made of a ranking job
    job.beat.report(0.0, "reading the segment scores")
    records = load_records(job.database, claim.parent_job_id, params["demos"])
    job.beat.check()
    target = job.work / FILENAME
    render: bool | Literal["auto"] = "auto" if params.get("render") is None else params["render"]
    try:
        report = write_recording(
            target, job.dataset_path(inputs["dataset"]["blob_key"]), records, render=render,
            image_size=params["image_size"], frame_stride=params["frame_stride"],
            max_frames=params.get("max_frames"),
            recording_id=f"discern-job{claim.parent_job_id}-recording{claim.job_id}",
            name=f"{inputs['dataset']['name']}: job {claim.parent_job_id}", progress=job.beat.scaled(0.02, 0.97))
    except RenderUnavailable as exc:  # asked to render on a file or machine that cannot: the user's to fix
        raise ValueError(str(exc)) from exc
    job.beat.check()
    job.store_output(target, FILENAME, {
        "demos": len(report.demos), "frames": sum(report.frames.values()),
        "frame_sources": dict(sorted(Counter(report.frame_source.values()).items())),
        "notes": report.notes, "bytes": target.stat().st_size, "seconds": round(report.seconds, 3)})
