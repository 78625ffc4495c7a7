"""The job row's life, shared by the API and the workers: claim, heartbeat, results, failure, reclaim.

Every write a worker makes after claiming a job is a conditional UPDATE naming its claim token and
`status = 'running'`. A job that was cancelled, or reclaimed after its worker's heartbeat went stale, no longer
matches, so its old worker changes nothing (`ClaimLost`) and two workers never both finish one job. The same
statements work on SQLite (writers serialised by BEGIN IMMEDIATE) and PostgreSQL (row locks; the second
UPDATE re-checks its WHERE after the first commits).
"""

from __future__ import annotations

import secrets
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import timedelta
from typing import Any

from sqlalchemy import delete, insert, or_, select, update
from sqlalchemy.orm import Session

from server.db import Database, after_rollback, analyze_after_commit, rowcount
from server.models import (
    Dataset,
    IndexedDemo,
    Job,
    JobKind,
    JobStatus,
    Label,
    RankedDemo,
    RankedSegment,
    utcnow,
)
from worker.l2d.data import DemoScore, SegmentScores

MESSAGE_LENGTH = 500
ERROR_LENGTH = 20_000
_INSERT_BATCH = 5000


class ClaimLost(Exception):
    """The job is no longer this worker's: cancelled, reclaimed, or finished elsewhere."""


class InputsGone(Exception):
    """Something the job reads (a dataset, its demos) was deleted."""


@dataclass(frozen=True)
class Claim:
    """What a worker holds while it runs a job: the job's fixed inputs and the token that proves the claim."""

    job_id: int
    token: str
    worker: str
    kind: JobKind
    method: str | None
    parameters: dict[str, Any]
    dataset_id: int | None  # None only for a sample job: it makes its dataset
    target_dataset_id: int | None
    parent_job_id: int | None
    attempts: int

    @property
    def read_dataset_id(self) -> int:
        """The dataset the job reads; every kind but `sample` names one."""
        if self.dataset_id is None:
            raise InputsGone(f"{self.kind.value} job {self.job_id} names no dataset to read")
        return self.dataset_id

    @property
    def ranked_dataset_id(self) -> int:
        return self.target_dataset_id or self.read_dataset_id


def _mine(claim: Claim) -> Any:
    return (Job.id == claim.job_id) & (Job.claim_token == claim.token) & (Job.status == JobStatus.running)


def _short(text: str, limit: int) -> str:
    return text if len(text) <= limit else text[: limit - 1] + "…"


def new_job(session: Session, **values: Any) -> Job:
    job = Job(status=JobStatus.queued, progress=0.0, message="queued", attempts=0, created_at=utcnow(), **values)
    session.add(job)
    session.flush()
    return job


def claim(database: Database, job_id: int, worker: str) -> Claim | None:
    """Take a queued job for this worker, atomically; None when it is not queued (taken, finished, cancelled)."""
    token = secrets.token_hex(16)
    now = utcnow()
    with database.transaction() as session:
        result = session.execute(
            update(Job)
            .where(Job.id == job_id, Job.status == JobStatus.queued)
            .values(status=JobStatus.running, claim_token=token, worker=_short(worker, 255),
                    attempts=Job.attempts + 1, started_at=now, heartbeat_at=now, progress=0.0,
                    message="started", error=None)
            .execution_options(synchronize_session=False)
        )
        if rowcount(result) != 1:
            return None
        job = session.get(Job, job_id)
        assert job is not None
        return Claim(job_id=job.id, token=token, worker=worker, kind=job.kind, method=job.method,
                     parameters=dict(job.parameters), dataset_id=job.dataset_id,
                     target_dataset_id=job.target_dataset_id, parent_job_id=job.parent_job_id,
                     attempts=job.attempts)


def beat(database: Database, claim: Claim, progress: float, message: str) -> bool:
    """Record progress and that the worker is alive; False when the claim is lost (stop working then)."""
    with database.transaction() as session:
        result = session.execute(
            update(Job).where(_mine(claim))
            .values(heartbeat_at=utcnow(), progress=min(max(float(progress), 0.0), 1.0),
                    message=_short(message, MESSAGE_LENGTH))
            .execution_options(synchronize_session=False)
        )
        return rowcount(result) == 1


