"""Reading demos: from SQL for listings, from the stored file for trajectories."""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy import ColumnElement, Select, Text, UnaryExpression, case, cast, func, select
from sqlalchemy.orm import Session

from server.blobstore import BlobStore
from server.datasets.service import get_dataset
from server.errors import NotFound, PayloadTooLarge, Unprocessable
from server.models import Dataset, FilterKey, FilterKeyDemo, IndexedDemo, Label
from server.seen_labels import ShownLabel
from worker.demofile import DemoFile

SORT_KEYS = ("name", "length", "label", "source")


def _label_rank(label: ShownLabel) -> ColumnElement[int]:
    """Labels sort best first; unlabeled demos come last either way."""
    return case({Label.good.value: 0, Label.okay.value: 1, Label.bad.value: 2}, value=label, else_=3)


def get_demo(session: Session, dataset_id: int, name: str) -> IndexedDemo:
    demo = session.scalars(select(IndexedDemo).where(IndexedDemo.dataset_id == dataset_id,
                                                     IndexedDemo.name == name)).one_or_none()
    if demo is None:
        get_dataset(session, dataset_id)  # 404 for the dataset first, when that is what is missing
        raise NotFound(f"dataset {dataset_id} has no demo {name!r}")
    return demo


def filter_key_id(session: Session, dataset: Dataset, name: str) -> int:
    for key in dataset.filter_keys:
        if key.name == name:
            return key.id
    known = ", ".join(k.name for k in dataset.filter_keys) or "none"
    raise Unprocessable(f"dataset {dataset.id} has no filter key {name!r}; its filter keys: {known}")


def demo_filters(session: Session, dataset: Dataset, *, labels: list[Label], unlabeled: bool | None,
                 source: str | None, filter_key: str | None, shown_label: ShownLabel = IndexedDemo.label
                 ) -> list[ColumnElement[bool]]:
    """The WHERE conditions of a demo listing's filters (every list of demos filters the same way).

    `labels` and `unlabeled=true` add up (good or unlabeled); `unlabeled=false` alone means labeled only.
    `shown_label` is the label the caller is shown (`server.seen_labels`: a blind labeler's own).
    """
    conditions: list[ColumnElement[bool]] = [IndexedDemo.dataset_id == dataset.id]
    if labels and unlabeled:
        conditions.append(shown_label.in_(labels) | shown_label.is_(None))
    elif labels:
        conditions.append(shown_label.in_(labels))
    elif unlabeled is True:
        conditions.append(shown_label.is_(None))
    elif unlabeled is False:
        conditions.append(shown_label.is_not(None))
    if source is not None:
        conditions.append(IndexedDemo.source == source)
    if filter_key is not None:
        key_id = filter_key_id(session, dataset, filter_key)
        conditions.append(IndexedDemo.id.in_(select(FilterKeyDemo.demo_id)
                                             .where(FilterKeyDemo.filter_key_id == key_id)))
    return conditions


def _total(session: Session, dataset: Dataset, query: Select[Any], *, labels: list[Label], unlabeled: bool | None,
           source: str | None, filter_key: str | None) -> int:
    """The demos a listing's filters match, over all pages. Without filters, the dataset's demo count (upload
    fixed it); with a filter key alone, the key's members counted on its own index: every member is a demo of
    this dataset, so no demo row is read (counting through the join read all 10,000 of a big dataset's demos
    for each page, 2.3 ms of 2.7 on PostgreSQL)."""
    if not labels and unlabeled is None and source is None:
        if filter_key is None:
            return dataset.num_demos
        key_id = filter_key_id(session, dataset, filter_key)
        return session.scalar(select(func.count()).select_from(FilterKeyDemo)
                              .where(FilterKeyDemo.filter_key_id == key_id)) or 0
    return session.scalar(select(func.count()).select_from(query.subquery())) or 0


# A page's columns: the demo table's, with obs and action as their stored JSON text (`list_demos`).
_PAGE_COLUMNS = [*(c for c in IndexedDemo.__table__.columns if c.key not in ("obs", "action")),
                 cast(IndexedDemo.obs, Text).label("obs"), cast(IndexedDemo.action, Text).label("action")]


def list_demos(
    session: Session,
    dataset_id: int,
    *,
    offset: int,
    limit: int,
    sort: str,
    labels: list[Label],
    unlabeled: bool | None,
    source: str | None,
    filter_key: str | None,
    shown_label: ShownLabel = IndexedDemo.label,
) -> tuple[list[Any], int]:
    """One page of demos and the number matching the filters (`demo_filters`); `shown_label` is the label the
    caller is shown, which the label filters and sort read.

    The demos are rows of the table's columns (read like an `IndexedDemo`: `.id`, `.label`, ...), not ORM objects:
    a page is read-only, and building 50 ORM objects took longer than the query. Their `obs` and `action` are the
    stored JSON text, not parsed: nearly every demo of a dataset has the same shapes, so `DemoOut.shown` parses
    each distinct text once. Without filters the total is the dataset's demo count, which upload fixed, so no count
    runs over every demo.
    """
    dataset = get_dataset(session, dataset_id)
    conditions = demo_filters(session, dataset, labels=labels, unlabeled=unlabeled, source=source,
                              filter_key=filter_key, shown_label=shown_label)
    query = select(*_PAGE_COLUMNS).where(*conditions)
    total = _total(session, dataset, query, labels=labels, unlabeled=unlabeled, source=source, filter_key=filter_key)
    descending = sort.startswith("-")
    key = sort.lstrip("-")
    column: Any = {"name": IndexedDemo.number, "length": IndexedDemo.length, "label": _label_rank(shown_label),
                   "source": IndexedDemo.source}[key]
    order: list[UnaryExpression[Any]] = []
    if key == "label":  # unlabeled last in both directions
        order.append((shown_label.is_(None)).asc())
    if key == "source":
        order.append((IndexedDemo.source.is_(None)).asc())
    order.append(column.desc() if descending else column.asc())
    if key != "name":  # ties in name order (ordering by the number twice made SQLite sort every page again)
        order.append(IndexedDemo.number.asc())
    items = list(session.execute(query.order_by(*order).offset(offset).limit(limit)).all())
    return items, total


