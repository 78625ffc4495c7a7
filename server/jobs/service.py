"""Jobs from the API's side: submit (checked, with the label snapshot), read, cancel, rankings, timelines.

A job is enqueued only once the request's transaction has committed, so a worker never sees an id whose row
does not exist yet; if the enqueue itself fails, the job stays queued in SQL and the next worker to start (or
a worker's sweep, once the queue runs dry) enqueues it again.
"""

from __future__ import annotations

from typing import Any

from sqlalchemy import Select, UnaryExpression, delete, func, or_, select, update
from sqlalchemy.orm import Session

from server.auth.service import Principal
from server.blobstore import BlobStore
from server.datasets.service import get_dataset
from server.db import after_commit, rowcount
from server.errors import Conflict, NotFound, ServiceError, Unprocessable
from server.jobs import store
from server.jobs.hyperparameters import build_config
from server.jobs.queue import JobQueue
from server.jobs.schemas import JobCreate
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
from worker.demofile import demo_sort_key
from worker.l2d.config import L2DConfig
from worker.methods import LABEL_FREE, SAVABLE, make_method, obs_keys_of

ACTIVE = (JobStatus.queued, JobStatus.running)
TRAINABLE = SAVABLE + LABEL_FREE  # what a train job may use; the label-free ones save no model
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


def _referenced_dataset(session: Session, dataset_id: int, field: str) -> Dataset:
    dataset = session.get(Dataset, dataset_id)
    if dataset is None:
        raise Unprocessable(f"{field}: no dataset with id {dataset_id}")
    return dataset


def _check_obs_keys(dataset: Dataset, keys: tuple[str, ...] | list[str], why: str) -> None:
    missing = [k for k in keys if k not in dataset.obs_keys]
    if missing:
        raise Unprocessable(
            f"dataset {dataset.id} ({dataset.name!r}) lacks the obs keys {why}: {', '.join(missing)}; "
            f"it has: {', '.join(sorted(dataset.obs_keys)) or 'none'}"
        )


def _demos_to_rank(session: Session, dataset: Dataset, scope: str) -> list[str]:
    query = select(IndexedDemo.name).where(IndexedDemo.dataset_id == dataset.id).order_by(IndexedDemo.number)
    if scope == "unlabeled":
        query = query.where(IndexedDemo.label.is_(None))
    names = list(session.scalars(query))
    if not names:
        raise Unprocessable(f"dataset {dataset.id} ({dataset.name!r}) has no unlabeled demos to rank; "
                            "ask for scope 'all' to rank every demo")
    return names


def _label_snapshot(session: Session, dataset: Dataset) -> dict[str, str]:
    rows = session.execute(select(IndexedDemo.name, IndexedDemo.label).where(IndexedDemo.dataset_id == dataset.id,
                                                                              IndexedDemo.label.is_not(None)))
    return {name: label.value for name, label in sorted(rows, key=lambda r: demo_sort_key(r[0]))
            if label is not None}  # none is: the WHERE; said again for the type


def _check_labels(snapshot: dict[str, str], config: L2DConfig, dataset: Dataset) -> None:
    """The library's own rule (fewer than two quality levels, or too few demos per level), as a 422."""
    from worker.l2d.data import NotEnoughLabels, check_labels

    try:
        check_labels(snapshot, config.min_demos_per_level)
    except NotEnoughLabels as exc:
        raise Unprocessable(f"dataset {dataset.id} ({dataset.name!r}) cannot train a model: {exc}") from None


def _enqueue_after_commit(session: Session, queue: JobQueue, job_id: int) -> None:
    after_commit(session, lambda: queue.enqueue(job_id))


def submit(session: Session, queue: JobQueue, body: JobCreate, principal: Principal) -> Job:
    if body.kind == JobKind.export:
        raise Unprocessable("kind: exports are made with POST /api/v1/exports")
    if body.kind == JobKind.recording:
        raise Unprocessable("kind: recordings are made with POST /api/v1/recordings")
    if body.kind == JobKind.train:
        return _submit_train(session, queue, body, principal)
    return _submit_score(session, queue, body, principal)


def _submit_train(session: Session, queue: JobQueue, body: JobCreate, principal: Principal) -> Job:
    if body.model_job_id is not None:
        raise Unprocessable("model_job_id: only score jobs use another job's model")
    method = body.method or "l2d"
    if method not in TRAINABLE:
        raise Unprocessable(f"method: unknown or unsupported method {method!r}; jobs train one of: "
                            f"{', '.join(TRAINABLE)}")
    label_free = method in LABEL_FREE
    if label_free and body.hyperparameters:
        raise Unprocessable(f"hyperparameters: {method} needs no labels and has no hyperparameters; send none")
    config = build_config(body.hyperparameters)
    # What the method reads: L2DConfig's obs keys for a learned one, its own (maybe none) for a label-free one.
    keys = obs_keys_of(make_method(method)) if label_free else config.obs_keys
    dataset = _referenced_dataset(session, body.dataset_id, "dataset_id")
    _check_obs_keys(dataset, keys, "to train on" if not label_free else f"{method} reads")
    ranked = dataset
    if body.target_dataset_id is not None and body.target_dataset_id != dataset.id:
        ranked = _referenced_dataset(session, body.target_dataset_id, "target_dataset_id")
        _check_obs_keys(ranked, keys, "the model is trained on" if not label_free else f"{method} reads")
    snapshot = _label_snapshot(session, dataset)
    if not label_free:  # a label-free method ranks a dataset no one has labeled; the snapshot is only a record
        _check_labels(snapshot, config, dataset)
    scope = body.scope or ("unlabeled" if ranked is dataset else "all")
    job = store.new_job(
        session, kind=JobKind.train, dataset_id=dataset.id,
        target_dataset_id=None if ranked is dataset else ranked.id, method=method, created_by=principal.name,
        parameters={"config": None if label_free else config.to_json(), "hyperparameters": body.hyperparameters,
                    "labels": snapshot, "scope": scope, "rank_demos": _demos_to_rank(session, ranked, scope)},
    )
    _enqueue_after_commit(session, queue, job.id)
    return job