def _settle(session: Session, claim: Claim, status: JobStatus, **values: Any) -> None:
    result = session.execute(
        update(Job).where(_mine(claim))
        .values(status=status, finished_at=utcnow(), heartbeat_at=utcnow(), **values)
        .execution_options(synchronize_session=False)
    )
    if rowcount(result) != 1:
        raise ClaimLost(f"job {claim.job_id} is no longer claimed by {claim.worker}")


def fail(database: Database, claim: Claim, error: str) -> None:
    """Mark the job failed with a message saying why; a lost claim changes nothing."""
    try:
        with database.transaction() as session:
            _settle(session, claim, JobStatus.failed, error=_short(error, ERROR_LENGTH), message="failed")
    except ClaimLost:
        pass


def release(database: Database, claim: Claim, reason: str) -> bool:
    """Give a job back to the queue (this worker is shutting down); the claim does not count as an attempt."""
    with database.transaction() as session:
        result = session.execute(
            update(Job).where(_mine(claim))
            .values(status=JobStatus.queued, claim_token=None, worker=None, attempts=Job.attempts - 1,
                    progress=0.0, message=_short(reason, MESSAGE_LENGTH))
            .execution_options(synchronize_session=False)
        )
        return rowcount(result) == 1


def _label(value: str | None) -> Label | None:
    return Label(value) if value is not None and value in Label._value2member_map_ else None


def _batches(rows: list[dict[str, Any]]) -> list[list[dict[str, Any]]]:
    return [rows[i:i + _INSERT_BATCH] for i in range(0, len(rows), _INSERT_BATCH)]


def finish_ranking(database: Database, claim: Claim, ranking: Sequence[DemoScore],
                   timelines: Sequence[SegmentScores], *, output_key: str | None, output_bytes: int | None,
                   metrics: dict[str, Any], undo: Callable[[], None] | None = None) -> None:
    """Store a ranking (best first), its per-segment scores and the model, and mark the job succeeded, in one
    transaction. `undo` runs if that transaction does not commit (to remove the model blob again)."""
    with database.transaction() as session:
        if undo is not None:
            after_rollback(session, undo)
        _settle(session, claim, JobStatus.succeeded, progress=1.0, message="done", metrics=metrics,
                output_key=output_key, output_bytes=output_bytes)
        ids = dict(session.execute(select(IndexedDemo.name, IndexedDemo.id)
                                   .where(IndexedDemo.dataset_id == claim.ranked_dataset_id)).all())
        missing = [s.demo for s in ranking if s.demo not in ids]
        if missing:
            raise InputsGone(f"dataset {claim.ranked_dataset_id} no longer has demos {', '.join(missing[:5])}")
        session.execute(delete(RankedDemo).where(RankedDemo.job_id == claim.job_id))
        session.execute(delete(RankedSegment).where(RankedSegment.job_id == claim.job_id))
        ranked = [
            {"job_id": claim.job_id, "demo_id": ids[s.demo], "rank": rank, "score": float(s.score),
             "fraction_good": None if s.fraction_good is None else float(s.fraction_good),
             "label": _label(s.label), "tiebreak": float(s.tiebreak)}
            for rank, s in enumerate(ranking, start=1)
        ]
        for batch in _batches(ranked):
            session.execute(insert(RankedDemo), batch)
        segments = [
            {"job_id": claim.job_id, "demo_id": ids[line.demo], "index": i, "start_frame": int(start),
             "end_frame": int(end), "critic": float(critic), "component": _label(label)}
            for line in timelines
            for i, (start, end, critic, label) in enumerate(zip(line.starts, line.ends, line.critic, line.labels,
                                                                strict=True))
        ]
        for batch in _batches(segments):
            session.execute(insert(RankedSegment), batch)
        analyze_after_commit(session, [RankedDemo, RankedSegment])


def finish_output(database: Database, claim: Claim, *, output_key: str, output_bytes: int,
                  metrics: dict[str, Any], undo: Callable[[], None] | None = None) -> None:
    """Mark a job whose result is one blob (an export's file) succeeded."""
    with database.transaction() as session:
        if undo is not None:
            after_rollback(session, undo)
        _settle(session, claim, JobStatus.succeeded, progress=1.0, message="done", metrics=metrics,
                output_key=output_key, output_bytes=output_bytes)


