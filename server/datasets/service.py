"""Datasets: check an upload with the foundation's rules, store it, index its demos; list, get, delete."""

from __future__ import annotations

import re
import uuid
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sqlalchemy import func, insert, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, selectinload

from server.auth.service import Principal
from server.blobstore import BlobStore
from server.datasets.upload import StagedUpload
from server.db import after_commit, after_rollback, analyze_after_commit
from server.errors import Conflict, NotFound, Unprocessable
from server.models import Dataset, FilterKey, FilterKeyDemo, IndexedDemo, Label
from worker.demofile import DemoFile, DemoFileError, DemoInfo, FileLimits, demo_sort_key, validate
from worker.l2d.data import MASK_LABELS

OPERATOR_KEY = re.compile(r".+_operator_\d+")

UsageCheck = Callable[[Session, Dataset], str | None]
"""Says why a dataset cannot be deleted right now ("job 7 is training on it"), or None when it can.

The app keeps a list of these (`app.state.dataset_usage_checks`); the jobs service adds its own, so deleting a
dataset a job is using answers 409 without this module knowing about jobs.
"""

DeleteHook = Callable[[Session, BlobStore, Dataset], None]
"""Removes what belongs to a dataset being deleted, in the same transaction (`app.state.dataset_delete_hooks`):
the jobs service deletes the dataset's jobs and, once that commits, their blobs."""


@dataclass
class FileIndex:
    """What SQL records of a checked file."""

    infos: list[DemoInfo]
    masks: dict[str, list[str]]
    env_args: dict[str, Any] | None
    sources: dict[str, str] = field(default_factory=dict)

    @property
    def obs_keys(self) -> dict[str, dict[str, Any]]:
        keys: dict[str, dict[str, Any]] = {}
        for info in self.infos:
            for key, array in info.obs.items():
                keys.setdefault(key, {"shape": list(array.shape), "dtype": array.dtype})
        return keys


def index_file(path: Path, display_name: str, limits: FileLimits | None = None) -> FileIndex:
    """Validate a file and read what the index needs; Unprocessable (422) naming the problem otherwise."""
    try:
        infos = validate(path, limits)
        with DemoFile(path) as f:
            masks = f.masks
            env_args = f.env_args
    except DemoFileError as exc:
        # The messages name the temporary file; the user knows it by the name they gave it.
        message = str(exc).replace(repr(str(path)), repr(display_name)).replace(str(path), display_name)
        raise Unprocessable(message) from None
    sources: dict[str, str] = {}
    for key in sorted(masks):  # a demo in several operator keys takes the first by name
        if OPERATOR_KEY.fullmatch(key):
            for demo in masks[key]:
                sources.setdefault(demo, key)
    return FileIndex(infos=infos, masks=masks, env_args=env_args, sources=sources)


def find_by_sha256(session: Session, sha256: str) -> Dataset | None:
    return session.scalars(select(Dataset).where(Dataset.sha256 == sha256)).one_or_none()


def add_dataset(session: Session, blobs: BlobStore, staged: StagedUpload, principal: Principal,
                limits: FileLimits | None = None) -> tuple[Dataset, bool]:
    """Index and store an upload in the caller's transaction. Returns (dataset, created); the same bytes
    again return the existing dataset. The blob is removed again if the transaction rolls back."""
    index = index_file(staged.path, staged.name, limits)
    # The blob goes in before any SQL runs, so no transaction (on SQLite: the write lock) is held while a big
    # file travels to S3. Its key is new, so removing it again never touches another dataset's blob.
    key = f"datasets/{uuid.uuid4().hex}.hdf5"
    blobs.put_file(key, staged.path)
    after_rollback(session, lambda: blobs.delete(key))

    existing = find_by_sha256(session, staged.sha256)
    if existing is not None:
        blobs.delete(key)
        return existing, False

    env_name = index.env_args.get("env_name") if index.env_args else None
    dataset = Dataset(
        name=staged.name,
        sha256=staged.sha256,
        size_bytes=staged.size,
        blob_key=key,
        num_demos=len(index.infos),
        total_steps=sum(info.length for info in index.infos),
        env_name=str(env_name)[:255] if env_name is not None else None,
        env_args=index.env_args,
        obs_keys=index.obs_keys,
        created_by=principal.name,
    )
    try:
        with session.begin_nested():  # a savepoint, so losing a race on sha256 leaves the transaction usable
            session.add(dataset)
            session.flush()
            demos = [
                IndexedDemo(
                    dataset_id=dataset.id,
                    name=info.name,
                    number=demo_sort_key(info.name),
                    length=info.length,
                    source=index.sources.get(info.name),
                    obs={k: {"shape": list(a.shape), "dtype": a.dtype} for k, a in info.obs.items()},
                    action={"shape": list(info.action.shape), "dtype": info.action.dtype},
                )
                for info in index.infos
            ]
            session.add_all(demos)
            keys = [FilterKey(dataset_id=dataset.id, name=k, size=len(m)) for k, m in index.masks.items()]
            session.add_all(keys)
            session.flush()
            demo_ids = {d.name: d.id for d in demos}
            members = [
                {"filter_key_id": fk.id, "demo_id": demo_ids[name]}
                for fk in keys
                for name in dict.fromkeys(index.masks[fk.name])  # a name listed twice counts once
            ]
            if members:
                session.execute(insert(FilterKeyDemo), members)
        analyze_after_commit(session, [IndexedDemo, FilterKeyDemo, FilterKey])
    except IntegrityError:
        existing = find_by_sha256(session, staged.sha256)  # the same bytes, uploaded concurrently
        if existing is None:
            raise
        blobs.delete(key)
        return existing, False
    return dataset, True


