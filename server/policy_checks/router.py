from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request, Response, status
from fastapi.responses import StreamingResponse

from server.auth.deps import AdminDep, PrincipalDep
from server.bounds import Id
from server.db import SessionDep
from server.deps import API_PREFIX, BlobsDep, QueueDep
from server.downloads import blob_response
from server.jobs.kinds.policy import VIDEO_TYPE
from server.jobs.schemas import JobOut
from server.paging import PageDep
from server.policy_checks import service
from server.policy_checks.schemas import PolicyCheckCreate, PolicyCheckOut, PolicyCheckPage

router = APIRouter(prefix="/policy-checks", tags=["policy checks"])


@router.post("", response_model=PolicyCheckOut, status_code=status.HTTP_201_CREATED,
             responses={409: {"description": "The ranking job has not succeeded."},
                        422: {"description": "No such export or ranking, top_k out of range, a bad budget, or a "
                                             "dataset that cannot be simulated (the message names what it lacks)."}})
def create_check(body: PolicyCheckCreate, session: SessionDep, queue: QueueDep, principal: AdminDep) -> PolicyCheckOut:
    """Train BC-RNN on an export's demos (or a ranking's top K), roll it out in robosuite and report its success
    rate with a 95% interval; with `compare`, the same on every demo and on a random subset of the same size."""
    return PolicyCheckOut.build(service.create_check(session, queue, body, principal), API_PREFIX)


@router.get("", response_model=PolicyCheckPage)
def list_checks(
    session: SessionDep,
    _: PrincipalDep,
    page: PageDep,
    source_id: Annotated[Id | None, Query(description="Only checks of this export or ranking job.")] = None,
) -> PolicyCheckPage:
    items, total = service.list_checks(session, offset=page.offset, limit=page.limit, source_id=source_id)
    return page.answer(PolicyCheckPage, [PolicyCheckOut.build(j, API_PREFIX) for j in items], total)


@router.get("/{check_id}", response_model=PolicyCheckOut)
def get_check(check_id: Id, session: SessionDep, _: PrincipalDep) -> PolicyCheckOut:
    return PolicyCheckOut.build(service.get_check(session, check_id), API_PREFIX)


@router.post("/{check_id}/cancel", response_model=JobOut)
def cancel_check(check_id: Id, session: SessionDep, principal: AdminDep) -> JobOut:
    return JobOut.build(service.cancel_check(session, check_id, principal))


@router.head("/{check_id}/videos/{name}", include_in_schema=False)
@router.get("/{check_id}/videos/{name}", response_class=StreamingResponse,
            responses={200: {"content": {VIDEO_TYPE: {}}, "description": "The rollout's MP4."},
                       404: {"description": "No such check, or no such video of it."},
                       409: {"description": "The check has not succeeded."}})
def check_video(check_id: Id, name: str, request: Request, session: SessionDep, blobs: BlobsDep,
                _: PrincipalDep) -> Response:
    """One filmed rollout (`rollout_<episode>.mp4`), with byte ranges; `?access_token=` for a `<video>`."""
    key, size = service.video(session, check_id, name)
    return blob_response(request, blobs, key, size, media_type=VIDEO_TYPE, headers={})
