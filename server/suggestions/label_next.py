"""Which demo to label next, so each new label teaches the most.

Before any model has ranked the dataset, demos spread over a label-free order (`sparc` by default: the suggested
order of `server.suggestions.service`): each suggestion is the unlabeled demo farthest in that order from every
labeled one (`spread_over`), so the first labels go to its top, its bottom, its middle, then the quarters, and
give the first fit the contrast of good and bad demos; best first alone gave a few similar-looking demos the
first labels. After a train or score job has ranked it, the unlabeled demos the model is least sure of, from what
the job stored: the mean critic score of each demo's segments against the nearest boundary of the job's GMM
(`metrics.segment_scale`), as a share of the ranking's score range; a demo on a boundary is the model's coin
toss. A ranking without GMM boundaries (a preference model, a label-free method) has its demos ranked nearest to
the ranking's cut (`metrics.default_top_k`) first. Jobs store no per-member scores of an ensemble, only their
mean, so the members' disagreement cannot be read back and is not used. "Unlabeled" is as the caller sees it
(`server.seen_labels`): a labeler of a blind dataset is suggested the demos they have not labeled.
"""

from __future__ import annotations

from collections.abc import Collection, Sequence
from dataclasses import dataclass

import numpy as np
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server.blobstore import BlobStore
from server.datasets.service import get_dataset
from server.db import Database
from server.errors import Unprocessable
from server.models import IndexedDemo, Job, JobKind, JobStatus, RankedDemo, RankedSegment, SuggestedScore
from server.seen_labels import LabelView
from server.suggestions.service import Filters, suggested_order
from worker.demofile import demo_sort_key


@dataclass(frozen=True)
class Suggestion:
    demo: str
    why: str
    uncertainty: float | None  # 1 on a boundary (or at the cut), 0 as far from one as the ranking goes


@dataclass(frozen=True)
class Suggestions:
    basis: str  # "ranking" (a job's), "order" (label-free), "dataset order"
    job_id: int | None
    method: str | None
    note: str
    unlabeled: int
    items: list[Suggestion]


def boundary_margins(means: dict[str, float], edges: list[float]) -> dict[str, float]:
    """Each demo's distance from its mean segment score to the nearest GMM boundary: small is unsure."""
    return {demo: min(abs(mean - at) for at in edges) for demo, mean in means.items()}


def spread_over(order: Sequence[str], labeled: Collection[str], count: int) -> list[str]:
    """`count` unlabeled demos of `order` (best first), each the farthest in it from every labeled demo and every
    one picked before it, ties to the better: with nothing labeled, the top, the bottom, the middle, the quarters.
    Labeling them in turn and asking again continues the same sequence; demos labeled meanwhile are spread round."""
    taken = np.array([name in labeled for name in order], dtype=bool)
    places = np.arange(len(order), dtype=float)
    gap = np.full(len(order), np.inf)  # each place's distance to the nearest labeled (or picked) place
    marks = np.flatnonzero(taken).astype(float)
    if len(marks):
        after = np.clip(np.searchsorted(marks, places), 0, len(marks) - 1)
        before = np.clip(after - 1, 0, len(marks) - 1)
        gap = np.minimum(np.abs(places - marks[after]), np.abs(places - marks[before]))
    picked: list[str] = []
    while len(picked) < count and not taken.all():
        at = int(np.argmax(np.where(taken, -1.0, gap)))  # argmax: the first of equal gaps, the better demo
        picked.append(order[at])
        taken[at] = True
        gap = np.minimum(gap, np.abs(places - at))
    return picked


def latest_ranking(session: Session, dataset_id: int) -> Job | None:
    """The dataset's most recently finished train or score job that ranked its demos."""
    ranked_here = func.coalesce(Job.target_dataset_id, Job.dataset_id) == dataset_id
    return session.scalars(
        select(Job).where(Job.kind.in_([JobKind.train, JobKind.score]), Job.status == JobStatus.succeeded,
                          ranked_here, select(RankedDemo.job_id).where(RankedDemo.job_id == Job.id).exists())
        .order_by(Job.finished_at.desc(), Job.id.desc()).limit(1)).first()


