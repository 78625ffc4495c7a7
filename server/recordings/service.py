"""Recordings: queue a Rerun `.rrd` of a ranking's segment scores, find the one a URL asks for, feed the worker.

A recording is a job (kind `recording`) whose parent is the ranking job, so it gets the queue, progress
events, cancel and reclaim of every other job. Every succeeded train or score job queues one of its whole
ranking (`DISCERN_RECORD_RANKINGS`); per-demo recordings, and ones with rendered frames, are asked for.

Asked-for recordings cost worker time (rendering is about 0.1 s a frame), so each person may have only
`DISCERN_MAX_ACTIVE_RECORDINGS_PER_USER` queued or running (429 beyond), frames only up to
`DISCERN_MAX_RECORDING_IMAGE_SIZE` pixels and `DISCERN_MAX_RECORDING_FRAMES` per demo (422 beyond; the schema's
bounds stay the hard ceiling). Admins too: the limits protect the one queue everybody shares, against a looping
script as much as a hostile labeler, and an admin who needs more raises the setting. The automatic recordings
of rankings count against no one. A labeler may cancel only their own recordings; an admin any.
"""

from __future__ import annotations

import hashlib
from collections import Counter
from typing import Any

from sqlalchemy import select, text
from sqlalchemy.orm import Session

from server.auth.service import Principal
from server.db import Database, after_commit
from server.errors import Forbidden, NotFound, ServiceError, TooManyRequests, Unprocessable
from server.jobs import store
from server.jobs.queue import JobQueue
from server.jobs.service import (
    ACTIVE,
    cancel,
    get_job,
    list_children,
    ranked_dataset_id,
    ranking_job,
    stored_output,
)
from server.models import IndexedDemo, Job, JobKind, JobStatus, RankedDemo, RankedSegment
from server.recordings.schemas import RecordingCreate
from server.settings import Settings
from worker.demofile import abbreviated

KINDS = (JobKind.recording,)
FILENAME = "recording.rrd"
AUTOMATIC = "automatic"
"""The parameter that marks the recording the system queues after a ranking: it counts against no one."""


def _ranking_job(session: Session, job_id: int, error: type[ServiceError] = Unprocessable, field: str = "job_id: "
                 ) -> Job:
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


def _check_size(body: RecordingCreate, settings: Settings) -> tuple[int, int]:
    """422 past this server's frame limits. Returns the image size and frames per demo to record: what was asked
    for, or where nothing was, the default within the limits (no frame limit asked for: the server's)."""
    image_size = body.image_size
    if "image_size" not in body.model_fields_set:
        image_size = min(image_size, settings.max_recording_image_size)
    elif image_size > settings.max_recording_image_size:
        raise Unprocessable(f"image_size: {image_size} is larger than this server allows, "
                            f"{settings.max_recording_image_size} pixels (DISCERN_MAX_RECORDING_IMAGE_SIZE)")
    if body.max_frames is not None and body.max_frames > settings.max_recording_frames:
        raise Unprocessable(f"max_frames: {body.max_frames} is more than this server allows, "
                            f"{settings.max_recording_frames} frames per demo (DISCERN_MAX_RECORDING_FRAMES)")
    return image_size, settings.max_recording_frames if body.max_frames is None else body.max_frames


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


def create_recording(session: Session, queue: JobQueue, body: RecordingCreate, principal: Principal,
                     settings: Settings) -> Job:
    job = _ranking_job(session, body.job_id)
    if not _has_segments(session, job.id):
        raise Unprocessable(f"job_id: job {job.id}'s ranking ({job.method}) has no segment scores to record")
    demos = None if body.demos is None else _check_demos(session, job, body.demos)
    image_size, max_frames = _check_size(body, settings)
    _check_active(session, principal, settings)
    recording = _new_recording(session, job, demos, principal.name, render=body.render,
                               frame_stride=body.frame_stride, image_size=image_size, max_frames=max_frames)
    after_commit(session, lambda: queue.enqueue(recording.id))
    return recording


