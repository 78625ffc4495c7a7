"""Setting, clearing, importing and undoing labels (`server.seen_labels` counts them as each caller sees them).

Each change locks the demo's row (SELECT ... FOR UPDATE on PostgreSQL; SQLite writers are serialised by
BEGIN IMMEDIATE) before it appends its history row and updates the demo's current label, so concurrent
labelers leave a history whose last row always matches the current label.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

from sqlalchemy import exists, insert, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, aliased

from server.auth.service import Principal
from server.datasets.service import default_mapping, get_dataset
from server.demos.service import filter_key_id, get_demo
from server.errors import Conflict, Unprocessable
from server.labeler_labels import UNDO_ORIGIN, standing_acts
from server.models import FilterKeyDemo, IndexedDemo, Label, LabelAction, LabelEvent, utcnow
from worker.demofile import abbreviated
from worker.l2d.data import MASK_LABELS

API = "api"
MAX_BATCH = 10_000  # demos in one batch label request


def _new_action(session: Session, dataset_id: int, principal: Principal, kind: str,
                undoes: int | None = None) -> LabelAction:
    action = LabelAction(dataset_id=dataset_id, labeler=principal.name, kind=kind, undoes=undoes,
                         created_at=utcnow())
    session.add(action)
    session.flush()
    return action


def set_label(session: Session, dataset_id: int, demo_name: str, label: Label | None,
              principal: Principal) -> tuple[IndexedDemo, LabelEvent]:
    """Record a labeling act (None clears) and make it the demo's label."""
    demo = session.scalars(
        select(IndexedDemo).where(IndexedDemo.dataset_id == dataset_id, IndexedDemo.name == demo_name)
        .with_for_update().execution_options(populate_existing=True)
    ).one_or_none()
    if demo is None:
        demo = get_demo(session, dataset_id, demo_name)  # raises the 404 that names what is missing
    action = _new_action(session, dataset_id, principal, "label")
    event = LabelEvent(demo_id=demo.id, label=label, labeler=principal.name, token_id=principal.token_id,
                       origin=API, created_at=utcnow(), action_id=action.id)
    demo.label = label
    session.add(event)
    session.flush()
    return demo, event


def history(session: Session, dataset_id: int, demo_name: str) -> list[LabelEvent]:
    demo = get_demo(session, dataset_id, demo_name)
    return list(session.scalars(select(LabelEvent).where(LabelEvent.demo_id == demo.id).order_by(LabelEvent.id)))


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
        action = _new_action(session, dataset_id, principal, "import")
        session.execute(insert(LabelEvent), [{**e, "action_id": action.id} for e in events])
    session.flush()
    return result


def _locked_demos(session: Session, dataset_id: int, names: list[str]) -> list[IndexedDemo]:
    """The named demos, locked in id order (the order every writer locks in, so no deadlocks)."""
    found: list[IndexedDemo] = []
    for start in range(0, len(names), 500):  # bound the IN list
        found += session.scalars(
            select(IndexedDemo).where(IndexedDemo.dataset_id == dataset_id,
                                      IndexedDemo.name.in_(names[start:start + 500]))
            .order_by(IndexedDemo.id).with_for_update().execution_options(populate_existing=True))
    return sorted(found, key=lambda d: d.id)


def set_labels(session: Session, dataset_id: int, demo_names: list[str], label: Label | None,
               principal: Principal) -> tuple[LabelAction, list[IndexedDemo]]:
    """Give every named demo the same label in one act, all or none: a name the dataset lacks is a 422 and
    nothing is stored. Each demo gets its history row, as a single label would."""
    get_dataset(session, dataset_id)
    if not demo_names:
        raise Unprocessable("demos: name at least one demo")
    if len(demo_names) > MAX_BATCH:
        raise Unprocessable(f"demos: {len(demo_names)} demos in one request; at most {MAX_BATCH}")
    if any("\x00" in name for name in demo_names):  # no stored name holds one; PostgreSQL refuses to compare it
        raise Unprocessable("demos: a demo name must not contain a NUL character; nothing was labeled")
    repeated = sorted((n for n, times in Counter(demo_names).items() if times > 1), key=lambda n: (len(n), n))
    if repeated:
        raise Unprocessable(f"demos: named more than once: {abbreviated(repeated)}")
    demos = _locked_demos(session, dataset_id, demo_names)
    found = {d.name for d in demos}
    missing = [name for name in demo_names if name not in found]  # in the order asked
    if missing:
        raise Unprocessable(f"demos: dataset {dataset_id} has no demo {abbreviated(missing)}; nothing was labeled")
    action = _new_action(session, dataset_id, principal, "batch")
    now = utcnow()
    session.execute(insert(LabelEvent), [
        {"demo_id": d.id, "label": label, "labeler": principal.name, "token_id": principal.token_id,
         "origin": API, "created_at": now, "action_id": action.id} for d in demos])
    for demo in demos:
        demo.label = label
    session.flush()
    order = {name: i for i, name in enumerate(demo_names)}
    return action, sorted(demos, key=lambda d: order[d.name])


