from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request, Response, status
from fastapi.responses import StreamingResponse
from sqlalchemy.orm import Session

from server.auth.deps import AdminDep, PrincipalDep
from server.bounds import Id
from server.db import SessionDep
from server.deps import API_PREFIX, BlobsDep, QueueDep
from server.downloads import blob_response
from server.exports import service
from server.exports.schemas import ExportCreate, ExportOut, ExportPage
from server.jobs.schemas import JobOut
from server.jobs.service import cancel
from server.models import Job, JobKind
from server.paging import PageDep

router = APIRouter(prefix="/exports", tags=["exports"])


@router.post("", response_model=ExportOut, status_code=status.HTTP_201_CREATED,
             responses={409: {"description": "The ranking job has not succeeded."},
                        422: {"description": "No such job, demos or rule; nothing selected."}})
def create_export(body: ExportCreate, session: SessionDep, queue: QueueDep, principal: AdminDep) -> ExportOut:
    """Select demos from a job's ranking (top-K, minimum score or a list) and write them to a new HDF5 file."""
    return _out(session, service.create_export(session, queue, body, principal))


@router.get("", response_model=ExportPage)
def list_exports(
    session: SessionDep,
    _: PrincipalDep,
    page: PageDep,
    job_id: Annotated[Id | None, Query(description="Only exports of this ranking job.")] = None,
) -> ExportPage:
    items, total = service.list_exports(session, offset=page.offset, limit=page.limit, job_id=job_id)
    numbers = service.numbers(session, items)
    return page.answer(ExportPage, [ExportOut.build(j, API_PREFIX, numbers[j.id]) for j in items], total)


@router.get("/{export_id}", response_model=ExportOut)
def get_export(export_id: Id, session: SessionDep, _: PrincipalDep) -> ExportOut:
    return _out(session, service.get_export(session, export_id))


def _out(session: Session, job: Job) -> ExportOut:
    return ExportOut.build(job, API_PREFIX, service.numbers(session, [job])[job.id])


@router.post("/{export_id}/cancel", response_model=JobOut)
def cancel_export(export_id: Id, session: SessionDep, principal: AdminDep) -> JobOut:
    return JobOut.build(cancel(session, export_id, principal, (JobKind.export,), "export"))


@router.head("/{export_id}/download", include_in_schema=False)
@router.get(
    "/{export_id}/download", response_class=StreamingResponse,
    responses={200: {"content": {"application/x-hdf5": {}}, "description": "The whole file."},
               206: {"description": "The requested byte range (`Range: bytes=a-b`)."},
               409: {"description": "The export has not succeeded."},
               416: {"description": "The range starts past the end of the file."}})
def download_export(export_id: Id, request: Request, session: SessionDep, blobs: BlobsDep,
                    _: PrincipalDep) -> Response:
    """The exported file, streamed, with Content-Length; one byte range per request (resumable downloads)."""
    found = service.download(session, export_id)
    return blob_response(request, blobs, found.key, found.size, media_type="application/x-hdf5",
                         headers={"Content-Disposition": f'attachment; filename="{found.filename}"'})
