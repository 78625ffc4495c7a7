"""Reading robomimic files: the lazy `DemoFile` reader, whose every read is bounded to what was asked.

Opening reads only the root; arrays, attributes and masks are read when asked and reached through hard links only
(`worker.hdf5_guard.member`). Whether a whole file is usable is `validation`'s question, asked through this reader.
"""

from __future__ import annotations

import json
import os
from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from types import TracebackType
from typing import Any, Generic, Self, TypeVar

import h5py
import numpy as np

from worker.demofile.common import _DEMO_NAME, _DEMO_PREFIX, MAX_DEMO_NAME, _to_str, abbreviated, demo_sort_key
from worker.hdf5_guard import DemoFileError, member, member_names

K = TypeVar("K")
V = TypeVar("V")

# Optional per-demo arrays that, when present, must have one entry per time step.
_OPTIONAL_ARRAYS = ("states", "rewards", "dones")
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


def _refuse_constant(name: str) -> Any:
    raise DemoFileError(f"data attr env_args holds {name}, which JSON (and the database) cannot store")


OPEN_DEMOS = 64  # demos whose HDF5 groups and obs datasets a DemoFile keeps open for the next read


class _Recent(Generic[K, V]):
    """A mapping that keeps only its `size` most recently used entries."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._items: OrderedDict[K, V] = OrderedDict()

    def get(self, key: K) -> V | None:
        value = self._items.get(key)
        if value is not None:
            self._items.move_to_end(key)
        return value

    def put(self, key: K, value: V) -> None:
        self._items[key] = value
        self._items.move_to_end(key)
        while len(self._items) > self.size:
            self._items.popitem(last=False)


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
        # Lookups through `member`, kept for the demos used last only: every open HDF5 object pins its metadata,
        # and keeping all of them made validating a 10,000-demo file grow the server by 1.2 GB.
        self._groups: _Recent[str, h5py.Group] = _Recent(OPEN_DEMOS)
        self._members: _Recent[tuple[str, str], dict[str, h5py.Dataset]] = _Recent(2 * OPEN_DEMOS)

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
        self._groups.put(demo, group)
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
        self._members.put((demo, group_name), found)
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
