"""Writing robomimic files: `DemoWriter` for new recordings, `write_subset` and `add_masks` for copies, and
`write_export` for what an export hands out (the export job and `discern rank --out` both write through it).

Every file is written to a hidden sibling and moved into place only when complete, so a failure leaves the
destination as it was; a subset copy reads its source through `reading` and never takes a link along.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import h5py
import numpy as np

from worker.demofile.common import _to_str, abbreviated
from worker.demofile.reading import DemoFile
from worker.demofile.validation import _check_demo, validate
from worker.hdf5_guard import DemoFileError, FileLimits, scan_file

# Demo attributes the writers set themselves; callers may not override them.
_RESERVED_DEMO_ATTRS = ("num_samples", "model_file")

SELECTED_KEY = "discern_selected"
"""The filter key every export adds: the demos it selected, in the order chosen."""
PROVENANCE_ATTR = "discern_provenance"
"""Root attribute of an export: a JSON object saying what chose its demos (job, dataset hash, method, config)."""
RANK_ATTR, SCORE_ATTR, LABEL_ATTR = "discern_rank", "discern_score", "discern_label"
"""Attributes of an exported demo's group: its rank (1 = best) and score in the ranking that chose it, and the
label the method predicted (absent where it predicts none). Attributes only: robomimic reads a demo's
`num_samples` and `model_file` and ignores the rest, so its readers see the same demo."""
_VERDICT_ATTRS = (RANK_ATTR, SCORE_ATTR, LABEL_ATTR)


def _check_member_name(name: str, what: str) -> None:
    """Refuse names that HDF5 would turn into nested paths or that are empty."""
    if not isinstance(name, str) or not name or "/" in name or name in (".", ".."):
        raise DemoFileError(f"invalid {what} {name!r}: must be a non-empty name without '/'")


def _write_masks(h5file: h5py.File, masks: Mapping[str, Sequence[str]]) -> None:
    """Write filter keys under mask/ as fixed-length byte strings, the form robomimic writes and decodes."""
    group = h5file.require_group("mask")
    for key, names in masks.items():
        _check_member_name(key, "filter key")
        encoded = [_to_str(name).encode("utf-8") for name in names]
        width = max((len(b) for b in encoded), default=1)
        if key in group:
            del group[key]
        group.create_dataset(key, data=np.array(encoded, dtype=f"S{width}"))


def _copy_attrs(src: h5py.AttributeManager, dst: h5py.AttributeManager) -> None:
    """Copy attributes keeping their stored HDF5 types (fixed vs variable-length strings, int widths)."""
    for name in list(src.keys()):
        value = src[name]
        try:
            dst.create(name, value, dtype=src.get_id(name).dtype)
        except (TypeError, ValueError):
            dst[name] = value


def _temp_path_for(dst: Path) -> Path:
    """A hidden, unique sibling of dst, so os.replace stays on one filesystem (atomic)."""
    return dst.parent / f".{dst.name}.{secrets.token_hex(6)}.tmp"


def _json_default(value: Any) -> Any:
    """Let env_args hold numpy values, which robosuite configurations often do."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"env_args value {value!r} of type {type(value).__name__} is not JSON serializable")


def _same_file(a: Path, b: Path) -> bool:
    if a.exists() and b.exists():
        return os.path.samefile(a, b)
    return a.resolve() == b.resolve()