def _from_ranking(session: Session, job: Job, view: LabelView, limit: int) -> Suggestions:
    rows = session.execute(select(IndexedDemo.name, RankedDemo.rank, RankedDemo.demo_id)
                           .join(IndexedDemo, IndexedDemo.id == RankedDemo.demo_id)
                           .where(RankedDemo.job_id == job.id, view.column.is_(None))).all()
    metrics = job.metrics or {}
    scale = metrics.get("segment_scale") or {}
    edges = [float(b["at"]) for b in scale.get("boundaries", [])]
    if edges:
        span = max(float(scale["high"]) - float(scale["low"]), 1e-12)
        means: dict[int, float] = {row[0]: float(row[1]) for row in session.execute(
            select(RankedSegment.demo_id, func.avg(RankedSegment.critic)).where(
                RankedSegment.job_id == job.id, RankedSegment.demo_id.in_([r.demo_id for r in rows]))
            .group_by(RankedSegment.demo_id))}
        by_name = {name: means[demo_id] for name, _rank, demo_id in rows if demo_id in means}
        scored = [Suggestion(name, f"mean segment score {by_name[name]:.3g}, {gap:.3g} from the nearest GMM "
                                   "boundary", round(max(0.0, 1 - gap / span), 6))
                  for name, gap in boundary_margins(by_name, edges).items()]
        note = (f"the unlabeled demos job {job.id}'s model is least sure of: mean segment score nearest a GMM "
                "boundary (jobs keep no per-member scores, so ensemble disagreement is not used)")
    else:
        total = session.scalar(select(func.count()).where(RankedDemo.job_id == job.id)) or 1
        cut = int(metrics.get("default_top_k") or max(1, total // 2))
        scored = [Suggestion(name, f"ranked {rank}, {abs(rank - cut - 0.5):.0f} from the cut after rank {cut}",
                             round(max(0.0, 1 - abs(rank - cut - 0.5) / total), 6)) for name, rank, _ in rows]
        note = (f"the unlabeled demos job {job.id} ranked nearest its cut after rank {cut} (its method has no GMM "
                "boundaries)")
    scored.sort(key=lambda s: (-(s.uncertainty or 0.0), demo_sort_key(s.demo)))
    return Suggestions("ranking", job.id, job.method, note, len(rows), scored[:limit])


def _spread(session: Session, view: LabelView, method: str, limit: int) -> tuple[list[Suggestion], int]:
    """The cold start: unlabeled demos spread over the stored `method` order (`spread_over`), and how many are
    unlabeled; demos the method could not score follow, in their order."""
    rows = session.execute(select(IndexedDemo.name, SuggestedScore.rank, SuggestedScore.score,
                                  view.column.is_not(None))
                           .join(IndexedDemo, IndexedDemo.id == SuggestedScore.demo_id)
                           .where(SuggestedScore.dataset_id == view.dataset_id, SuggestedScore.method == method)
                           .order_by(SuggestedScore.rank)).tuples().all()
    labeled = {name for name, _rank, _score, is_labeled in rows if is_labeled}
    scored = [name for name, _rank, score, _ in rows if score is not None]
    ranks = {name: rank for name, rank, _score, _ in rows}
    picked = spread_over(scored, labeled, limit)
    picked += [name for name, _rank, score, _ in rows if score is None and name not in labeled][:limit - len(picked)]
    why = {name: f"{method} rank {ranks[name]} of {len(rows)}" for name in picked}
    return [Suggestion(name, why[name], None) for name in picked], len(rows) - len(labeled)


def label_next(database: Database, blobs: BlobStore, dataset_id: int, view: LabelView, *, limit: int, method: str,
               max_values: int) -> Suggestions:
    """The next demos to label (see the module's docstring), for a caller who sees the labels of `view`."""
    with database.transaction(write=False) as session:
        get_dataset(session, dataset_id)
        job = latest_ranking(session, dataset_id)
        if job is not None:
            found = _from_ranking(session, job, view, limit)
            if found.items:
                return found
    try:  # computes and stores the order on first use
        suggested_order(database, blobs, dataset_id, method, Filters(labels=[], unlabeled=None, source=None,
                                                                     filter_key=None), offset=0, limit=1,
                        max_values=max_values)
    except Unprocessable as exc:  # the file lacks what the method reads: the dataset's own order
        with database.transaction(write=False) as session:
            query = select(IndexedDemo.name).where(IndexedDemo.dataset_id == dataset_id, view.column.is_(None))
            names = list(session.scalars(query.order_by(IndexedDemo.number).limit(limit)))
            total = session.scalar(select(func.count()).select_from(query.subquery())) or 0
        return Suggestions("dataset order", None, None, f"no label-free order ({exc}); the unlabeled demos in the "
                           "dataset's order", total, [Suggestion(n, "next unlabeled", None) for n in names])
    with database.transaction(write=False) as session:
        items, total = _spread(session, view, method, limit)
    why = "no job has ranked this dataset yet" if job is None else f"job {job.id} ranked no unlabeled demo"
    return Suggestions("order", None, method, f"{why}: unlabeled demos spread over the {method} order, each the "
                       "farthest in it from every labeled one (its top, bottom and middle first), so the first "
                       "labels span good to bad", total, items)