def succeed(session: Session, claim: Claim, metrics: dict[str, Any]) -> None:
    """Mark the job succeeded in the caller's transaction, so what the body wrote there commits with it or not at
    all: a claim lost meanwhile (cancelled, reclaimed) raises ClaimLost and the transaction rolls back."""
    _settle(session, claim, JobStatus.succeeded, progress=1.0, message="done", metrics=metrics)


@dataclass(frozen=True)
class Reclaimed:
    job_id: int
    stale_token: str
    requeued: bool  # False: failed, its attempts used up


def reclaim_stale(database: Database, stale_seconds: float, max_attempts: int) -> list[Reclaimed]:
    """Running jobs whose heartbeat is older than stale_seconds lost their worker: queue them again, or fail
    them once they were claimed max_attempts times. The caller enqueues the re-queued ones."""
    cutoff = utcnow() - timedelta(seconds=stale_seconds)
    found: list[Reclaimed] = []
    with database.transaction() as session:
        stale = session.execute(
            select(Job.id, Job.claim_token, Job.attempts, Job.worker)
            .where(Job.status == JobStatus.running, or_(Job.heartbeat_at < cutoff, Job.heartbeat_at.is_(None)))
            .order_by(Job.id)
        ).all()
        for job_id, token, attempts, worker in stale:
            guard = ((Job.id == job_id) & (Job.claim_token == token) & (Job.status == JobStatus.running)
                     & or_(Job.heartbeat_at < cutoff, Job.heartbeat_at.is_(None)))
            if attempts >= max_attempts:
                values: dict[str, Any] = {
                    "status": JobStatus.failed, "finished_at": utcnow(), "message": "failed",
                    "error": f"the worker running it stopped responding (no heartbeat for {stale_seconds:g} s), "
                             f"{attempts} time(s) in all; last worker: {worker}",
                }
            else:
                values = {
                    "status": JobStatus.queued, "claim_token": None, "worker": None, "progress": 0.0,
                    "message": _short(f"queued again: worker {worker} stopped responding "
                                      f"(attempt {attempts} of {max_attempts})", MESSAGE_LENGTH),
                }
            result = session.execute(update(Job).where(guard).values(**values)
                                     .execution_options(synchronize_session=False))
            if rowcount(result) == 1:
                found.append(Reclaimed(job_id, token or "", attempts < max_attempts))
    return found


def queued_job_ids(database: Database, older_than_seconds: float = 0.0) -> list[int]:
    """Queued jobs, oldest first (to enqueue again when their message may be lost)."""
    cutoff = utcnow() - timedelta(seconds=older_than_seconds)
    with database.transaction(write=False) as session:
        return list(session.scalars(
            select(Job.id).where(Job.status == JobStatus.queued, Job.created_at <= cutoff).order_by(Job.id)))


def held_claims(database: Database, worker: str) -> list[Claim]:
    """Jobs this worker still holds as running (to give back when it stops)."""
    with database.transaction(write=False) as session:
        jobs = session.scalars(select(Job).where(Job.status == JobStatus.running, Job.worker == worker))
        return [Claim(job_id=j.id, token=j.claim_token or "", worker=worker, kind=j.kind, method=j.method,
                      parameters=dict(j.parameters), dataset_id=j.dataset_id,
                      target_dataset_id=j.target_dataset_id, parent_job_id=j.parent_job_id,
                      attempts=j.attempts) for j in jobs]


def load_claimed_inputs(database: Database, claim: Claim) -> dict[str, Any]:
    """Blob keys and names a worker needs beyond the parameters: the datasets' files."""
    with database.transaction(write=False) as session:
        keys = {}
        for role, dataset_id in (("dataset", claim.read_dataset_id), ("ranked", claim.ranked_dataset_id)):
            dataset = session.get(Dataset, dataset_id)
            if dataset is None:
                raise InputsGone(f"dataset {dataset_id} was deleted")
            keys[role] = {"id": dataset.id, "name": dataset.name, "blob_key": dataset.blob_key}
        return keys