def write_subset(
    src: str | os.PathLike[str],
    dst: str | os.PathLike[str],
    demos: Sequence[str],
    *,
    renumber: bool = False,
    extra_masks: Mapping[str, Sequence[str]] | None = None,
    validated: bool = False,
) -> dict[str, str]:
    """Copy chosen demos into a new file. Returns mapping old name -> new name.

    Demos are copied in the given order with all attributes; datasets keep their
    dtype, chunks and compression (HDF5 object copy). Source masks are restricted to
    the kept demos, extra_masks (source names) become new filter keys, and data/total
    is updated. dst is written atomically: on any error it is left as it was.
    validated=True skips checking each chosen demo's members and lengths again, for a
    file `validate` has passed before (an uploaded dataset, immutable since): that check
    costs a few ms per demo, a third of an export of large demos.
    """
    src_path, dst_path = Path(src), Path(dst)
    if isinstance(demos, (str, bytes)):
        raise TypeError("demos must be a sequence of demo names, not a single string")
    chosen = list(demos)
    if _same_file(src_path, dst_path):
        raise DemoFileError(f"destination {str(dst_path)!r} is the source file")

    with DemoFile(src_path) as f:
        if not chosen:
            raise DemoFileError("no demos chosen: refusing to write an empty demo file")
        duplicates = sorted((d for d, n in Counter(chosen).items() if n > 1), key=str)
        if duplicates:
            raise DemoFileError(f"demos chosen more than once: {', '.join(duplicates)}")
        for demo in chosen:
            f._demo(demo)  # unknown demo -> DemoFileError
        _ = f.env_args  # refuse to copy a broken env_args
        length = f.length if validated else (lambda demo: _check_demo(f, demo, FileLimits()).length)
        total = sum(length(demo) for demo in chosen)

        renamed = {old: (f"demo_{i}" if renumber else old) for i, old in enumerate(chosen)}
        masks = {
            key: [renamed[m] for m in members if m in renamed] for key, members in f.masks.items()
        }
        for key, members in (extra_masks or {}).items():
            if isinstance(members, (str, bytes)):
                raise TypeError(f"extra mask {key!r} must be a sequence of demo names, not a string")
            if key in masks:
                raise DemoFileError(f"extra mask {key!r} already exists in the source file")
            missing = [m for m in members if m not in renamed]
            if missing:
                raise DemoFileError(
                    f"extra mask {key!r} names demos that are not being copied: {abbreviated(missing)}"
                )
            _check_member_name(key, "filter key")
            masks[key] = [renamed[m] for m in members]

        tmp = _temp_path_for(dst_path)
        try:
            with h5py.File(tmp, "x") as out:
                _copy_attrs(f._h5.attrs, out.attrs)
                out_data = out.create_group("data")
                _copy_attrs(f._data.attrs, out_data.attrs)
                for old, new in renamed.items():
                    demo = f._demo(old)
                    scan_file(demo, None)  # even for a validated file: a copy never takes a link along
                    f._h5.copy(demo, out_data, name=new)
                out_data.attrs["total"] = total
                if masks:
                    _write_masks(out, masks)
            os.replace(tmp, dst_path)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
    return renamed


@dataclass(frozen=True)
class Verdict:
    """One exported demo's place in the ranking that chose it, written as attributes of its group."""

    rank: int
    score: float
    label: str | None = None


def _provenance_json(provenance: Mapping[str, Any]) -> str:
    """The root attribute's text: the caller's record plus the writer's version and time, as strict JSON."""
    if not isinstance(provenance, Mapping):
        raise TypeError(f"provenance must be a mapping, got {type(provenance).__name__}")
    try:
        version = metadata.version("discern")
    except metadata.PackageNotFoundError:  # run from a tree that was never installed
        version = None
    record = {"discern_version": version, "written_at": datetime.now(UTC).isoformat(timespec="seconds"),
              **provenance}
    try:
        return json.dumps(record, sort_keys=True, allow_nan=False, default=_json_default)
    except ValueError as exc:  # NaN or infinity: JSON has no spelling for them
        raise ValueError(f"provenance is not plain JSON: {exc}") from None


def _check_verdicts(verdicts: Mapping[str, Verdict], chosen: Sequence[str]) -> None:
    chosen_set = set(chosen)
    strays = [name for name in verdicts if name not in chosen_set]
    if strays:
        raise DemoFileError(f"verdicts name demos that are not exported: {abbreviated(strays)}")
    for name, verdict in verdicts.items():
        if not isinstance(verdict, Verdict):
            raise TypeError(f"verdict of {name} must be a Verdict, got {type(verdict).__name__}")


def _annotate(path: Path, chosen: Sequence[str], provenance: str, verdicts: Mapping[str, Verdict],
              strip: Sequence[str]) -> None:
    """Write the selected key, the verdict attributes and the provenance into a file this module just wrote.
    `strip` are the demos whose old verdict attributes go first (a source that was itself an export carries the
    verdicts of the ranking that chose it then, which would read as this one's)."""
    with h5py.File(path, "r+") as h5:
        _write_masks(h5, {SELECTED_KEY: chosen})
        data = h5["data"]
        for name in strip:
            attrs = data[name].attrs
            for attr in _VERDICT_ATTRS:
                if attr in attrs:
                    del attrs[attr]
        for name, verdict in verdicts.items():
            attrs = data[name].attrs
            attrs[RANK_ATTR] = np.int64(verdict.rank)
            attrs[SCORE_ATTR] = np.float64(verdict.score)
            if verdict.label is not None:
                attrs[LABEL_ATTR] = str(verdict.label)
        h5.attrs[PROVENANCE_ATTR] = provenance


