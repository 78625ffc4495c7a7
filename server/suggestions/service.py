"""Suggested orders: a dataset's demos ranked by a label-free method before any label exists.

Computed from the stored file once per (dataset, method) and kept in SQL (`suggested_scores`), so paging and
filtering read rows, never the file again; the file is immutable, so the order never goes stale. No transaction
is held while the file is read: a read transaction checks and plans, the computation runs on its own, a write
transaction stores every row at once, and a concurrent request that stored them first simply wins.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field

from sqlalchemy import exists, func, insert, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from server.blobstore import BlobStore
from server.datasets.service import get_dataset
from server.db import Database, analyze_after_commit
from server.demos.service import demo_filters
from server.errors import PayloadTooLarge, Unprocessable
from server.models import IndexedDemo, Label, SuggestedScore
from server.seen_labels import ShownLabel
from worker.methods import make_method, obs_keys_of
from worker.suggested_order import suggest_order

_INSERT_BATCH = 5000
_PROBLEM_CHARS = 500  # the column's width
_locks: dict[tuple[int, str], threading.Lock] = {}
_locks_guard = threading.Lock()


def _computing(dataset_id: int, method: str) -> threading.Lock:
    """One lock per (dataset, method) in this process, so a burst of first requests computes the order once."""
    with _locks_guard:
        return _locks.setdefault((dataset_id, method), threading.Lock())


@dataclass(frozen=True)
class Filters:
    labels: list[Label]
    unlabeled: bool | None
    source: str | None
    filter_key: str | None
    # the label the caller is shown (`server.seen_labels`); a factory, since a column attribute as a class
    # attribute would be a descriptor of this class
    shown_label: ShownLabel = field(default_factory=lambda: IndexedDemo.label)


@dataclass(frozen=True)
class Plan:
    """What computing an order needs, read in one short transaction."""

    blob_key: str
    demo_ids: dict[str, int]
    numbers: dict[str, int]


def _is_computed(session: Session, dataset_id: int, method: str) -> bool:
    return bool(session.scalar(select(exists().where(SuggestedScore.dataset_id == dataset_id,
                                                     SuggestedScore.method == method))))


def _page(session: Session, dataset_id: int, method: str, filters: Filters, offset: int, limit: int
          ) -> tuple[list[tuple[SuggestedScore, IndexedDemo]], int] | None:
    """One page of the order, best first, with the listing's filters; None while it is not computed."""
    dataset = get_dataset(session, dataset_id)  # 404 first
    conditions = demo_filters(session, dataset, labels=filters.labels, unlabeled=filters.unlabeled,
                              source=filters.source, filter_key=filters.filter_key,
                              shown_label=filters.shown_label)  # 422 on a bad filter key
    if not _is_computed(session, dataset_id, method):
        return None
    query = (select(SuggestedScore, IndexedDemo).join(IndexedDemo, IndexedDemo.id == SuggestedScore.demo_id)
             .where(SuggestedScore.dataset_id == dataset_id, SuggestedScore.method == method, *conditions))
    total = session.scalar(select(func.count()).select_from(query.subquery())) or 0
    rows = session.execute(query.order_by(SuggestedScore.rank).offset(offset).limit(limit)).all()
    return [(s, d) for s, d in rows], total


def _plan(session: Session, dataset_id: int, method: str, max_values: int) -> Plan:
    """Check the dataset has what the method reads and that reading it stays within `max_values` numbers."""
    dataset = get_dataset(session, dataset_id)
    keys = obs_keys_of(make_method(method))
    missing = [k for k in keys if k not in dataset.obs_keys]
    if missing:
        raise Unprocessable(f"method: {method} reads obs/{', obs/'.join(missing)}, which dataset {dataset.id} "
                            f"({dataset.name!r}) lacks; it has: {', '.join(sorted(dataset.obs_keys)) or 'none'}")
    demos = session.execute(select(IndexedDemo.name, IndexedDemo.id, IndexedDemo.number, IndexedDemo.length,
                                   IndexedDemo.obs, IndexedDemo.action)
                            .where(IndexedDemo.dataset_id == dataset_id)).all()
    values = sum(
        row.length * (math.prod(row.action["shape"]) + sum(math.prod(row.obs[k]["shape"]) for k in keys if k in row.obs))
        for row in demos
    )
    if values > max_values:
        raise PayloadTooLarge(f"the {method} order of dataset {dataset.id} would read {values} values, more than "
                              f"the limit of {max_values} (DISCERN_MAX_SUGGESTED_ORDER_VALUES); rank it with a "
                              "train job of that method instead")
    return Plan(dataset.blob_key, {r.name: r.id for r in demos}, {r.name: r.number for r in demos})


def _store(database: Database, dataset_id: int, method: str, plan: Plan, scores: list[tuple[str, float]],
           skipped: dict[str, str]) -> None:
    """Every demo's row in one transaction: the scored ones best first, then the rest by number."""
    ranked: list[tuple[str, float | None, str | None]] = [(name, score, None) for name, score in scores
                                                          if name in plan.demo_ids]
    seen = {name for name, _, _ in ranked}
    rest = sorted((name for name in plan.demo_ids if name not in seen), key=plan.numbers.__getitem__)
    ranked += [(name, None, skipped.get(name, "not in the stored file")[:_PROBLEM_CHARS]) for name in rest]
    rows = [{"dataset_id": dataset_id, "method": method, "demo_id": plan.demo_ids[name], "rank": rank,
             "score": score, "problem": problem} for rank, (name, score, problem) in enumerate(ranked, start=1)]
    with database.transaction() as session:
        if _is_computed(session, dataset_id, method):  # another process stored it meanwhile
            return
        try:
            with session.begin_nested():  # a savepoint: losing a race on PostgreSQL leaves the transaction usable
                for start in range(0, len(rows), _INSERT_BATCH):
                    session.execute(insert(SuggestedScore), rows[start:start + _INSERT_BATCH])
            analyze_after_commit(session, [SuggestedScore])
        except IntegrityError:
            # The same rows stored concurrently (primary key), or the dataset deleted meanwhile (foreign key):
            # either way the next read answers, with the order or a 404.
            pass


def suggested_order(database: Database, blobs: BlobStore, dataset_id: int, method: str, filters: Filters, *,
                    offset: int, limit: int, max_values: int) -> tuple[list[tuple[SuggestedScore, IndexedDemo]], int]:
    """One page of the dataset's order by `method` (label-free), computing and storing it on first use."""
    with database.transaction(write=False) as session:
        page = _page(session, dataset_id, method, filters, offset, limit)
    if page is not None:
        return page
    with _computing(dataset_id, method):
        with database.transaction(write=False) as session:
            done = _is_computed(session, dataset_id, method)
            plan = None if done else _plan(session, dataset_id, method, max_values)
        if plan is not None:
            order = suggest_order(blobs.local_path(plan.blob_key), method)
            _store(database, dataset_id, method, plan, [(s.demo, s.score) for s in order.scores], order.skipped)
    with database.transaction(write=False) as session:
        page = _page(session, dataset_id, method, filters, offset, limit)
    assert page is not None, "stored above; had the dataset gone meanwhile, _page would have raised NotFound"
    return page
