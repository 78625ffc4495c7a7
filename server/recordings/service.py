"""Recordings from the API's side: a request handed to the recording job's submit rules, then find one, cancel
it, list them, and the file a URL asks for.

The recording job itself (its limits, the automatic recording of every ranking, the body that draws the
scores) is `server/jobs/kinds/recording.py`. A labeler may cancel only their own recordings; an admin any.
"""

from __future__ import annotations

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.auth.service import Principal
from server.errors import Forbidden, NotFound
from server.jobs.kinds import recording as kind
from server.jobs.queue import JobQueue
from server.jobs.service import cancel, get_job, list_children, stored_output
from server.models import IndexedDemo, Job, JobKind, JobStatus, RankedDemo
from server.recordings.schemas import RecordingCreate
from server.settings import Settings

KINDS = (JobKind.recording,)


def create_recording(session: Session, queue: JobQueue, body: RecordingCreate, principal: Principal,
                     settings: Settings) -> Job:
    # an image size not asked for is the default within this server's limit, not the schema's default
    image_size = body.image_size if "image_size" in body.model_fields_set else None
    return kind.submit(session, queue, principal, settings, job_id=body.job_id, demos=body.demos,
                       render=body.render, frame_stride=body.frame_stride, image_size=image_size,
                       max_frames=body.max_frames)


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
    job = kind.recorded_ranking(session, job_id, NotFound, "")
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