def queue_ranking_recording(database: Database, job_id: int) -> int | None:
    """After a ranking job succeeded: queue the recording of its whole ranking (no rendered frames), unless it
    has no segment scores. The caller enqueues the returned id; if it cannot, the worker's sweep will."""
    with database.transaction() as session:
        job = session.get(Job, job_id)
        if job is None or job.status != JobStatus.succeeded or not _has_segments(session, job_id):
            return None
        return _new_recording(session, job, None, job.created_by, render=False, frame_stride=5,
                              image_size=128, max_frames=None, **{AUTOMATIC: True}).id


def get_recording(session: Session, recording_id: int) -> Job:
    return get_job(session, recording_id, KINDS, "recording")


def cancel_recording(session: Session, recording_id: int, principal: Principal) -> Job:
    """A labeler may stop only the recordings they asked for (the work is theirs); an admin may stop any."""
    recording = get_recording(session, recording_id)
    if not principal.is_admin and recording.created_by != principal.name:
        raise Forbidden(f"recording {recording_id} was asked for by {recording.created_by!r}: a labeler may cancel "
                        "only their own recordings (an admin may cancel any)")
    return cancel(session, recording_id, principal, KINDS, "recording")


def list_recordings(session: Session, *, offset: int, limit: int, job_id: int | None) -> tuple[list[Job], int]:
    return list_children(session, JobKind.recording, offset=offset, limit=limit, job_id=job_id)


def stored_file(recording: Job) -> tuple[str, int]:
    return stored_output(recording, "recording", "its file is there")


def latest_for(session: Session, job_id: int, demo: str | None) -> Job:
    """The newest succeeded recording of job `job_id`'s whole ranking (demo None) or of that one demo; else the
    newest one still on its way (409 from `stored_file`); else 404 saying how to make one."""
    job = _ranking_job(session, job_id, NotFound, "")
    if demo is not None and session.scalar(
            select(RankedDemo.rank).join(IndexedDemo, IndexedDemo.id == RankedDemo.demo_id)
            .where(RankedDemo.job_id == job_id, IndexedDemo.name == demo)) is None:
        raise NotFound(f"demo {demo!r} is not in job {job_id}'s ranking")
    wanted = None if demo is None else [demo]
    candidates = [r for r in session.scalars(select(Job).where(Job.kind == JobKind.recording,
                                                               Job.parent_job_id == job.id).order_by(Job.id.desc()))
                  if r.parameters.get("demos") == wanted]
    for status in (JobStatus.succeeded, JobStatus.running, JobStatus.queued):
        for recording in candidates:
            if recording.status == status:
                return recording
    body = f'{{"job_id": {job_id}}}' if demo is None else f'{{"job_id": {job_id}, "demos": ["{demo}"]}}'
    what = f"job {job_id}'s ranking" if demo is None else f"demo {demo!r} of job {job_id}"
    raise NotFound(f"no recording of {what}: make one with POST /api/v1/recordings {body}")


def load_records(database: Database, job_id: int, demos: list[str] | None) -> list[dict[str, Any]]:
    """What the worker draws, per demo best first: name, rank, score, fraction good, predicted label, and the
    segments' start and end frames, critic scores and GMM labels."""
    with database.transaction(write=False) as session:
        query = (select(IndexedDemo.id, IndexedDemo.name, RankedDemo.rank, RankedDemo.score, RankedDemo.fraction_good,
                        RankedDemo.label).join(RankedDemo, RankedDemo.demo_id == IndexedDemo.id)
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
                                       .where(RankedSegment.job_id == job_id, RankedSegment.demo_id.in_(list(segments)))
                                       .order_by(RankedSegment.demo_id, RankedSegment.index)):
            segments[segment.demo_id].append(segment)
        return [
            {"name": r.name, "rank": r.rank, "score": r.score, "fraction_good": r.fraction_good,
             "label": r.label.value if r.label else None,
             "starts": [s.start_frame for s in segments[r.id]], "ends": [s.end_frame for s in segments[r.id]],
             "critic": [s.critic for s in segments[r.id]],
             "labels": [s.component.value if s.component else "" for s in segments[r.id]]}
            for r in rows if segments[r.id]
        ]
