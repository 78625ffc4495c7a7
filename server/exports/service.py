"""Exports: pick demos from a ranking by a rule, queue the job that writes the file, serve byte ranges of it.

The selection is made at submit time and stored in the export job's parameters, so the file holds exactly the
demos the response listed, whatever happens to the ranking afterwards.
"""

from __future__ import annotations

import re
from collections import Counter
from dataclasses import dataclass
from pathlib import PurePath
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server.auth.service import Principal
from server.db import after_commit
from server.errors import Unprocessable
from server.exports.schemas import ExportCreate
from server.jobs import store
from server.jobs.queue import JobQueue
from server.jobs.service import (
    get_job,
    list_children,
    ranked_dataset_id,
    ranking_job,
    stored_output,
)
from server.jobs.store import SELECTED_KEY
from server.models import Dataset, IndexedDemo, Job, JobKind, RankedDemo
from worker.demofile import abbreviated

_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")



def _source_job(session: Session, job_id: int) -> Job:
    return ranking_job(session, job_id, error=Unprocessable, field="job_id: ",
                       wrong_kind="; exports select from the ranking of a train or score job",
                       then="export from its ranking", show_progress=False)


def _select(session: Session, job: Job, dataset: Dataset, body: ExportCreate) -> tuple[list[str], dict[str, Any]]:
    """The chosen demo names, in the order they are written, and the rule as stored."""
    ranked = (select(IndexedDemo.name).join(RankedDemo, RankedDemo.demo_id == IndexedDemo.id)
              .where(RankedDemo.job_id == job.id).order_by(RankedDemo.rank))
    if body.top_k is not None:
        return list(session.scalars(ranked.limit(body.top_k))), {"top_k": body.top_k}
    if body.min_score is not None:
        names = list(session.scalars(ranked.where(RankedDemo.score >= body.min_score)))
        if not names:
            best = session.scalar(select(func.max(RankedDemo.score)).where(RankedDemo.job_id == job.id))
            raise Unprocessable(f"min_score: no demo of job {job.id}'s ranking scores at least {body.min_score:g}"
                                f" (the best scores {best:.4g})")
        return names, {"min_score": body.min_score}
    assert body.demos is not None
    duplicates = sorted((d for d, n in Counter(body.demos).items() if n > 1), key=str)
    if duplicates:
        raise Unprocessable(f"demos: listed more than once: {abbreviated(duplicates)}")
    known = set(session.scalars(select(IndexedDemo.name).where(IndexedDemo.dataset_id == dataset.id)))
    unknown = [d for d in body.demos if d not in known]
    if unknown:
        raise Unprocessable(f"demos: dataset {dataset.id} ({dataset.name!r}) has no demos {abbreviated(unknown)}")
    return list(body.demos), {"demos": len(body.demos)}


def _filename(dataset: Dataset, mode: str, export_id: int) -> str:
    stem = _UNSAFE.sub("_", PurePath(dataset.name).stem).strip("._") or "dataset"
    return f"{stem[:100]}-{mode}-export{export_id}.hdf5"


def create_export(session: Session, queue: JobQueue, body: ExportCreate, principal: Principal) -> Job:
    source = _source_job(session, body.job_id)
    dataset = session.get(Dataset, ranked_dataset_id(source))
    assert dataset is not None  # a job goes with the datasets it reads
    names, rule = _select(session, source, dataset, body)
    job = store.new_job(session, kind=JobKind.export, dataset_id=dataset.id, parent_job_id=source.id,
                        created_by=principal.name, parameters={})
    job.parameters = {"mode": body.mode, "rule": rule, "demos": names, "filter_key": SELECTED_KEY,
                      "filename": _filename(dataset, body.mode, job.id)}
    session.flush()
    after_commit(session, lambda: queue.enqueue(job.id))
    return job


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
