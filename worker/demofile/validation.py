"""Validation: whether a file is a usable robomimic demo file, checked before the server accepts an upload.

`validate` first runs `worker.hdf5_guard.scan_file`, which refuses what a hostile upload could use (links, storage
in other files, virtual datasets, exotic types, declared sizes past `FileLimits`), then checks the robomimic layout
demo by demo through the reader, never reading demo arrays. Nothing here writes.
"""

from __future__ import annotations

import os

import h5py

from worker.demofile.common import abbreviated
from worker.demofile.reading import _OPTIONAL_ARRAYS, DemoFile, DemoInfo, _time_steps
from worker.hdf5_guard import DemoFileError, FileLimits, scan_file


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