@dataclass
class UndoResult:
    action: LabelAction  # the undo itself
    undone: LabelAction  # the act it took back
    restored: list[tuple[IndexedDemo, Label | None]]  # demos given back the label they had before it
    kept: list[tuple[str, str]]  # (demo, labeler) relabeled since by someone else: their label stays


def undo_last(session: Session, dataset_id: int, principal: Principal) -> UndoResult:
    """Take back the caller's latest act on the dataset that still stands (a label, a batch, an import).

    Each demo of it gets back the label it had just before (the previous history row's), recorded as a new row
    with origin `undo`, so the history loses nothing and undoing again goes further back. A demo someone else
    has labeled since keeps their label. 409 when nothing is left to undo, or when an undo of the same act
    raced this one.
    """
    get_dataset(session, dataset_id)
    later = aliased(LabelAction)
    target = session.scalars(
        select(LabelAction).where(LabelAction.dataset_id == dataset_id, LabelAction.labeler == principal.name,
                                  LabelAction.kind != "undo", ~exists().where(later.undoes == LabelAction.id))
        .order_by(LabelAction.id.desc()).limit(1)).one_or_none()
    if target is None:
        raise Conflict(f"nothing to undo: {principal.name} has no label on dataset {dataset_id} left to take back")
    events = list(session.scalars(select(LabelEvent).where(LabelEvent.action_id == target.id)))
    demo_ids = sorted({e.demo_id for e in events})
    demos = {d.id: d for d in session.scalars(
        select(IndexedDemo).where(IndexedDemo.id.in_(demo_ids)).order_by(IndexedDemo.id)
        .with_for_update().execution_options(populate_existing=True))}
    try:
        with session.begin_nested():  # a savepoint: a lost race leaves the transaction usable for the 409
            action = _new_action(session, dataset_id, principal, "undo", undoes=target.id)
    except IntegrityError:
        raise Conflict(f"that act of {principal.name} was undone at the same time; nothing more was undone") from None
    standing = standing_acts(dataset_id)  # the target is undone now, so its own rows no longer stand
    now = utcnow()
    result = UndoResult(action=action, undone=target, restored=[], kept=[])
    for event in sorted(events, key=lambda e: e.demo_id):
        demo = demos[event.demo_id]
        since = session.scalars(select(LabelEvent.labeler).join(IndexedDemo, IndexedDemo.id == LabelEvent.demo_id)
                                .where(LabelEvent.demo_id == demo.id, LabelEvent.id > event.id, *standing)
                                .order_by(LabelEvent.id.desc()).limit(1)).first()
        if since is not None:
            result.kept.append((demo.name, since))
            continue
        before = session.scalars(select(LabelEvent.label).where(LabelEvent.demo_id == demo.id,
                                                                LabelEvent.id < event.id)
                                 .order_by(LabelEvent.id.desc()).limit(1)).first()
        session.add(LabelEvent(demo_id=demo.id, label=before, labeler=principal.name, token_id=principal.token_id,
                               origin=UNDO_ORIGIN, created_at=now, action_id=action.id))
        demo.label = before
        result.restored.append((demo, before))
    session.flush()
    return result


def set_settings(session: Session, dataset_id: int, blind_labeling: bool | None, label_consensus: str | None
                 ) -> tuple[bool, str]:
    """Switch blind labeling and the consensus rule of a dataset (an admin's call; None leaves a setting)."""
    dataset = get_dataset(session, dataset_id)
    if blind_labeling is not None:
        dataset.blind_labeling = blind_labeling
    if label_consensus is not None:
        dataset.label_consensus = label_consensus
    session.flush()
    return dataset.blind_labeling, dataset.label_consensus
