"""robomimic-format demonstration files: lazy reading, validation and writing.

Every part of Discern that touches demonstrations goes through this module, so the
rules about what a usable file looks like live in one place.

Layout (robomimic v0.1 and v1.5)::

    data/                       attrs: env_args (JSON, str or bytes), total (optional)
    data/demo_N/                attrs: num_samples (optional), model_file (optional)
    data/demo_N/actions         (T, A)
    data/demo_N/obs/<key>       (T, ...)            required, at least one key
    data/demo_N/next_obs/<key>  (T, ...)            optional
    data/demo_N/states          (T, S)              optional
    data/demo_N/rewards         (T,)                optional
    data/demo_N/dones           (T,)                optional
    mask/<filter_key>           1-d demo names      optional
"""

from __future__ import annotations

import json
import os
import re
import secrets
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import h5py
import numpy as np

from worker.hdf5_guard import DemoFileError, FileLimits, member, member_names, scan_file

__all__ = [
    "ArrayInfo",
    "DemoFile",
    "DemoFileError",
    "DemoInfo",
    "DemoWriter",
    "FileLimits",
    "add_masks",
    "demo_sort_key",
    "validate",
    "write_subset",
]

_DEMO_PREFIX = "demo_"
# robomimic's demo_<int>, canonical (no sign, no leading zero, ASCII digits): two names never share a number.
_DEMO_NAME = re.compile(r"demo_(0|[1-9][0-9]*)")
MAX_DEMO_NAME = 64
"""Longest demo group name (the SQL column's width)."""
_MAX_DEMO_NUMBER = 2**63 - 1
# Optional per-demo arrays that, when present, must have one entry per time step.
_OPTIONAL_ARRAYS = ("states", "rewards", "dones")
# Demo attributes the writers set themselves; callers may not override them.
_RESERVED_DEMO_ATTRS = ("num_samples", "model_file")
# Widest fixed-length string a mask entry may be stored as (a demo name is at most MAX_DEMO_NAME characters).
_MAX_MASK_ITEM_BYTES = 4 * MAX_DEMO_NAME


@dataclass(frozen=True)
class ArrayInfo:
    """Shape of one time step (without T) and the dtype name, e.g. ``(3,)``, ``"float64"``."""

    shape: tuple[int, ...]
    dtype: str


@dataclass(frozen=True)
class DemoInfo:
    """What a demo contains, read from shapes and attributes only."""

    name: str
    length: int  # T, the number of actions
    num_samples: int | None  # the attribute as stored (None when missing)
    obs: dict[str, ArrayInfo]
    action: ArrayInfo
    has_states: bool
    has_rewards: bool
    has_dones: bool
    has_next_obs: bool
    has_model_file: bool


def demo_sort_key(name: str) -> int:
    """Number of a demo group name ('demo_10' -> 10), so demo_2 sorts before demo_10."""
    match = _DEMO_NAME.fullmatch(name) if len(name) <= MAX_DEMO_NAME else None
    if match is None:
        shown = name if len(name) <= MAX_DEMO_NAME else f"{name[:MAX_DEMO_NAME]}... ({len(name)} characters)"
        raise DemoFileError(f"badly named demo group {shown!r}: expected demo_<integer>, the integer without "
                            f"leading zeros, at most {MAX_DEMO_NAME} characters")
    number = int(match.group(1))
    if number > _MAX_DEMO_NUMBER:
        raise DemoFileError(f"demo group {name!r}: its number is larger than {_MAX_DEMO_NUMBER}")
    return number


# --------------------------------------------------------------------------- helpers


def _to_str(value: Any, where: str = "a stored string") -> str:
    """Decode a stored string, which h5py may hand back as str, bytes or numpy bytes."""
    if isinstance(value, (bytes, np.bytes_)):
        try:
            return bytes(value).decode("utf-8")
        except UnicodeDecodeError:
            raise DemoFileError(f"{where} is not valid UTF-8") from None
    return str(value)


def _plain(value: Any) -> Any:
    """Turn an attribute value into plain Python: bytes -> str, numpy scalars -> int/float/bool."""
    if isinstance(value, (bytes, np.bytes_, np.str_)):
        return _to_str(value)
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray) and value.dtype.kind in "SOU":
        return [_to_str(v) for v in value.reshape(-1)] if value.ndim <= 1 else value
    return value


