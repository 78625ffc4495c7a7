from __future__ import annotations

import asyncio
import json
import time
from collections.abc import AsyncIterator
from typing import Annotated

from fastapi import APIRouter, Query, Request, status
from fastapi.responses import StreamingResponse
from starlette.concurrency import run_in_threadpool

from server.auth.deps import AdminDep, PrincipalDep
from server.bounds import Id
from server.datasets.blind import is_blind
from server.datasets.service import get_dataset
from server.db import Database, DatabaseDep, SessionDep
from server.deps import QueueDep
from server.errors import NotFound
from server.jobs import kinds, service
from server.jobs.schemas import (
    HyperparameterDefaults,
    JobCreate,
    JobOut,
    JobPage,
    RankedDemoOut,
    RankingChecks,
    RankingPage,
    SegmentOut,
    SegmentScale,
    SegmentTimeline,
)
from server.models import JobKind, JobStatus
from server.paging import PageDep
from server.seen_labels import label_view
from worker.l2d.config import L2DConfig, limits_json
from worker.methods import LABEL_FREE

router = APIRouter(prefix="/jobs", tags=["jobs"])

EVENTS_POLL_SECONDS = 0.25
EVENTS_KEEPALIVE_SECONDS = 15.0
_RANKING_SORT = "^-?(" + "|".join(service.RANKING_SORT) + ")$"


@router.post("", response_model=JobOut, status_code=status.HTTP_201_CREATED,
             responses={409: {"description": "The model job has not succeeded."},
                        422: {"description": "Too few labels, unknown hyperparameters, missing obs keys, ..."}})
def create_job(body: JobCreate, session: SessionDep, queue: QueueDep, principal: AdminDep) -> JobOut:
    """Train on a dataset's labeled demos and rank its unlabeled demos (or all, or another dataset's), or
    rank a dataset with an earlier job's model (`kind: score`). The labels are read now: later label edits do
    not change the job."""
    return JobOut.build(kinds.submit(session, queue, body, principal))


@router.get("/hyperparameters", response_model=HyperparameterDefaults)
def hyperparameter_defaults(_: PrincipalDep) -> HyperparameterDefaults:
    """What a train job uses for every hyperparameter it is not given, the limits each must keep, and the
    methods it can train; a form shows these rather than a copy that could go stale."""
    return HyperparameterDefaults(defaults=L2DConfig().to_json(), limits=limits_json(),
                                  methods=list(kinds.train.TRAINABLE), label_free=list(LABEL_FREE))


@router.get("", response_model=JobPage)
def list_jobs(
    session: SessionDep,
    _: PrincipalDep,
    page: PageDep,
    dataset_id: Annotated[Id | None, Query(description="Jobs that read this dataset.")] = None,
    kind: Annotated[list[JobKind] | None, Query(description="Only these kinds (repeatable).")] = None,
    status_: Annotated[list[JobStatus] | None, Query(alias="status", description="Only these (repeatable).")] = None,
) -> JobPage:
    """Jobs, newest first."""
    items, total = service.list_jobs(session, offset=page.offset, limit=page.limit, dataset_id=dataset_id,
                                     kinds=kind or [], statuses=status_ or [], parameters=False)
    return page.answer(JobPage, [JobOut.build(j) for j in items], total)


@router.get("/{job_id}", response_model=JobOut)
def get_job(job_id: Id, session: SessionDep, _: PrincipalDep) -> JobOut:
    return JobOut.build(service.get_job(session, job_id, parameters=False))


@router.post("/{job_id}/cancel", response_model=JobOut, responses={409: {"description": "Already finished."}})
def cancel_job(job_id: Id, session: SessionDep, principal: AdminDep) -> JobOut:
    """Cancel a queued or running job; a running training stops at its next step and stores nothing."""
    return JobOut.build(service.cancel(session, job_id, principal))


def _state(database: Database, job_id: int) -> dict | None:
    with database.transaction(write=False) as session:
        return service.event_state(session, job_id)


def _event(name: str, number: int, data: dict) -> str:
    return f"event: {name}\nid: {number}\ndata: {json.dumps(data, default=str)}\n\n"