def _submit_score(session: Session, queue: JobQueue, body: JobCreate, principal: Principal) -> Job:
    for field, value in (("target_dataset_id", body.target_dataset_id), ("method", body.method)):
        if value is not None:
            raise Unprocessable(f"{field}: not used by score jobs (the model job decides the method)")
    if body.hyperparameters:
        raise Unprocessable("hyperparameters: a score job uses its model's; only train jobs take them")
    if body.model_job_id is None:
        raise Unprocessable("model_job_id: a score job needs the train job whose model it uses")
    parent = session.get(Job, body.model_job_id)
    if parent is None:
        raise Unprocessable(f"model_job_id: no job with id {body.model_job_id}")
    if parent.kind != JobKind.train:
        raise Unprocessable(f"model_job_id: job {parent.id} is {a_kind(parent.kind.value)} job; only train jobs "
                            "have a model")
    if parent.method in LABEL_FREE:
        raise Unprocessable(f"model_job_id: job {parent.id} ranked with {parent.method}, which needs no labels and "
                            f"keeps no model; to rank dataset {body.dataset_id} with it, submit a train job with "
                            f"method {parent.method!r} (or read GET /api/v1/datasets/{body.dataset_id}/suggested-order)")
    if parent.status != JobStatus.succeeded or not parent.output_key:
        raise Conflict(f"job {parent.id} is {parent.status.value}: its model is there once it has succeeded")
    dataset = _referenced_dataset(session, body.dataset_id, "dataset_id")
    config = parent.parameters["config"]
    _check_obs_keys(dataset, config["obs_keys"], f"job {parent.id}'s model was trained on")
    scope = body.scope or "all"
    job = store.new_job(
        session, kind=JobKind.score, dataset_id=dataset.id, parent_job_id=parent.id, method=parent.method,
        created_by=principal.name,
        parameters={"config": config, "model_key": parent.output_key, "scope": scope,
                    "rank_demos": _demos_to_rank(session, dataset, scope)},
    )
    _enqueue_after_commit(session, queue, job.id)
    return job


def get_job(session: Session, job_id: int, kinds: tuple[JobKind, ...] | None = None, what: str = "job") -> Job:
    job = session.get(Job, job_id)
    if job is None or (kinds is not None and job.kind not in kinds):
        raise NotFound(f"no {what} with id {job_id}")
    return job


def list_jobs(session: Session, *, offset: int, limit: int, dataset_id: int | None,
              kinds: list[JobKind], statuses: list[JobStatus]) -> tuple[list[Job], int]:
    query: Select[Any] = select(Job)
    if dataset_id is not None:
        query = query.where(or_(Job.dataset_id == dataset_id, Job.target_dataset_id == dataset_id))
    if kinds:
        query = query.where(Job.kind.in_(kinds))
    if statuses:
        query = query.where(Job.status.in_(statuses))
    total = session.scalar(select(func.count()).select_from(query.subquery())) or 0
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
    `show_progress` is False."""
    job = session.get(Job, job_id)
    if job is None:
        raise error(f"{field}no job with id {job_id}")
    if job.kind not in RANKING_KINDS:
        raise error(f"{field}job {job_id} is {a_kind(job.kind.value)} job{wrong_kind}")
    if job.status != JobStatus.succeeded:
        done = f" ({job.progress:.0%})" if show_progress and job.status == JobStatus.running else ""
        raise Conflict(f"job {job_id} is {job.status.value}{done}: {then} once it has succeeded")
    return job


def ranked_dataset_id(job: Job) -> int:
    return job.target_dataset_id or job.dataset_id


def ranking(session: Session, job_id: int, *, offset: int, limit: int, sort: str
            ) -> tuple[Job, list[tuple[RankedDemo, IndexedDemo]], int]:
    job = ranking_job(session, job_id)
    total = session.scalar(select(func.count()).select_from(RankedDemo).where(RankedDemo.job_id == job_id)) or 0
    descending = sort.startswith("-")
    column = RANKING_SORT[sort.lstrip("-")]
    order: list[UnaryExpression[Any]] = [column.desc() if descending else column.asc(), RankedDemo.rank.asc()]
    rows = session.execute(
        select(RankedDemo, IndexedDemo).join(IndexedDemo, IndexedDemo.id == RankedDemo.demo_id)
        .where(RankedDemo.job_id == job_id).order_by(*order).offset(offset).limit(limit)
    ).all()
    return job, [(r, d) for r, d in rows], total


def segments(session: Session, job_id: int, demo_name: str) -> tuple[RankedDemo, IndexedDemo, list[RankedSegment]]:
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
    return ranked, demo, found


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
    """A dataset's jobs go with it (their rows by ON DELETE CASCADE, here their blobs once that commits)."""
    keys = [k for k in session.scalars(select(Job.output_key).where(_jobs_reading(dataset.id))) if k]
    session.execute(delete(Job).where(_jobs_reading(dataset.id)).execution_options(synchronize_session=False))

    def delete_blobs() -> None:
        for key in keys:
            blobs.delete(key)

    after_commit(session, delete_blobs)