def demo_filter_keys(session: Session, demo: IndexedDemo) -> list[str]:
    return list(session.scalars(
        select(FilterKey.name).join(FilterKeyDemo, FilterKeyDemo.filter_key_id == FilterKey.id)
        .where(FilterKeyDemo.demo_id == demo.id).order_by(FilterKey.name)
    ))


def _available(demo: IndexedDemo, f: DemoFile) -> list[str]:
    info = f.info(demo.name)
    keys = ["actions"] + [f"obs/{k}" for k in info.obs]
    keys += [k for k, present in (("rewards", info.has_rewards), ("dones", info.has_dones),
                                  ("states", info.has_states)) if present]
    return keys


def _plain(array: np.ndarray) -> list[Any]:
    """JSON-ready values; NaN and infinities (not JSON) become null."""
    if array.dtype.kind == "f" and not np.isfinite(array).all():
        values = array.astype(object)
        values[~np.isfinite(array)] = None
        return values.tolist()
    return array.tolist()


@dataclass(frozen=True)
class Window:
    """The time steps a trajectory request asks for: start, start + stride, ... before stop."""

    start: int
    stop: int
    stride: int

    @property
    def steps(self) -> range:
        return range(self.start, self.stop, self.stride)


def trajectory(blobs: BlobStore, dataset: Dataset, demo: IndexedDemo, keys: list[str], window: Window,
               max_values: int) -> dict[str, Any]:
    """Arrays of one demo, the window's steps only, for plotting.

    Keys are `actions`, `rewards`, `dones`, `states` and `obs/<key>`; none means actions and the
    low-dimensional observations. The size is computed from the file's stored shapes and refused past
    `max_values` before anything is read, and only the window's steps are read: a small compressed file may
    declare gigabytes, and one request must never cost more than the answer it gives.
    """
    if window.start >= demo.length and demo.length > 0:
        raise Unprocessable(f"start: {demo.name} has steps 0 to {demo.length - 1}; start {window.start} is past them")
    if window.stop <= window.start:
        raise Unprocessable(f"stop: {window.stop} is not after start {window.start}")
    steps = len(window.steps)
    if not keys:
        keys = ["actions"] + [f"obs/{k}" for k, v in demo.obs.items() if len(v["shape"]) <= 1]
    keys = list(dict.fromkeys(keys))
    with DemoFile(blobs.local_path(dataset.blob_key)) as f:
        available = _available(demo, f)
        unknown = [k for k in keys if k not in available]
        if unknown:
            raise Unprocessable(
                f"{demo.name} has no array {', '.join(map(repr, unknown))}; it has: {', '.join(available)}"
            )
        estimate = sum(steps * math.prod(f.shape(demo.name, k)[1:]) for k in keys)
        if estimate > max_values:
            raise PayloadTooLarge(
                f"{estimate} values asked for, more than the limit of {max_values} "
                "(DISCERN_MAX_TRAJECTORY_VALUES): ask for fewer keys, a shorter window or a larger stride"
            )
        arrays: dict[str, Any] = {}
        for key in keys:
            values = f.window(demo.name, key, window.start, window.stop, window.stride)
            arrays[key] = {"shape": list(values.shape), "dtype": str(values.dtype), "data": _plain(values)}
    return {"demo": demo.name, "length": demo.length, "stride": window.stride, "start": window.start,
            "stop": window.stop, "steps": list(window.steps), "arrays": arrays}


def image_keys(demo: IndexedDemo) -> list[str]:
    """The demo's obs keys that hold frames: (T, H, W, 3) colour or (T, H, W) / (T, H, W, 1) grey uint8."""
    return [k for k, v in demo.obs.items() if v.get("dtype") == "uint8" and (
        len(v["shape"]) == 2 or (len(v["shape"]) == 3 and v["shape"][-1] in (1, 3)))]


def frame_jpeg(blobs: BlobStore, dataset: Dataset, demo: IndexedDemo, key: str, step: int, max_bytes: int,
               quality: int = 90) -> bytes:
    """One image observation of one step, as JPEG, for the demo view (its own small request per frame, so a
    long demo's video is never one huge JSON array). A frame larger than `max_bytes` is refused unread."""
    from PIL import Image

    images = image_keys(demo)
    if key not in images:
        raise NotFound(f"{demo.name} has no image obs {key!r}; its image obs: {', '.join(images) or 'none'}")
    if not 0 <= step < demo.length:
        raise NotFound(f"{demo.name} has no step {step}: it has steps 0 to {demo.length - 1}")
    with DemoFile(blobs.local_path(dataset.blob_key)) as f:
        frame_bytes = math.prod(f.shape(demo.name, f"obs/{key}")[1:])  # uint8: one byte a value
        if frame_bytes > max_bytes:
            raise PayloadTooLarge(f"a frame of obs/{key} is {frame_bytes} bytes, more than the limit of "
                                  f"{max_bytes} (DISCERN_MAX_FRAME_BYTES)")
        pixels = np.asarray(f.obs_at(demo.name, key, step))
    if pixels.ndim == 3 and pixels.shape[-1] == 1:
        pixels = pixels[..., 0]
    out = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(pixels)).save(out, format="JPEG", quality=quality, subsampling=0)
    return out.getvalue()
