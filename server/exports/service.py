"""Exports from the API's side: a request handed to the export job's submit rules, then find one, list them,
and where its file is to download.

The export job itself (its selection rules, the body that writes the file) is `server/jobs/kinds/export.py`.
"""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy.orm import Session

from server.auth.service import Principal
from server.exports.schemas import ExportCreate
from server.jobs.kinds import export
from server.jobs.queue import JobQueue
from server.jobs.service import get_job, list_children, stored_output
from server.models import Job, JobKind


def create_export(session: Session, queue: JobQueue, body: ExportCreate, principal: Principal) -> Job:
    return export.submit(session, queue, principal, job_id=body.job_id, mode=body.mode, top_k=body.top_k,
                         min_score=body.min_score, demos=body.demos)


def get_export(session: Session, export_id: int) -> Job:
    return get_job(session, export_id, (JobKind.export,), "export")


def list_exports(session: Session, *, offset: int, limit: int, job_id: int | None) -> tuple[list[Job], int]:
    return list_children(session, JobKind.export, offset=offset, limit=limit, job_id=job_id)


@dataclass(frozen=True)
class Download:
    key: str
    size: int
    filename: str


def download(session: Session, export_id: int) -> Download:
    job = get_export(session, export_id)
    key, size = stored_output(job, "export", "download it")
    return Download(key, size, job.parameters["filename"])
