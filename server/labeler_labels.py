"""Each labeler's own label of each demo, and the consensus rule that turns them into the one a train job reads.

The history (`label_events`) keeps every act with its labeler; a labeler's label of a demo is their latest act on
it that still stands: undo events and the acts an undo took back do not count, and a clear counts (they took
their label away). A demo's `label` column stays what it always was, the latest act of anyone: the `latest`
rule. Labels imported from a file's masks are the importing admin's.

This module sits beside the resources, not inside `server/labels/`, because the train job reads it and
`server/jobs/` may not import the label resource (the import contracts in pyproject.toml).
"""

from __future__ import annotations

from collections import Counter
from typing import Literal, get_args

from sqlalchemy import ColumnElement, func, select
from sqlalchemy.orm import Session

from server.models import Dataset, IndexedDemo, Label, LabelAction, LabelEvent
from worker.demofile import demo_sort_key

UNDO_ORIGIN = "undo"
Consensus = Literal["latest", "majority", "unanimous"]
CONSENSUS_RULES: tuple[str, ...] = get_args(Consensus)
RULE_TEXT = {
    "latest": "the latest label anyone gave",
    "majority": "the label most labelers gave; a tie leaves the demo out of training",
    "unanimous": "the label every labeler of the demo gave; any disagreement leaves it out of training",
}


def standing_acts(dataset_id: int) -> list[ColumnElement[bool]]:
    """The WHERE conditions of the acts that still stand: the dataset's, neither an undo nor undone."""
    undone = select(LabelAction.undoes).where(LabelAction.dataset_id == dataset_id, LabelAction.undoes.is_not(None))
    return [IndexedDemo.dataset_id == dataset_id, LabelEvent.origin != UNDO_ORIGIN,
            LabelEvent.action_id.is_(None) | LabelEvent.action_id.not_in(undone)]


def by_labeler(session: Session, dataset_id: int) -> dict[str, dict[str, Label]]:
    """demo name -> labeler -> label, for every demo at least one labeler has a label for."""
    latest = (select(func.max(LabelEvent.id)).join(IndexedDemo, IndexedDemo.id == LabelEvent.demo_id)
              .where(*standing_acts(dataset_id)).group_by(LabelEvent.demo_id, LabelEvent.labeler))
    rows = session.execute(select(IndexedDemo.name, LabelEvent.labeler, LabelEvent.label)
                           .join(IndexedDemo, IndexedDemo.id == LabelEvent.demo_id)
                           .where(LabelEvent.id.in_(latest), LabelEvent.label.is_not(None)))
    labels: dict[str, dict[str, Label]] = {}
    for name, labeler, label in rows:
        if label is not None:  # none is: the WHERE; said again for the type
            labels.setdefault(name, {})[labeler] = label
    return labels


def consensus_of(given: dict[str, Label], rule: str) -> Label | None:
    """One demo's label under `majority` or `unanimous` from its labelers' labels; None leaves it out."""
    if not given:
        return None
    counts = Counter(given.values()).most_common()
    if rule == "unanimous":
        return counts[0][0] if len(counts) == 1 else None
    if rule == "majority":
        return counts[0][0] if len(counts) == 1 or counts[0][1] > counts[1][1] else None
    raise ValueError(f"no consensus rule {rule!r}; the rules: {', '.join(CONSENSUS_RULES)}")


def training_labels(session: Session, dataset: Dataset) -> dict[str, str]:
    """demo name -> label a train job fits on, by the dataset's consensus rule, in demo order."""
    if dataset.label_consensus == "latest":
        rows = session.execute(select(IndexedDemo.name, IndexedDemo.label)
                               .where(IndexedDemo.dataset_id == dataset.id, IndexedDemo.label.is_not(None)))
        chosen = {name: label for name, label in rows if label is not None}  # none is None: the WHERE
    else:
        chosen = {name: label for name, given in by_labeler(session, dataset.id).items()
                  if (label := consensus_of(given, dataset.label_consensus)) is not None}
    return {name: chosen[name].value for name in sorted(chosen, key=demo_sort_key)}
