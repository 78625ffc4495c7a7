"""Jobs from the API's side, whatever their kind: read, list, cancel, a ranking and its timelines, the stored
file of a job, and the dataset hooks. Each kind's submit rules are in `server/jobs/kinds/`.

A job is enqueued only once the request's transaction has committed (`enqueue_after_commit`), so a worker never
sees an id whose row does not exist yet; if the enqueue itself fails, the job stays queued in SQL and the next
worker to start (or a worker's sweep, once the queue runs dry) enqueues it again.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import ColumnElement, UnaryExpression, delete, false, func, or_, select, update
from sqlalchemy.orm import Bundle, Session, defer

from server.auth.service import Principal
from server.blobstore import BlobStore
from server.datasets.service import get_dataset
from server.db import after_commit, rowcount
from server.errors import Conflict, NotFound, ServiceError, Unprocessable
from server.jobs.queue import JobQueue
from server.models import (
    Dataset,
    IndexedDemo,
    Job,
    JobKind,
    JobStatus,
    RankedDemo,
    RankedSegment,
    utcnow,
)

ACTIVE = (JobStatus.queued, JobStatus.running)
RANKING_KINDS = (JobKind.train, JobKind.score)
RANKING_SORT = {
    "rank": RankedDemo.rank,
    "score": RankedDemo.score,
    "fraction_good": RankedDemo.fraction_good,
    "name": IndexedDemo.number,
    "length": IndexedDemo.length,
}


def a_kind(word: str) -> str:
    return f"{'an' if word[0] in 'aeiou' else 'a'} {word}"


def enqueue_after_commit(session: Session, queue: JobQueue, job_id: int) -> None:
    """Every kind's submit ends here: the id goes on the queue only once the row is committed."""
    after_commit(session, lambda: queue.enqueue(job_id))


def get_job(session: Session, job_id: int, kinds: tuple[JobKind, ...] | None = None, what: str = "job", *,
            parameters: bool = True) -> Job:
    """`parameters=False` leaves them unread until used: a job's answer shows its summary (`Job.summary`)."""
    job = session.get(Job, job_id, options=[] if parameters else [defer(Job.parameters)])
    if job is None or (kinds is not None and job.kind not in kinds):
        raise NotFound(f"no {what} with id {job_id}")
    return job


def list_jobs(session: Session, *, offset: int, limit: int, dataset_id: int | None,
              kinds: list[JobKind], statuses: list[JobStatus], parameters: bool = True) -> tuple[list[Job], int]:
    conditions: list[ColumnElement[bool]] = []
    if dataset_id is not None:
        conditions.append(or_(Job.dataset_id == dataset_id, Job.target_dataset_id == dataset_id))
    if kinds:
        conditions.append(Job.kind.in_(kinds))
    if statuses:
        conditions.append(Job.status.in_(statuses))
    total = session.scalar(select(func.count()).select_from(Job).where(*conditions)) or 0
    query = select(Job).where(*conditions).options(*([] if parameters else [defer(Job.parameters)]))
    return list(session.scalars(query.order_by(Job.id.desc()).offset(offset).limit(limit))), total


def list_children(session: Session, kind: JobKind, *, offset: int, limit: int, job_id: int | None
                  ) -> tuple[list[Job], int]:
    """Jobs of one kind (exports, recordings), newest first; only those made from job `job_id` if given."""
    if job_id is None:
        return list_jobs(session, offset=offset, limit=limit, dataset_id=None, kinds=[kind], statuses=[])
    query = select(Job).where(Job.kind == kind, Job.parent_job_id == job_id)
    total = session.scalar(select(func.count()).select_from(query.subquery())) or 0
    return list(session.scalars(query.order_by(Job.id.desc()).offset(offset).limit(limit))), total


def cancel(session: Session, job_id: int, principal: Principal, kinds: tuple[JobKind, ...] | None = None,
           what: str = "job") -> Job:
    """Queued: it never runs. Running: its worker stops at the next training step and stores nothing."""
    get_job(session, job_id, kinds, what)
    result = session.execute(
        update(Job).where(Job.id == job_id, Job.status.in_(ACTIVE))
        .values(status=JobStatus.cancelled, finished_at=utcnow(), message=f"cancelled by {principal.name}")
        .execution_options(synchronize_session=False)
    )
    job = session.get(Job, job_id, populate_existing=True)
    assert job is not None
    if rowcount(result) != 1:
        raise Conflict(f"{what} {job_id} has already {job.status.value}; only queued or running ones can be "
                       "cancelled")
    return job


