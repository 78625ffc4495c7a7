"""Setting, clearing, importing and counting labels.

Each change locks the demo's row (SELECT ... FOR UPDATE on PostgreSQL; SQLite writers are serialised by
BEGIN IMMEDIATE) before it appends its history row and updates the demo's current label, so concurrent
labelers leave a history whose last row always matches the current label.
"""

from __future__ import annotations

from dataclasses import dataclass

from sqlalchemy import insert, select
from sqlalchemy.orm import Session

from server.auth.service import Principal
from server.datasets.service import default_mapping, get_dataset, label_counts_of
from server.demos.service import filter_key_id, get_demo
from server.errors import Unprocessable
from server.models import FilterKeyDemo, IndexedDemo, Label, LabelEvent, utcnow
from worker.demofile import abbreviated
from worker.l2d.data import MASK_LABELS

API = "api"


def set_label(session: Session, dataset_id: int, demo_name: str, label: Label | None,
              principal: Principal) -> tuple[IndexedDemo, LabelEvent]:
    """Record a labeling act (None clears) and make it the demo's label."""
    demo = session.scalars(
        select(IndexedDemo).where(IndexedDemo.dataset_id == dataset_id, IndexedDemo.name == demo_name)
        .with_for_update().execution_options(populate_existing=True)
    ).one_or_none()
    if demo is None:
        demo = get_demo(session, dataset_id, demo_name)  # raises the 404 that names what is missing
    event = LabelEvent(demo_id=demo.id, label=label, labeler=principal.name, token_id=principal.token_id,
                       origin=API, created_at=utcnow())
    demo.label = label
    session.add(event)
    session.flush()
    return demo, event


def history(session: Session, dataset_id: int, demo_name: str) -> list[LabelEvent]:
    demo = get_demo(session, dataset_id, demo_name)
    return list(session.scalars(select(LabelEvent).where(LabelEvent.demo_id == demo.id).order_by(LabelEvent.id)))


def counts(session: Session, dataset_id: int) -> dict[str, int]:
    get_dataset(session, dataset_id)
    return label_counts_of(session, [dataset_id])[dataset_id]


@dataclass
class ImportResult:
    labeled: int  # demos whose label changed to the file's
    unchanged: int  # demos that already had it
    cleared: int  # demos outside the import whose label was removed (clear_others)


def import_from_masks(session: Session, dataset_id: int, mapping: dict[str, Label] | None, filter_key: str | None,
                      clear_others: bool, principal: Principal) -> ImportResult:
    """Label demos by the file's filter keys (by default its quality keys: `default_mapping`).

    With filter_key, only demos in that key are labeled (the paper's known/unknown splits); with
    clear_others, every demo this import does not label ends up unlabeled.
    """
    dataset = get_dataset(session, dataset_id)
    if mapping is None:
        mapping = default_mapping({key.name for key in dataset.filter_keys})
        if not mapping:
            raise Unprocessable(f"dataset {dataset_id} has none of the quality filter keys "
                                f"({', '.join(MASK_LABELS)}); name the keys to import and their labels in mapping")
    if not mapping:
        raise Unprocessable("mapping is empty: name at least one filter key and the label it stands for")
    key_ids = {name: filter_key_id(session, dataset, name) for name in mapping}
    scope: set[int] | None = None
    if filter_key is not None:
        scope = set(session.scalars(select(FilterKeyDemo.demo_id).where(
            FilterKeyDemo.filter_key_id == filter_key_id(session, dataset, filter_key))))

    target: dict[int, tuple[Label, str]] = {}
    conflicts: list[int] = []
    for name, label in mapping.items():
        members = session.scalars(select(FilterKeyDemo.demo_id).where(FilterKeyDemo.filter_key_id == key_ids[name]))
        for demo_id in members:
            if scope is not None and demo_id not in scope:
                continue
            if demo_id in target and target[demo_id][0] != label:
                conflicts.append(demo_id)
            target.setdefault(demo_id, (label, name))

    # Lock every demo of the dataset in id order (the same order everywhere, so no deadlocks).
    demos = list(session.scalars(
        select(IndexedDemo).where(IndexedDemo.dataset_id == dataset_id).order_by(IndexedDemo.id)
        .with_for_update().execution_options(populate_existing=True)
    ))
    if conflicts:
        names = sorted((d.name for d in demos if d.id in set(conflicts)), key=lambda n: (len(n), n))
        raise Unprocessable(f"the mapping gives these demos two different labels: {abbreviated(names)}")

    now = utcnow()
    events = []
    result = ImportResult(labeled=0, unchanged=0, cleared=0)
    for demo in demos:
        new: Label | None
        if demo.id in target:
            new, key = target[demo.id]
            if demo.label == new:
                result.unchanged += 1
                continue
            origin = f"mask:{key}"
            result.labeled += 1
        elif clear_others and demo.label is not None:
            new, origin = None, "import:cleared"
            result.cleared += 1
        else:
            continue
        demo.label = new
        events.append({"demo_id": demo.id, "label": new, "labeler": principal.name,
                       "token_id": principal.token_id, "origin": origin, "created_at": now})
    if events:
        session.execute(insert(LabelEvent), events)
    session.flush()
    return result