@router.get("/{job_id}/events", response_class=StreamingResponse,
            responses={200: {"content": {"text/event-stream": {}},
                             "description": "`progress` events while the job changes, one `end` event when it "
                                            "has finished, then the stream closes."}})
async def job_events(job_id: Id, request: Request, database: DatabaseDep, _: PrincipalDep) -> StreamingResponse:
    """Server-sent events with the job's status, progress and message, read from its row."""
    first = await run_in_threadpool(_state, database, job_id)
    if first is None:
        raise NotFound(f"no job with id {job_id}")

    async def stream() -> AsyncIterator[str]:
        yield f"retry: {int(EVENTS_POLL_SECONDS * 4000)}\n\n"
        state: dict | None = first
        last: dict | None = None
        number = 0
        quiet_since = time.monotonic()
        while True:
            if state is None:
                yield _event("end", number, {"id": job_id, "status": "deleted"})
                return
            if state != last:
                number += 1
                finished = JobStatus(state["status"]).finished
                yield _event("end" if finished else "progress", number, state)
                if finished:
                    return
                last, quiet_since = state, time.monotonic()
            elif time.monotonic() - quiet_since > EVENTS_KEEPALIVE_SECONDS:
                yield ": keep-alive\n\n"
                quiet_since = time.monotonic()
            if await request.is_disconnected():
                return
            await asyncio.sleep(EVENTS_POLL_SECONDS)
            state = await run_in_threadpool(_state, database, job_id)

    return StreamingResponse(stream(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})


@router.get("/{job_id}/ranking", response_model=RankingPage,
            responses={409: {"description": "The job has not succeeded (yet)."}})
def get_ranking(
    job_id: Id,
    session: SessionDep,
    principal: PrincipalDep,
    page: PageDep,
    sort: Annotated[str, Query(pattern=_RANKING_SORT, description="rank (default: best first), score, "
                                                                  "fraction_good, name (numeric) or length; "
                                                                  "'-' in front for descending.")] = "rank",
) -> RankingPage:
    """The job's ranked demos: score, share of good segments, predicted label, rank, and the label people gave
    (a labeler of a blind dataset: their own)."""
    job, rows, total = service.ranking(session, job_id, offset=page.offset, limit=page.limit, sort=sort)
    dataset = get_dataset(session, service.ranked_dataset_id(job))
    blind = is_blind(dataset, principal)  # server.datasets.blind
    shown = label_view(dataset, principal).labels_of(session, (d for _, d in rows))  # server.seen_labels
    items = [RankedDemoOut(rank=r.rank, demo=d.name, score=r.score, fraction_good=r.fraction_good,
                           predicted_label=r.label, label=shown[d.id], source=None if blind else d.source,
                           length=d.length)
             for r, d in rows]
    metrics = job.metrics or {}
    return page.answer(RankingPage, items, total, job_id=job.id, dataset_id=service.ranked_dataset_id(job),
                       method=job.method, score_meaning=metrics.get("score_meaning"),
                       default_top_k=metrics.get("default_top_k"), scale=_scale(metrics),
                       score_in_critic_units=metrics.get("score_in_critic_units", False),
                       checks=RankingChecks.model_validate(metrics["checks"]) if "checks" in metrics else None)


def _scale(metrics: dict) -> SegmentScale | None:
    """The ranking's segment scale as the job stored it (jobs made before it was stored have none)."""
    return SegmentScale.model_validate(metrics["segment_scale"]) if "segment_scale" in metrics else None


@router.get("/{job_id}/demos/{demo}/segments", response_model=SegmentTimeline)
def get_segments(job_id: Id, demo: str, session: SessionDep, _: PrincipalDep) -> SegmentTimeline:
    """One ranked demo's score timeline: each scored segment's frames, critic score and GMM component."""
    job, ranked, row, found = service.segments(session, job_id, demo)
    return SegmentTimeline(
        job_id=job_id, demo=row.name, rank=ranked.rank, score=ranked.score, fraction_good=ranked.fraction_good,
        predicted_label=ranked.label, length=row.length, scale=_scale(job.metrics or {}),
        segments=[SegmentOut(index=s.index, start=s.start_frame, end=s.end_frame, critic=s.critic,
                             component=s.component) for s in found],
    )