def stored_output(job: Job, what: str, then: str) -> tuple[str, int]:
    """The blob key and size of a succeeded job's file (export, recording); 409 saying why there is none."""
    if job.status == JobStatus.failed:
        raise Conflict(f"{what} {job.id} failed and has no file: {job.error}")
    if job.status != JobStatus.succeeded or not job.output_key or job.output_bytes is None:
        done = f" ({job.progress:.0%})" if job.status == JobStatus.running else ""
        raise Conflict(f"{what} {job.id} is {job.status.value}{done}: {then} once it has succeeded")
    return job.output_key, job.output_bytes


def ranking_job(session: Session, job_id: int, *, error: type[ServiceError] = NotFound, field: str = "",
                wrong_kind: str = " and has no ranking", then: str = "its ranking is there",
                show_progress: bool = True) -> Job:
    """The succeeded train or score job `job_id`, for a caller that reads its ranking (the ranking and segment
    routes, exports, recordings). No such job, or one of another kind, is `error`: a 404 by default, a 422 where the
    id came in a request body, with `field` ("job_id: ") in front naming it; `wrong_kind` ends that message. A job
    not succeeded yet is a 409 saying `then` ... "once it has succeeded", with a running job's progress unless
    `show_progress` is False. The job's parameters (its label snapshot and the names it ranks: 140 KB of JSON for
    10,000 demos) load only if the caller reads them; a ranking page never does."""
    job = session.get(Job, job_id, options=[defer(Job.parameters)])
    if job is None:
        raise error(f"{field}no job with id {job_id}")
    if job.kind not in RANKING_KINDS:
        raise error(f"{field}job {job_id} is {a_kind(job.kind.value)} job{wrong_kind}")
    if job.status != JobStatus.succeeded:
        done = f" ({job.progress:.0%})" if show_progress and job.status == JobStatus.running else ""
        raise Conflict(f"job {job_id} is {job.status.value}{done}: {then} once it has succeeded")
    return job


def ranked_dataset_id(job: Job) -> int:
    """The dataset a ranking job ranks (and its exports and recordings read)."""
    found = job.target_dataset_id or job.dataset_id
    if found is None:  # a sample job makes a dataset; ranking_job() lets none through to here
        raise Unprocessable(f"job {job.id} is {a_kind(job.kind.value)} job and reads no dataset")
    return found


def ranking(session: Session, job_id: int, *, offset: int, limit: int, sort: str
            ) -> tuple[Job, list[tuple[Any, Any]], int]:
    """One page of the job's ranking: (ranked, demo) rows of the columns the page shows. The page's ranks are
    found first, from the ranking's own rows (by rank in index order), and only those are joined to their demos:
    with the join inside the OFFSET, the database joined every row it skipped (4.2 ms for a page at offset 8,000 of a 9,000-demo ranking on SQLite, 0.2 ms
    this way, timed once).

    A ranking's ranks are 1..N (`store.finish_ranking` writes them so, in one transaction), so its size is its
    highest rank, one probe of the (job, rank) index, and a page in rank order is a range of ranks: counting
    the rows and skipping the offset's took PostgreSQL 4.5 ms of CPU a page of a 9,000-demo ranking."""
    job = ranking_job(session, job_id)
    total = session.scalar(select(func.max(RankedDemo.rank)).where(RankedDemo.job_id == job_id)) or 0
    descending = sort.startswith("-")
    key = sort.lstrip("-")
    column = RANKING_SORT[key]
    order: list[UnaryExpression[Any]] = [column.desc() if descending else column.asc()]
    query = select(_RANKED_COLUMNS, _DEMO_COLUMNS)
    if key == "rank":
        first = total - offset - limit + 1 if descending else offset + 1
        query = query.join(IndexedDemo, IndexedDemo.id == RankedDemo.demo_id).where(
            RankedDemo.job_id == job_id,
            RankedDemo.rank.between(max(first, 1), first + limit - 1) if offset < total else false())
    else:
        order.append(RankedDemo.rank.asc())  # ties by rank (ordering by the rank twice would sort again)
        ranks = select(RankedDemo.rank).where(RankedDemo.job_id == job_id)
        if column.table is IndexedDemo.__table__:  # sorted by a demo's own column
            ranks = ranks.join(IndexedDemo, IndexedDemo.id == RankedDemo.demo_id)
        page = ranks.order_by(*order).offset(offset).limit(limit).subquery()
        query = (query.join_from(RankedDemo, page, (RankedDemo.job_id == job_id) & (RankedDemo.rank == page.c.rank))
                 .join(IndexedDemo, IndexedDemo.id == RankedDemo.demo_id))
    rows = session.execute(query.order_by(*order)).all()
    return job, [(r, d) for r, d in rows], total


