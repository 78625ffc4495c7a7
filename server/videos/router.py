"""A demo's video: its state (JSON), the MP4 itself (streamed, seekable), and rendering a whole dataset's.

Asking for a video that is not made yet queues its making and answers 202 with the job's progress, so a page
asks again until it is ready; a file that cannot be filmed answers 422 saying what it lacks.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request, Response, status
from fastapi.responses import JSONResponse

from server.auth.deps import AdminDep, PrincipalDep
from server.bounds import Id
from server.db import SessionDep
from server.deps import API_PREFIX, BlobsDep, QueueDep, SettingsDep
from server.downloads import blob_response
from server.jobs.schemas import JobOut
from server.videos import service
from server.videos.schemas import VideoOut
from worker.video import MEDIA_TYPE

router = APIRouter(prefix="/datasets/{dataset_id}", tags=["videos"])

_STATE_RESPONSES: dict[int | str, dict] = {
    202: {"model": VideoOut, "description": "Not made yet: queued or being rendered (its job's progress)."},
    404: {"description": "No such dataset or demo."},
    422: {"description": "The file cannot be filmed (no image obs, and no robosuite states or model XML), or "
                         "the video's last job failed (ask again with `retry=true`)."},
}
Retry = Annotated[bool, Query(description="Queue the video again after its last job failed.")]


def _out(state: service.VideoState) -> VideoOut:
    job = state.job
    running = not state.ready and job is not None
    return VideoOut(
        dataset_id=state.dataset.id, demo=state.demo.name,
        status="ready" if state.ready else ("running" if job is not None and job.status.value == "running"
                                            else "queued"),
        url=f"{API_PREFIX}/datasets/{state.dataset.id}/demos/{state.demo.name}/video.mp4",
        fps=state.timing.fps, stride=state.timing.stride, frames=state.timing.frames, length=state.demo.length,
        source=state.timing.source,  # type: ignore[arg-type]
        bytes=state.size, job_id=job.id if job is not None else None,
        progress=job.progress if running and job is not None else None,
        message=job.message if running and job is not None else None)


def _waiting(state: service.VideoState) -> JSONResponse:
    return JSONResponse(_out(state).model_dump(), status_code=status.HTTP_202_ACCEPTED,
                        headers={"Retry-After": "1", "Cache-Control": "no-store"})


@router.get("/demos/{demo}/video", response_model=VideoOut, responses=_STATE_RESPONSES)
def get_video(dataset_id: Id, demo: str, session: SessionDep, queue: QueueDep, blobs: BlobsDep,
              settings: SettingsDep, principal: PrincipalDep, retry: Retry = False) -> Response:
    """The demo's video: 200 when ready; 202 while it is made (asking queues it the first time)."""
    state = service.video_state(session, queue, blobs, settings, principal, dataset_id, demo, retry=retry)
    if not state.ready:
        return _waiting(state)
    return JSONResponse(_out(state).model_dump(), headers={"Cache-Control": "no-store"})


@router.head("/demos/{demo}/video.mp4", include_in_schema=False)
@router.get("/demos/{demo}/video.mp4", responses={
    200: {"content": {MEDIA_TYPE: {}}, "description": "The H.264 MP4 (`Range` requests answer 206)."},
    **_STATE_RESPONSES})
def download_video(dataset_id: Id, demo: str, request: Request, session: SessionDep, queue: QueueDep,
                   blobs: BlobsDep, settings: SettingsDep, principal: PrincipalDep, retry: Retry = False) -> Response:
    """The demo's MP4 once made; until then 202 with its progress, as `GET .../video` answers."""
    state = service.video_state(session, queue, blobs, settings, principal, dataset_id, demo, retry=retry)
    if not state.ready or state.size is None:
        return _waiting(state)
    return blob_response(request, blobs, state.key, state.size, media_type=MEDIA_TYPE,
                         headers={"Cache-Control": "private, max-age=3600"})


@router.post("/videos", response_model=JobOut, status_code=status.HTTP_202_ACCEPTED, responses={
    404: {"description": "No such dataset."},
    422: {"description": "The file cannot be filmed; the message says what it lacks."}})
def render_videos(dataset_id: Id, session: SessionDep, queue: QueueDep, blobs: BlobsDep, settings: SettingsDep,
                  principal: AdminDep) -> JobOut:
    """Queue the videos of every demo of the dataset, on every core of a worker (those made are skipped)."""
    return JobOut.build(service.render_all(session, queue, blobs, settings, principal, dataset_id))
