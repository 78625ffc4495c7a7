from __future__ import annotations

import re
from typing import Annotated

from fastapi import APIRouter, Query, Request, Response, status

from server.auth.deps import PrincipalDep
from server.bounds import Id
from server.db import SessionDep
from server.deps import API_PREFIX, BlobsDep, QueueDep, SettingsDep
from server.downloads import blob_response
from server.jobs.schemas import JobOut
from server.models import Job
from server.paging import PageDep
from server.recordings import service
from server.recordings.schemas import RecordingCreate, RecordingOut, RecordingPage

router = APIRouter(tags=["recordings"])

RRD_TYPE = "application/octet-stream"
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")
_RRD_RESPONSES: dict[int | str, dict] = {
    200: {"content": {RRD_TYPE: {}}, "description": "The Rerun recording (`Range` requests answer 206)."},
    404: {"description": "No such job or demo, or no recording of it yet (the message says how to make one)."},
    409: {"description": "The recording is still queued or running, or failed."},
}


@router.post("/recordings", response_model=RecordingOut, status_code=status.HTTP_201_CREATED,
             responses={409: {"description": "The ranking job has not succeeded."},
                        422: {"description": "No such job; demos not in its ranking; no segment scores; frames "
                                             "larger or more than this server allows."},
                        429: {"description": "The caller already has as many recordings queued or running as "
                                             "one person may."}})
def create_recording(body: RecordingCreate, session: SessionDep, queue: QueueDep, settings: SettingsDep,
                     principal: PrincipalDep) -> RecordingOut:
    """Queue a Rerun recording of a ranking (or of some of its demos): segment scores, labels, channels, frames.
    Any role may ask: it only shows what the ranking already holds (within the server's recording limits)."""
    return RecordingOut.build(service.create_recording(session, queue, body, principal, settings), API_PREFIX)


@router.get("/recordings", response_model=RecordingPage)
def list_recordings(
    session: SessionDep,
    _: PrincipalDep,
    page: PageDep,
    job_id: Annotated[Id | None, Query(description="Only recordings of this ranking job.")] = None,
) -> RecordingPage:
    items, total = service.list_recordings(session, offset=page.offset, limit=page.limit, job_id=job_id)
    return page.answer(RecordingPage, [RecordingOut.build(j, API_PREFIX) for j in items], total)


@router.get("/recordings/{recording_id}", response_model=RecordingOut)
def get_recording(recording_id: Id, session: SessionDep, _: PrincipalDep) -> RecordingOut:
    return RecordingOut.build(service.get_recording(session, recording_id), API_PREFIX)


@router.post("/recordings/{recording_id}/cancel", response_model=JobOut,
             responses={403: {"description": "A labeler's cancel of someone else's recording."}})
def cancel_recording(recording_id: Id, session: SessionDep, principal: PrincipalDep) -> JobOut:
    return JobOut.build(service.cancel_recording(session, recording_id, principal))


def _rrd(request: Request, blobs: BlobsDep, recording: Job, filename: str) -> Response:
    """CORS is open because a viewer on another origin (app.rerun.io, `rerun --serve-web`) fetches the file with
    `?access_token=`, never with cookies, so no credentials ride along that the header would expose."""
    key, size = service.stored_file(recording)
    return blob_response(request, blobs, key, size, media_type=RRD_TYPE, headers={
        "Access-Control-Allow-Origin": "*",
        "Access-Control-Expose-Headers": "Content-Length, Content-Range, Accept-Ranges, ETag",
        "Cache-Control": "no-cache",
        "Content-Disposition": f'attachment; filename="{filename}"',
    })


@router.head("/recordings/{recording_id}/recording.rrd", include_in_schema=False)
@router.get("/recordings/{recording_id}/recording.rrd", responses=_RRD_RESPONSES)
def download_recording(recording_id: Id, request: Request, session: SessionDep, blobs: BlobsDep,
                       _: PrincipalDep) -> Response:
    """One recording's `.rrd` file."""
    recording = service.get_recording(session, recording_id)
    return _rrd(request, blobs, recording, f"discern-recording{recording.id}.rrd")


@router.head("/jobs/{job_id}/recording.rrd", include_in_schema=False)
@router.get("/jobs/{job_id}/recording.rrd", responses=_RRD_RESPONSES)
def job_recording(job_id: Id, request: Request, session: SessionDep, blobs: BlobsDep, _: PrincipalDep) -> Response:
    """The newest recording of the job's whole ranking (each succeeded train or score job queues one)."""
    return _rrd(request, blobs, service.latest_for(session, job_id, None), f"discern-job{job_id}.rrd")


@router.head("/jobs/{job_id}/demos/{demo}/recording.rrd", include_in_schema=False)
@router.get("/jobs/{job_id}/demos/{demo}/recording.rrd", responses=_RRD_RESPONSES)
def demo_recording(job_id: Id, demo: str, request: Request, session: SessionDep, blobs: BlobsDep,
                   _: PrincipalDep) -> Response:
    """The newest recording of this one ranked demo (`POST /recordings` with `"demos": [demo]` makes one)."""
    return _rrd(request, blobs, service.latest_for(session, job_id, demo), f"discern-job{job_id}-{_UNSAFE.sub('_', demo)}.rrd")
