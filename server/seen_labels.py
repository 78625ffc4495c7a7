"""The label a caller is shown on a demo: on a blind dataset, a labeler sees only their own.

A demo's `label` column is the latest label anyone gave. A labeler who saw it would copy the first labeler, and
the labelers' agreement (Cohen's kappa, `server.labels.agreement`) would measure nothing; so on a blind dataset
every answer that shows a labeler a demo's label, counts labels, filters or sorts by label, or picks unlabeled
demos reads that labeler's own label instead: their latest act on the demo that still stands (the rule of
`server.labeler_labels`). Admins, and everyone on a dataset that is not blind, see the `label` column.

This module sits beside the resources, like `server.labeler_labels`, because demos, labels, suggestions and a
job's ranking all show labels, and the import contracts keep those resources apart.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

from sqlalchemy import ColumnElement, func, select
from sqlalchemy.orm import InstrumentedAttribute, Session

from server.auth.service import Principal
from server.datasets.blind import is_blind
from server.datasets.service import label_counts_of
from server.labeler_labels import standing_acts
from server.models import Dataset, IndexedDemo, Label, LabelEvent

_IN_LIST = 500  # demo ids per IN list
ShownLabel = ColumnElement[Any] | InstrumentedAttribute[Any]  # the label column, or a labeler's own label


@dataclass(frozen=True)
class LabelView:
    """Whose labels a caller sees on one dataset: `labeler`'s own, or (None) the latest anyone gave."""

    dataset_id: int
    labeler: str | None
    demos: int  # the dataset's demo count (upload fixed it)

    @property
    def column(self) -> ShownLabel:
        """The label each demo shows, as a SQL expression over `IndexedDemo` (filters, sorts and counts use it)."""
        if self.labeler is None:
            return IndexedDemo.label
        return (select(LabelEvent.label)
                .where(LabelEvent.demo_id == IndexedDemo.id, LabelEvent.labeler == self.labeler,
                       *standing_acts(self.dataset_id))
                .order_by(LabelEvent.id.desc()).limit(1).correlate(IndexedDemo).scalar_subquery())

    def labels_of(self, session: Session, demos: Iterable[IndexedDemo]) -> dict[int, Label | None]:
        """demo id -> the label shown, for these demos."""
        demos = list(demos)
        if self.labeler is None:
            return {d.id: d.label for d in demos}
        shown: dict[int, Label | None] = {}
        ids = [d.id for d in demos]
        for start in range(0, len(ids), _IN_LIST):
            shown.update(session.execute(select(IndexedDemo.id, self.column)
                                         .where(IndexedDemo.id.in_(ids[start:start + _IN_LIST]))).tuples().all())
        return shown

    def label_of(self, session: Session, demo: IndexedDemo) -> Label | None:
        return self.labels_of(session, [demo])[demo.id]

    def counts(self, session: Session) -> dict[str, int]:
        """Demos per label shown, with `unlabeled` and `total`: what the label bar draws."""
        if self.labeler is None:
            return label_counts_of(session, {self.dataset_id: self.demos})[self.dataset_id]
        found = {label.value: 0 for label in Label} | {"unlabeled": 0}
        shown = select(self.column.label("label")).where(IndexedDemo.dataset_id == self.dataset_id).subquery()
        for label, count in session.execute(select(shown.c.label, func.count()).group_by(shown.c.label)).tuples():
            found["unlabeled" if label is None else Label(label).value] += count
        return found | {"total": sum(found.values())}


def label_view(dataset: Dataset, principal: Principal) -> LabelView:
    """What `principal` is shown of `dataset`'s labels: their own when they label it blind (`is_blind`)."""
    return LabelView(dataset.id, principal.name if is_blind(dataset, principal) else None, dataset.num_demos)