def write_export(
    src: str | os.PathLike[str],
    dst: str | os.PathLike[str],
    demos: Sequence[str],
    *,
    provenance: Mapping[str, Any],
    verdicts: Mapping[str, Verdict],
    mode: str = "subset",
    validated: bool = False,
) -> None:
    """Write what an export hands out, atomically: the chosen demos (`subset`, through `write_subset`) or the
    whole file (`mask`), the `discern_selected` filter key listing the chosen demos, and what chose them.

    `provenance` (JSON-able: the job, the dataset's hash, the method, its config) becomes the root attribute
    `discern_provenance`, with the writer's version and time added; each of `verdicts` (chosen demos only:
    rank, score, predicted label) becomes attributes of its demo's group. A file is then traced back to its
    ranking without Discern's database. `mask` copies the file as it is, so a file `validate` has not passed
    before (`validated=False`) is validated first.
    """
    src_path, dst_path = Path(src), Path(dst)
    if mode not in ("subset", "mask"):
        raise ValueError(f"mode must be 'subset' or 'mask', got {mode!r}")
    if isinstance(demos, (str, bytes)):
        raise TypeError("demos must be a sequence of demo names, not a single string")
    chosen = list(demos)
    if not chosen:
        raise DemoFileError("no demos chosen: refusing to write an empty export")
    if len(set(chosen)) != len(chosen):
        duplicates = sorted((d for d, n in Counter(chosen).items() if n > 1), key=str)
        raise DemoFileError(f"demos chosen more than once: {abbreviated(duplicates)}")
    if _same_file(src_path, dst_path):
        raise DemoFileError(f"destination {str(dst_path)!r} is the source file")
    record = _provenance_json(provenance)
    _check_verdicts(verdicts, chosen)
    tmp = _temp_path_for(dst_path)
    try:
        if mode == "subset":
            write_subset(src_path, tmp, chosen, validated=validated)
            strip = chosen
        else:
            if not validated:
                validate(src_path)
            with DemoFile(src_path) as f:
                names = f.demo_names
            known = set(names)
            unknown = [d for d in chosen if d not in known]
            if unknown:
                raise DemoFileError(f"unknown demos {abbreviated(unknown)}; the file has {len(names)} demos")
            shutil.copyfile(src_path, tmp)
            strip = names
        _annotate(tmp, chosen, record, verdicts, strip)
        os.replace(tmp, dst_path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def add_masks(path: str | os.PathLike[str], masks: Mapping[str, Sequence[str]]) -> None:
    """Write filter keys into an existing file in place, replacing keys of the same name.

    For files Discern has just written (an export's copy), never for uploaded files, which are immutable.
    Every name must be a demo of the file; nothing is written when one is not.
    """
    path = Path(path)
    with DemoFile(path) as f:
        known = set(f.demo_names)
    for key, members in masks.items():
        if isinstance(members, (str, bytes)):
            raise TypeError(f"mask {key!r} must be a sequence of demo names, not a string")
        _check_member_name(key, "filter key")
        unknown = [m for m in members if m not in known]
        if unknown:
            raise DemoFileError(f"mask {key!r} names demos not in the file: {abbreviated(unknown)}")
    with h5py.File(path, "r+") as h5:
        _write_masks(h5, masks)


class DemoWriter:
    """Creates a new robomimic file from in-memory arrays (used by the simulator).

    Context manager and atomic: demos go to a hidden temp file next to ``path``, which
    replaces ``path`` only on a successful close; on an exception it is removed.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        env_args: Mapping[str, Any],
        *,
        compression: str | None = "gzip",
    ) -> None:
        if not isinstance(env_args, Mapping):
            raise TypeError(f"env_args must be a mapping, got {type(env_args).__name__}")
        self.path = Path(path)
        # Serialise now so a bad env_args fails before any simulation time is spent.
        self._env_args_json = json.dumps(dict(env_args), default=_json_default)
        self._compression = compression
        self._names: list[str] = []
        self._total = 0
        self._masks: dict[str, list[str]] = {}
        self._tmp = _temp_path_for(self.path)
        self._h5: h5py.File | None = h5py.File(self._tmp, "x")
        self._data = self._h5.create_group("data")

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    @property
    def demo_names(self) -> list[str]:
        """Names of the demos added so far, in call order."""
        return list(self._names)

    def _require_open(self) -> h5py.File:
        if self._h5 is None:
            raise ValueError(f"DemoWriter for {str(self.path)!r} is already closed")
        return self._h5

    def _write_array(self, group: h5py.Group, name: str, array: np.ndarray) -> None:
        # Chunked compression cannot be applied to empty arrays.
        compression = self._compression if array.size else None
        group.create_dataset(name, data=array, compression=compression)

    def add_demo(
        self,
        obs: Mapping[str, np.ndarray],
        actions: np.ndarray,
        *,
        rewards: np.ndarray | None = None,
        dones: np.ndarray | None = None,
        states: np.ndarray | None = None,
        next_obs: Mapping[str, np.ndarray] | None = None,
        model_file: str | None = None,
        attrs: Mapping[str, Any] | None = None,
    ) -> str:
        """Write one demo and return its name (demo_0, demo_1, ... in call order).

        Everything is checked before anything is written, so a rejected demo leaves no trace.
        """
        self._require_open()
        name = f"demo_{len(self._names)}"
        actions = np.asarray(actions)
        if actions.ndim == 0:
            raise DemoFileError(f"{name}: actions is a scalar; expected an array with a time axis")
        steps = int(actions.shape[0])
        if steps == 0:
            raise DemoFileError(f"{name}: actions has length 0")
        if not obs:
            raise DemoFileError(f"{name}: obs is empty; at least one observation key is required")

        def per_step(where: str, value: Any) -> np.ndarray:
            array = np.asarray(value)
            length = None if array.ndim == 0 else int(array.shape[0])
            if length != steps:
                raise DemoFileError(
                    f"{name}: {where} has {length if length is not None else 'no'} steps "
                    f"but actions has {steps}"
                )
            return array

        obs_arrays: dict[str, np.ndarray] = {}
        for key, value in obs.items():
            _check_member_name(key, "obs key")
            obs_arrays[key] = per_step(f"obs/{key}", value)
        next_arrays: dict[str, np.ndarray] | None = None
        if next_obs is not None:
            next_arrays = {}
            for key, value in next_obs.items():
                _check_member_name(key, "next_obs key")
                next_arrays[key] = per_step(f"next_obs/{key}", value)
        optional = {
            where: per_step(where, value)
            for where, value in (("states", states), ("rewards", rewards), ("dones", dones))
            if value is not None
        }
        extra_attrs = dict(attrs or {})
        reserved = [k for k in _RESERVED_DEMO_ATTRS if k in extra_attrs]
        if reserved:
            raise DemoFileError(f"{name}: attrs {', '.join(reserved)} are set by the writer")
        if model_file is not None and not isinstance(model_file, str):
            raise TypeError(f"model_file must be an XML string, got {type(model_file).__name__}")

        group = self._data.create_group(name)
        try:
            self._write_array(group, "actions", actions)
            obs_group = group.create_group("obs")
            for key, array in obs_arrays.items():
                self._write_array(obs_group, key, array)
            if next_arrays is not None:
                next_group = group.create_group("next_obs")
                for key, array in next_arrays.items():
                    self._write_array(next_group, key, array)
            for where, array in optional.items():
                self._write_array(group, where, array)
            for key, value in extra_attrs.items():
                group.attrs[key] = value
            group.attrs["num_samples"] = steps
            if model_file is not None:
                group.attrs["model_file"] = model_file
        except BaseException:
            del self._data[name]
            raise
        self._names.append(name)
        self._total += steps
        return name

    def set_mask(self, key: str, demos: Sequence[str]) -> None:
        """Define (or redefine) a filter key over demos already added."""
        self._require_open()
        _check_member_name(key, "filter key")
        if isinstance(demos, (str, bytes)):
            raise TypeError("demos must be a sequence of demo names, not a single string")
        members = list(demos)
        known = set(self._names)
        unknown = [d for d in members if d not in known]
        if unknown:
            raise DemoFileError(f"mask {key!r} names demos not written yet: {abbreviated(unknown)}")
        if len(set(members)) != len(members):
            raise DemoFileError(f"mask {key!r} names a demo more than once")
        self._masks[key] = members

    def close(self) -> None:
        """Write file-level attributes and masks, then move the file into place."""
        if self._h5 is None:
            return
        try:
            if not self._names:
                raise DemoFileError("no demos were added: refusing to write an empty demo file")
            self._data.attrs["env_args"] = self._env_args_json
            self._data.attrs["total"] = self._total
            if self._masks:
                _write_masks(self._h5, self._masks)
            self._h5.close()
            self._h5 = None
            os.replace(self._tmp, self.path)
        except BaseException:
            self.abort()
            raise

    def abort(self) -> None:
        """Discard everything written; ``path`` is left as it was."""
        if self._h5 is not None:
            try:
                self._h5.close()
            finally:
                self._h5 = None
        self._tmp.unlink(missing_ok=True)