def _as_int(value: Any, what: str) -> int:
    """Read an integer attribute that may be a Python int, a numpy integer or a 1-element array."""
    if isinstance(value, np.ndarray) and value.size == 1:
        value = value.reshape(()).item()
    if isinstance(value, (bool, np.bool_)):
        raise DemoFileError(f"{what} must be an integer, got {value!r}")
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)) and float(value).is_integer():
        return int(value)
    raise DemoFileError(f"{what} must be an integer, got {value!r}")


def _check_member_name(name: str, what: str) -> None:
    """Refuse names that HDF5 would turn into nested paths or that are empty."""
    if not isinstance(name, str) or not name or "/" in name or name in (".", ".."):
        raise DemoFileError(f"invalid {what} {name!r}: must be a non-empty name without '/'")


def _time_steps(obj: Any, where: str) -> int:
    """Length of the time axis of a per-step array; a scalar dataset has none."""
    if not isinstance(obj, h5py.Dataset):
        raise DemoFileError(f"{where} is not a dataset")
    if obj.ndim == 0:
        raise DemoFileError(f"{where} is a scalar; expected an array with a time axis")
    return int(obj.shape[0])


def _array_info(obj: h5py.Dataset, where: str) -> ArrayInfo:
    _time_steps(obj, where)
    return ArrayInfo(shape=tuple(int(n) for n in obj.shape[1:]), dtype=str(obj.dtype))


def abbreviated(names: Sequence[str], limit: int = 10) -> str:
    """Demo names for an error message: the first `limit`, then how many in all ("a, b, ... (12 in all)"). The one
    spelling of such a list, for this module's errors and the server's (labels, exports, recordings)."""
    shown = ", ".join(names[:limit])
    return shown + (f", ... ({len(names)} in all)" if len(names) > limit else "")


def _open_hdf5(path: Path) -> h5py.File:
    """Open read-only, turning every way of not being an HDF5 file into a DemoFileError."""
    if not path.exists():
        raise DemoFileError(f"{str(path)!r} does not exist")
    if not path.is_file():
        raise DemoFileError(f"{str(path)!r} is not a regular file")
    # Check the signature first: h5py's error for a text file is cryptic.
    try:
        signed = h5py.is_hdf5(path)
    except OSError as exc:
        raise DemoFileError(f"{str(path)!r} cannot be read as HDF5: {exc}") from exc
    if not signed:
        raise DemoFileError(f"{str(path)!r} is not an HDF5 file (no HDF5 signature)")
    try:
        return h5py.File(path, "r")
    except OSError as exc:  # truncated or corrupt
        raise DemoFileError(f"{str(path)!r} cannot be read as HDF5: {exc}") from exc


def _demo_names(data: h5py.Group) -> list[str]:
    """Demo group names under data/, in numeric order; other members are ignored unless named demo_*."""
    numbered = [(demo_sort_key(name), name) for name in member_names(data, "data")
                if name.startswith(_DEMO_PREFIX)]
    return [name for _, name in sorted(numbered)]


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


def _refuse_constant(name: str) -> Any:
    raise DemoFileError(f"data attr env_args holds {name}, which JSON (and the database) cannot store")


# --------------------------------------------------------------------------- reader