# What a ranking page shows of its rows and their demos, read as plain rows (`.rank`, `.name`, ...): not 50 ORM
# objects of each, nor each demo's obs and action JSON, which the page never shows.
_RANKED_COLUMNS: Bundle[Any] = Bundle("ranked", RankedDemo.rank, RankedDemo.score, RankedDemo.fraction_good,
                                      RankedDemo.label)
_DEMO_COLUMNS: Bundle[Any] = Bundle("demo", IndexedDemo.id, IndexedDemo.name, IndexedDemo.source, IndexedDemo.length,
                                    IndexedDemo.label)


def segments(session: Session, job_id: int, demo_name: str
             ) -> tuple[Job, RankedDemo, IndexedDemo, list[RankedSegment]]:
    job = ranking_job(session, job_id)
    row = session.execute(
        select(RankedDemo, IndexedDemo).join(IndexedDemo, IndexedDemo.id == RankedDemo.demo_id)
        .where(RankedDemo.job_id == job_id, IndexedDemo.name == demo_name)
    ).one_or_none()
    if row is None:
        get_dataset(session, ranked_dataset_id(job))
        raise NotFound(f"demo {demo_name!r} is not in job {job_id}'s ranking")
    ranked, demo = row
    found = list(session.scalars(select(RankedSegment).where(RankedSegment.job_id == job_id,
                                                            RankedSegment.demo_id == demo.id)
                                 .order_by(RankedSegment.index)))
    return job, ranked, demo, found


def event_state(session: Session, job_id: int) -> dict[str, Any] | None:
    """What a progress event carries; None when the job is gone."""
    job = session.get(Job, job_id)
    if job is None:
        return None
    state: dict[str, Any] = {"id": job.id, "status": job.status.value, "progress": job.progress,
                             "message": job.message}
    if job.status.finished:
        state.update(error=job.error, metrics=job.metrics)
    return state


# ---------------------------------------------------------------------- datasets' hooks


def _jobs_reading(dataset_id: int) -> Any:
    return or_(Job.dataset_id == dataset_id, Job.target_dataset_id == dataset_id)


def dataset_in_use(session: Session, dataset: Dataset) -> str | None:
    """409 on deleting a dataset while a queued or running job reads it (or uses a job that goes with it)."""
    reading = select(Job.id).where(_jobs_reading(dataset.id))
    active = session.scalars(
        select(Job).where(Job.status.in_(ACTIVE), or_(_jobs_reading(dataset.id), Job.parent_job_id.in_(reading)))
        .order_by(Job.id)
    ).all()
    if not active:
        return None
    shown = ", ".join(f"job {j.id} ({j.kind.value}, {j.status.value})" for j in active[:5])
    more = f" and {len(active) - 5} more" if len(active) > 5 else ""
    return f"{shown}{more} uses it; wait for them or cancel them"


def delete_dataset_jobs(session: Session, blobs: BlobStore, dataset: Dataset) -> None:
    """A dataset's jobs go with it (their rows by ON DELETE CASCADE, here their blobs once that commits): each
    job's output, and for a policy check the rollout videos beside it in its claim's folder."""
    rows = session.execute(select(Job.kind, Job.output_key).where(_jobs_reading(dataset.id))).all()
    keys = [key for _, key in rows if key]
    folders = [key.rsplit("/", 1)[0] + "/" for kind, key in rows if key and kind == JobKind.policy]
    session.execute(delete(Job).where(_jobs_reading(dataset.id)).execution_options(synchronize_session=False))

    def delete_blobs() -> None:
        for key in dict.fromkeys(keys + [k for folder in folders for k in blobs.keys(folder)]):
            blobs.delete(key)

    after_commit(session, delete_blobs)