def list_datasets(session: Session) -> list[Dataset]:
    return list(session.scalars(select(Dataset).options(selectinload(Dataset.filter_keys)).order_by(Dataset.id)))


def get_dataset(session: Session, dataset_id: int) -> Dataset:
    """The dataset; its filter keys load when first read (most requests that name a dataset never read them,
    and loading them with it was a second query on every demo page)."""
    dataset = session.get(Dataset, dataset_id)
    if dataset is None:
        raise NotFound(f"no dataset with id {dataset_id}")
    return dataset


def sources_of(session: Session, dataset_ids: list[int]) -> dict[int, list[str]]:
    rows = session.execute(
        select(IndexedDemo.dataset_id, IndexedDemo.source)
        .where(IndexedDemo.dataset_id.in_(dataset_ids), IndexedDemo.source.is_not(None))
        .distinct()
    )
    found: dict[int, list[str]] = {i: [] for i in dataset_ids}
    for dataset_id, source in rows:
        if source is not None:  # none is: the WHERE; said again for the type
            found[dataset_id].append(source)
    return {i: sorted(s) for i, s in found.items()}


def default_mapping(filter_keys: set[str]) -> dict[str, Label]:
    """Every quality filter key among `filter_keys` with its label, as the CLI reads a file (MASK_LABELS): what
    a dataset's answer offers the label import, and what the import applies when asked for no mapping."""
    return {key: Label(label) for key, label in MASK_LABELS.items() if key in filter_keys}


def label_counts_of(session: Session, demos: Mapping[int, int]) -> dict[int, dict[str, int]]:
    """Per dataset (`demos`: dataset id -> its demo count, which upload fixed): demos per latest label,
    `unlabeled` and `total`, in one grouped query for a whole list. Only labeled demos are read, on the label
    index, and the rest are unlabeled: grouping every demo read all 10,000 rows of a big dataset at each label
    click (2.4 ms on PostgreSQL, 0.9 ms for its 1,300 labeled ones)."""
    found: dict[int, dict[str, int]] = {i: {label.value: 0 for label in Label} for i in demos}
    rows = session.execute(select(IndexedDemo.dataset_id, IndexedDemo.label, func.count())
                           .where(IndexedDemo.dataset_id.in_(list(demos)), IndexedDemo.label.is_not(None))
                           .group_by(IndexedDemo.dataset_id, IndexedDemo.label)).tuples()
    for dataset_id, label, count in rows:
        if label is not None:  # none is: the WHERE; said again for the type
            found[dataset_id][label.value] = int(count)
    return {i: counts | {"unlabeled": demos[i] - sum(counts.values()), "total": demos[i]}
            for i, counts in found.items()}


def delete_dataset(session: Session, blobs: BlobStore, dataset_id: int, checks: list[UsageCheck],
                   hooks: Sequence[DeleteHook] = ()) -> None:
    """Remove the rows now and the blob once that has committed; 409 while something uses the dataset."""
    dataset = get_dataset(session, dataset_id)
    for check in checks:
        reason = check(session, dataset)
        if reason:
            raise Conflict(f"dataset {dataset_id} is in use and cannot be deleted: {reason}")
    for hook in hooks:
        hook(session, blobs, dataset)
    key = dataset.blob_key
    session.delete(dataset)  # demos, labels and filter keys go by ON DELETE CASCADE
    session.flush()
    after_commit(session, lambda: blobs.delete(key))
