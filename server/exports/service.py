"""Exports from the API's side: a request handed to the export job's submit rules, then find one, list them,
and where its file is to download.

The export job itself (its selection rules, the body that writes the file) is `server/jobs/kinds/export.py`.
"""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy import func, select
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


def numbers(session: Session, exports: list[Job]) -> dict[int, int]:
    """Each export's number among the exports of its ranking (1 for the first made), so the first export of a
    ranking is its export 1 whatever job ids other kinds took (ids are shared by every kind of job)."""
    parents = [p for p in {e.parent_job_id for e in exports} if p is not None]
    same_ranking = Job.parent_job_id.in_(parents) | Job.parent_job_id.is_(None)  # None: its ranking was deleted
    numbered = (select(Job.id, func.row_number().over(partition_by=Job.parent_job_id, order_by=Job.id).label("n"))
                .where(Job.kind == JobKind.export, same_ranking).subquery())
    wanted = [e.id for e in exports]
    return dict(session.execute(select(numbered.c.id, numbered.c.n).where(numbered.c.id.in_(wanted))).tuples().all())


@dataclass(frozen=True)
class Download:
    key: str
    size: int
    filename: str


def download(session: Session, export_id: int) -> Download:
    job = get_export(session, export_id)
    key, size = stored_output(job, "export", "download it")
    return Download(key, size, job.parameters["filename"])