class DemoFile:
    """Lazy reader: opens the HDF5 read-only, reads arrays only when asked.

    Opening reads nothing but the root; a demo is looked up by its name, so one request on a file of
    100,000 demos costs what it costs on a file of one. Every member is reached through hard links only and
    every array is checked to live in this file (`worker.hdf5_guard`).
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._h5 = _open_hdf5(self.path)
        try:
            data = member(self._h5, "data", "the file")
            if data is None:
                raise DemoFileError("no 'data' group: not a robomimic demo file")
            if not isinstance(data, h5py.Group):
                raise DemoFileError("'data' is not a group: not a robomimic demo file")
            self._data: h5py.Group = data
        except BaseException:
            self._h5.close()
            raise
        self._infos: dict[str, DemoInfo] = {}
        self._groups: dict[str, h5py.Group] = {}  # lookups through `member`, once per demo
        self._members: dict[tuple[str, str], dict[str, h5py.Dataset]] = {}

    @classmethod
    def open(cls, path: str | os.PathLike[str]) -> Self:
        """Alias of the constructor, for ``with DemoFile.open(p) as f:``."""
        return cls(path)

    def close(self) -> None:
        self._h5.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"DemoFile({str(self.path)!r})"

    # ---- file level

    @cached_property
    def _names(self) -> list[str]:
        return _demo_names(self._data)

    @property
    def demo_names(self) -> list[str]:
        """Demo names in numeric order (a copy; the group is listed once, when first asked)."""
        return list(self._names)

    @cached_property
    def env_args(self) -> dict[str, Any] | None:
        """The parsed data/env_args JSON, or None when the attribute is missing."""
        raw = self._data.attrs.get("env_args")
        if raw is None:
            return None
        try:
            parsed = json.loads(_to_str(raw, "data attr env_args"), parse_constant=_refuse_constant)
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise DemoFileError(f"data attr env_args is not valid JSON: {exc}") from exc
        except RecursionError:
            raise DemoFileError("data attr env_args is nested too deeply") from None
        if not isinstance(parsed, dict):
            raise DemoFileError(f"data attr env_args must be a JSON object, got {type(parsed).__name__}")
        return parsed

    @cached_property
    def total(self) -> int | None:
        """The data/total attribute (sum of demo lengths per robomimic), None when missing."""
        raw = self._data.attrs.get("total")
        return None if raw is None else _as_int(raw, "data attr total")

    def _mask_datasets(self) -> dict[str, h5py.Dataset]:
        """Filter key -> its 1-d string dataset, unread; {} when the file has no mask group."""
        group = member(self._h5, "mask", "the file")
        if group is None:
            return {}
        if not isinstance(group, h5py.Group):
            raise DemoFileError("'mask' is not a group")
        found = {}
        for key in member_names(group, "mask"):
            obj = member(group, key, "mask")
            where = f"mask/{key}"
            if not isinstance(obj, h5py.Dataset):
                raise DemoFileError(f"{where} is not a dataset")
            if obj.ndim != 1:
                raise DemoFileError(f"{where} must be a 1-d array of demo names, has shape {obj.shape}")
            if h5py.check_string_dtype(obj.dtype) is None:
                raise DemoFileError(f"{where} must hold strings, has dtype {obj.dtype}")
            if obj.dtype.kind == "S" and obj.dtype.itemsize > _MAX_MASK_ITEM_BYTES:
                raise DemoFileError(f"{where} stores names {obj.dtype.itemsize} bytes wide; demo names are at "
                                    f"most {MAX_DEMO_NAME} characters")
            found[key] = obj
        return found

    @cached_property
    def masks(self) -> dict[str, list[str]]:
        """Filter key -> demo names, in stored order; {} when the file has no mask group."""
        return {key: [_to_str(v, f"a name in mask/{key}") for v in obj[()]]
                for key, obj in self._mask_datasets().items()}

    def mask(self, key: str) -> list[str]:
        """Demo names of one filter key."""
        masks = self.masks
        if key not in masks:
            known = ", ".join(masks) if masks else "none"
            raise DemoFileError(f"unknown filter key {key!r}; known filter keys: {known}")
        return list(masks[key])

    # ---- per demo

    def _demo(self, demo: str) -> h5py.Group:
        cached = self._groups.get(demo)
        if cached is not None:
            return cached
        group = None
        if isinstance(demo, str) and len(demo) <= MAX_DEMO_NAME and _DEMO_NAME.fullmatch(demo):
            group = member(self._data, demo, "data")
        if group is None:
            names = self._names
            raise DemoFileError(
                f"unknown demo {demo!r}; the file has {len(names)} demos: {abbreviated(names)}"
            )
        if not isinstance(group, h5py.Group):
            raise DemoFileError(f"data/{demo} is not a group")
        self._groups[demo] = group
        return group

    def _obs_group(self, demo: str) -> h5py.Group:
        group = member(self._demo(demo), "obs", demo)
        if group is None:
            raise DemoFileError(f"{demo} has no 'obs' group")
        if not isinstance(group, h5py.Group):
            raise DemoFileError(f"{demo}/obs is not a group")
        return group

    def _actions(self, demo: str) -> h5py.Dataset:
        actions = member(self._demo(demo), "actions", demo)
        if actions is None:
            raise DemoFileError(f"{demo} has no 'actions' dataset")
        _time_steps(actions, f"{demo}/actions")
        return actions

    def _optional_dataset(self, demo: str, name: str) -> h5py.Dataset | None:
        obj = member(self._demo(demo), name, demo)
        if obj is not None and not isinstance(obj, h5py.Dataset):
            raise DemoFileError(f"{demo}/{name} is not a dataset")
        return obj

    def _optional(self, demo: str, name: str) -> np.ndarray | None:
        obj = self._optional_dataset(demo, name)
        return None if obj is None else obj[()]

    def _obs_members(self, demo: str, group_name: str) -> dict[str, h5py.Dataset]:
        """The datasets of a demo's obs (or next_obs) group; a member that is not an array is refused."""
        cached = self._members.get((demo, group_name))
        if cached is not None:
            return cached
        group = self._obs_group(demo) if group_name == "obs" else member(self._demo(demo), group_name, demo)
        if not isinstance(group, h5py.Group):
            raise DemoFileError(f"{demo}/{group_name} is not a group")
        found = {}
        for key in member_names(group, f"{demo}/{group_name}"):
            obj = member(group, key, f"{demo}/{group_name}")
            _time_steps(obj, f"{demo}/{group_name}/{key}")
            found[key] = obj
        self._members[(demo, group_name)] = found
        return found

    def info(self, demo: str) -> DemoInfo:
        """Shapes, dtypes and flags of one demo, without reading its arrays."""
        cached = self._infos.get(demo)
        if cached is not None:
            return cached
        group = self._demo(demo)
        actions = self._actions(demo)
        obs = {key: _array_info(obj, f"{demo}/obs/{key}") for key, obj in self._obs_members(demo, "obs").items()}
        present = set(member_names(group, demo))
        attrs = set(group.attrs.keys())
        raw_num_samples = group.attrs.get("num_samples")
        info = DemoInfo(
            name=demo,
            length=int(actions.shape[0]),
            num_samples=None
            if raw_num_samples is None
            else _as_int(raw_num_samples, f"{demo} attr num_samples"),
            obs=obs,
            action=_array_info(actions, f"{demo}/actions"),
            has_states="states" in present,
            has_rewards="rewards" in present,
            has_dones="dones" in present,
            has_next_obs="next_obs" in present,
            has_model_file="model_file" in attrs,
        )
        self._infos[demo] = info
        return info

    def infos(self) -> list[DemoInfo]:
        """info() of every demo, in numeric order."""
        return [self.info(name) for name in self._names]

    def obs_keys(self) -> dict[str, ArrayInfo]:
        """Observation keys of the first demo (robomimic files use the same keys in every demo)."""
        if not self._names:
            raise DemoFileError("the file has no demo_* groups under 'data'")
        return dict(self.info(self._names[0]).obs)

    def length(self, demo: str) -> int:
        """Number of time steps T (the number of actions)."""
        return int(self._actions(demo).shape[0])

    def _obs_dataset(self, demo: str, key: str) -> h5py.Dataset:
        group = self._obs_group(demo)
        obj = member(group, key, f"{demo}/obs")
        if obj is None:
            known = ", ".join(member_names(group, f"{demo}/obs")) or "none"
            raise DemoFileError(f"unknown obs key {key!r} in {demo}; its obs keys are: {known}")
        if not isinstance(obj, h5py.Dataset):
            raise DemoFileError(f"{demo}/obs/{key} is not a dataset")
        return obj

    def _array(self, demo: str, key: str) -> h5py.Dataset:
        """One per-step array by its trajectory key: actions, states, rewards, dones or obs/<key>."""
        if key.startswith("obs/"):
            return self._obs_dataset(demo, key[len("obs/"):])
        if key == "actions":
            return self._actions(demo)
        obj = self._optional_dataset(demo, key) if key in _OPTIONAL_ARRAYS else None
        if obj is None:
            raise DemoFileError(f"{demo} has no array {key!r}")
        return obj

    def shape(self, demo: str, key: str) -> tuple[int, ...]:
        """The stored shape of one per-step array (trajectory key), read from metadata only."""
        return tuple(int(n) for n in self._array(demo, key).shape)

    def window(self, demo: str, key: str, start: int = 0, stop: int | None = None, stride: int = 1) -> np.ndarray:
        """Steps start, start + stride, ... before stop of one per-step array; only those steps are read."""
        if start < 0 or (stop is not None and stop < 0) or stride < 1:
            raise ValueError(f"bad window start={start} stop={stop} stride={stride}")
        return self._array(demo, key)[start:stop:stride]

    def obs(self, demo: str, key: str) -> np.ndarray:
        """One observation array, read now."""
        return self._obs_dataset(demo, key)[()]

    def obs_at(self, demo: str, key: str, step: int) -> np.ndarray:
        """One time step of an observation (one image frame), without reading the rest of the array."""
        dataset = self._obs_dataset(demo, key)
        if not 0 <= step < dataset.shape[0]:
            raise DemoFileError(f"{demo} has no step {step} of obs/{key}; it has steps 0 to {dataset.shape[0] - 1}")
        return dataset[step]

    def obs_dict(self, demo: str, keys: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """Several observation arrays (all keys when keys is None)."""
        if isinstance(keys, str):
            raise TypeError("keys must be a sequence of obs keys, not a single string")
        wanted = member_names(self._obs_group(demo), f"{demo}/obs") if keys is None else list(keys)
        return {key: self.obs(demo, key) for key in wanted}

    def actions(self, demo: str) -> np.ndarray:
        return self._actions(demo)[()]

    def states(self, demo: str) -> np.ndarray | None:
        return self._optional(demo, "states")

    def rewards(self, demo: str) -> np.ndarray | None:
        return self._optional(demo, "rewards")

    def dones(self, demo: str) -> np.ndarray | None:
        return self._optional(demo, "dones")

    def model_file(self, demo: str) -> str | None:
        """The MuJoCo XML the demo was recorded with, when stored."""
        raw = self._demo(demo).attrs.get("model_file")
        return None if raw is None else _to_str(raw, f"{demo} attr model_file")

    def demo_attrs(self, demo: str) -> dict[str, Any]:
        """All attributes of a demo group, bytes decoded to str and numpy scalars made plain."""
        attrs = self._demo(demo).attrs
        return {name: _plain(attrs[name]) for name in list(attrs.keys())}


# --------------------------------------------------------------------------- validation


def _check_demo(f: DemoFile, demo: str, limits: FileLimits) -> DemoInfo:
    """Structural checks of one demo: required members, one entry per time step everywhere."""
    info = f.info(demo)
    steps = info.length
    if steps == 0:
        raise DemoFileError(f"{demo} has no time steps (actions has length 0)")
    if steps > limits.max_steps:
        raise DemoFileError(f"{demo} has {steps} time steps, more than the limit of {limits.max_steps}")
    if not info.obs:
        raise DemoFileError(f"{demo} has an empty 'obs' group")

    per_step: list[tuple[str, h5py.Dataset]] = [(f"obs/{k}", obj) for k, obj in f._obs_members(demo, "obs").items()]
    if info.has_next_obs:
        per_step += [(f"next_obs/{k}", obj) for k, obj in f._obs_members(demo, "next_obs").items()]
    per_step += [(name, obj) for name in _OPTIONAL_ARRAYS
                 if (obj := f._optional_dataset(demo, name)) is not None]

    for where, obj in per_step:
        length = _time_steps(obj, f"{demo}/{where}")
        if length != steps:
            raise DemoFileError(f"{demo}: {where} has {length} steps but actions has {steps}")
    if info.num_samples is not None and info.num_samples != steps:
        raise DemoFileError(
            f"{demo}: attr num_samples is {info.num_samples} but actions has {steps} steps"
        )
    f.model_file(demo)  # decodes, raising on bytes that are not UTF-8
    return info


def _validate_open(f: DemoFile, limits: FileLimits) -> list[DemoInfo]:
    scan_file(f._h5, limits)  # links, foreign storage, types and declared sizes, before anything is read
    names = f.demo_names
    if not names:
        raise DemoFileError("no demo_* groups under 'data'")
    if len(names) > limits.max_demos:
        raise DemoFileError(f"the file has {len(names)} demos, more than the limit of {limits.max_demos} "
                            "(DISCERN_MAX_DEMOS)")
    _ = f.env_args  # parses, raising on bad JSON
    _ = f.total  # must be an integer when present
    infos = [_check_demo(f, name, limits) for name in names]
    for key, obj in f._mask_datasets().items():  # sizes first: a mask may declare millions of names
        if obj.shape[0] > limits.max_demos:
            raise DemoFileError(f"mask {key!r} lists {obj.shape[0]} names, more than the {limits.max_demos} demos "
                                "a file may have (DISCERN_MAX_DEMOS)")
    known = set(names)
    for key, members in f.masks.items():
        unknown = [m for m in members if m not in known]
        if unknown:
            raise DemoFileError(f"mask {key!r} names demos not in the file: {abbreviated(unknown)}")
    return infos


def validate(path: str | os.PathLike[str], limits: FileLimits | None = None) -> list[DemoInfo]:
    """Check a file is a usable robomimic demo file and describe its demos.

    Reads only metadata, attributes and masks, never demo arrays, so it is cheap on uploads of many GB.
    Refuses what robomimic data never needs and what would let a read leave the file or cost more than
    `limits` (`worker.hdf5_guard`). Raises DemoFileError naming the first problem found.
    """
    try:
        with DemoFile(path) as f:
            return _validate_open(f, limits or FileLimits())
    except (OSError, RuntimeError, KeyError) as exc:  # corrupt objects past a valid superblock
        raise DemoFileError(f"{str(path)!r} cannot be read as HDF5: {exc}") from exc


# --------------------------------------------------------------------------- writing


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
