"""Hostile robomimic files, each made by code: a valid one-demo file with one thing an attacker changed.

Each maker takes the path to write and a `secret` file on the server that the file tries to reach (a stand-in
for /etc/passwd, the database or another dataset's blob). `HOSTILE` maps a case name to its maker and the
phrases the 422 must name.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
from h5py import h5g

STEPS = 10
Maker = Callable[[Path, Path], None]


def _valid(path: Path, name: str = "demo_0", env_args: str | None = None) -> h5py.File:
    """An open, valid file with one demo, for a maker to spoil before closing."""
    f = h5py.File(path, "w")
    data = f.create_group("data")
    data.attrs["env_args"] = env_args if env_args is not None else json.dumps({"env_name": "Lift", "type": 1})
    demo = data.create_group(name)
    demo.create_dataset("actions", data=np.zeros((STEPS, 7)))
    demo.create_dataset("obs/robot0_eef_pos", data=np.zeros((STEPS, 3)))
    return f


def _obs(f: h5py.File) -> h5py.Group:
    return f["data/demo_0/obs"]


def external_storage(path: Path, secret: Path) -> None:
    """obs whose raw bytes are stored in another file on the server."""
    with _valid(path) as f:
        _obs(f).create_dataset("leak", shape=(STEPS,), dtype="u1", external=[(str(secret), 0, STEPS)])


def external_link(path: Path, secret: Path) -> None:
    with _valid(path) as f:
        _obs(f)["leak"] = h5py.ExternalLink(str(secret), "/data/demo_0/obs/robot0_eef_pos")


def external_link_missing_file(path: Path, secret: Path) -> None:
    with _valid(path) as f:
        _obs(f)["leak"] = h5py.ExternalLink(str(secret.parent / "no-such-file.hdf5"), "/x")


def external_link_not_hdf5(path: Path, secret: Path) -> None:
    with _valid(path) as f:
        _obs(f)["leak"] = h5py.ExternalLink("/etc/hostname", "/x")


def external_link_as_data(path: Path, secret: Path) -> None:
    """The whole data group is a link into another (valid) file."""
    with h5py.File(path, "w") as f:
        f["data"] = h5py.ExternalLink(str(secret), "/data")


def virtual_dataset(path: Path, secret: Path) -> None:
    with _valid(path) as f:
        layout = h5py.VirtualLayout(shape=(STEPS, 3), dtype="f8")
        layout[:] = h5py.VirtualSource(str(secret), "data/demo_0/obs/robot0_eef_pos", shape=(STEPS, 3))
        _obs(f).create_virtual_dataset("leak", layout)


def dangling_soft_link(path: Path, secret: Path) -> None:
    with _valid(path) as f:
        _obs(f)["ghost"] = h5py.SoftLink("/nowhere")


def soft_link_to_own_demo(path: Path, secret: Path) -> None:
    with _valid(path) as f:
        _obs(f)["loop"] = h5py.SoftLink("/data/demo_0")


def hard_link_to_own_demo(path: Path, secret: Path) -> None:
    with _valid(path) as f:
        _obs(f)["loop"] = f["data/demo_0"]


def obs_subgroup(path: Path, secret: Path) -> None:
    with _valid(path) as f:
        _obs(f).create_group("nested").create_dataset("x", data=np.zeros((STEPS, 2)))


def scalar_obs(path: Path, secret: Path) -> None:
    with _valid(path) as f:
        _obs(f).create_dataset("scalar", data=1.0)


def null_obs(path: Path, secret: Path) -> None:
    with _valid(path) as f:
        _obs(f).create_dataset("empty", data=h5py.Empty("f"))


def integer_mask(path: Path, secret: Path) -> None:
    with _valid(path) as f:
        f.create_dataset("mask/train", data=np.arange(3))


def two_dimensional_mask(path: Path, secret: Path) -> None:
    with _valid(path) as f:
        f.create_dataset("mask/train", data=np.array([[b"demo_0"]]))


def group_mask(path: Path, secret: Path) -> None:
    with _valid(path) as f:
        f.create_group("mask/train")


def huge_mask(path: Path, secret: Path) -> None:
    """30 million names declared, none stored: reading it would cost seconds and gigabytes."""
    with _valid(path) as f:
        f.create_dataset("mask/train", shape=(30_000_000,), dtype="S8")


def mask_not_utf8(path: Path, secret: Path) -> None:
    with _valid(path) as f:
        f.create_dataset("mask/train", data=np.array([b"demo_\xff"]))


def _typed_obs(dtype_data: Callable[[], np.ndarray]) -> Maker:
    def make(path: Path, secret: Path) -> None:
        with _valid(path) as f:
            _obs(f).create_dataset("odd", data=dtype_data())
    return make


def reference_obs(path: Path, secret: Path) -> None:
    with _valid(path) as f:
        refs = _obs(f).create_dataset("odd", shape=(STEPS,), dtype=h5py.ref_dtype)
        refs[0] = f["data"].ref


def string_actions(path: Path, secret: Path) -> None:
    with _valid(path) as f:
        del f["data/demo_0/actions"]
        f["data/demo_0"].create_dataset("actions", data=np.array([b"up"] * STEPS))


def named_datatype(path: Path, secret: Path) -> None:
    with _valid(path) as f:
        f["data/demo_0/kind"] = np.dtype("f8")


def _renamed_demo(name: str) -> Maker:
    def make(path: Path, secret: Path) -> None:
        with _valid(path, name=name):
            pass
    return make


def same_number_twice(path: Path, secret: Path) -> None:
    with _valid(path) as f:
        f.copy(f["data/demo_0"], f["data"], name="demo_00")


def not_utf8_name(path: Path, secret: Path) -> None:
    with _valid(path) as f:
        h5g.create(_obs(f).id, b"eef_\xff\xfe")


def long_filter_key(path: Path, secret: Path) -> None:
    with _valid(path) as f:
        f.create_dataset("mask/" + "k" * 300, data=np.array([b"demo_0"]))


def control_character_key(path: Path, secret: Path) -> None:
    with _valid(path) as f:
        f.create_dataset("mask/bad\nkey", data=np.array([b"demo_0"]))


def too_many_steps(path: Path, secret: Path) -> None:
    """A length past the SQL INTEGER column, declared with zero-width arrays so the file stays tiny."""
    steps = 2**31 + 5
    with h5py.File(path, "w") as f:
        demo = f.create_group("data/demo_0")
        demo.create_dataset("actions", shape=(steps, 0), dtype="f4")
        demo.create_dataset("obs/robot0_eef_pos", shape=(steps, 0), dtype="f4")


def huge_declared_states(path: Path, secret: Path) -> None:
    """States declaring 2**40 bytes, no byte of them stored."""
    with _valid(path) as f:
        f["data/demo_0"].create_dataset("states", shape=(STEPS, 2**36 // STEPS * 2), dtype="f8",
                                        chunks=(1, 1024), compression="gzip")


def huge_chunk(path: Path, secret: Path) -> None:
    with _valid(path) as f:
        _obs(f).create_dataset("image", shape=(STEPS, 4096, 4096, 3), dtype="u1", chunks=(2, 4096, 4096, 3),
                               compression="gzip")


def nan_env_args(path: Path, secret: Path) -> None:
    with _valid(path, env_args='{"env_name": "Lift", "env_kwargs": {"gain": NaN}}'):
        pass


def deep_env_args(path: Path, secret: Path) -> None:
    with _valid(path, env_args="[" * 100_000 + "]" * 100_000):
        pass


HOSTILE: dict[str, tuple[Maker, list[str]]] = {
    "external-storage": (external_storage, ["data/demo_0/obs/leak", "external file"]),
    "external-link": (external_link, ["data/demo_0/obs/leak", "external link"]),
    "external-link-missing-file": (external_link_missing_file, ["data/demo_0/obs/leak", "external link"]),
    "external-link-not-hdf5": (external_link_not_hdf5, ["data/demo_0/obs/leak", "external link"]),
    "external-link-as-data": (external_link_as_data, ["data", "external link"]),
    "virtual-dataset": (virtual_dataset, ["data/demo_0/obs/leak", "virtual dataset"]),
    "dangling-soft-link": (dangling_soft_link, ["data/demo_0/obs/ghost", "soft link"]),
    "soft-link-to-own-demo": (soft_link_to_own_demo, ["data/demo_0/obs/loop", "soft link"]),
    "hard-link-to-own-demo": (hard_link_to_own_demo, ["demo_0/obs/loop", "not a dataset"]),
    "obs-subgroup": (obs_subgroup, ["demo_0/obs/nested", "not a dataset"]),
    "scalar-obs": (scalar_obs, ["demo_0/obs/scalar", "scalar"]),
    "null-obs": (null_obs, ["data/demo_0/obs/empty", "null dataset"]),
    "integer-mask": (integer_mask, ["mask/train", "must hold strings"]),
    "2d-mask": (two_dimensional_mask, ["mask/train", "1-d"]),
    "group-mask": (group_mask, ["mask/train", "not a dataset"]),
    "huge-mask": (huge_mask, ["'train'", "30000000 names", "DISCERN_MAX_DEMOS"]),
    "mask-not-utf8": (mask_not_utf8, ["mask/train", "not valid UTF-8"]),
    "string-obs": (_typed_obs(lambda: np.array([b"x"] * STEPS)), ["data/demo_0/obs/odd", "strings", "numbers"]),
    "vlen-string-obs": (_typed_obs(lambda: np.array(["x"] * STEPS, dtype=h5py.string_dtype())),
                        ["data/demo_0/obs/odd", "strings"]),
    "vlen-sequence-obs": (_typed_obs(lambda: np.array([np.zeros(i + 1) for i in range(STEPS)],
                                                      dtype=h5py.vlen_dtype("f8"))),
                          ["data/demo_0/obs/odd", "variable-length"]),
    "complex-obs": (_typed_obs(lambda: np.zeros(STEPS, dtype=complex)), ["data/demo_0/obs/odd", "complex"]),
    "compound-obs": (_typed_obs(lambda: np.zeros(STEPS, dtype=[("a", "f8"), ("b", "i4")])),
                     ["data/demo_0/obs/odd", "compound"]),
    "opaque-obs": (_typed_obs(lambda: np.zeros(STEPS, dtype="V4")), ["data/demo_0/obs/odd", "opaque"]),
    "reference-obs": (reference_obs, ["data/demo_0/obs/odd", "references"]),
    "string-actions": (string_actions, ["data/demo_0/actions", "strings"]),
    "named-datatype": (named_datatype, ["data/demo_0/kind", "named datatype"]),
    "demo-name-too-long": (_renamed_demo("demo_" + "1" * 70), ["badly named demo group", "64 characters"]),
    "demo-number-past-int64": (_renamed_demo("demo_" + "9" * 30), ["demo_999", "larger than"]),
    "leading-zero-demo-name": (same_number_twice, ["'demo_00'", "leading zeros"]),
    "non-ascii-digit-demo-name": (_renamed_demo("demo_\u0663"), ["badly named demo group"]),
    "not-utf8-name": (not_utf8_name, ["not valid UTF-8"]),
    "filter-key-too-long": (long_filter_key, ["300 characters", "255"]),
    "control-character-key": (control_character_key, ["control character"]),
    "too-many-steps": (too_many_steps, ["demo_0", "2147483653 time steps", "limit"]),
    "huge-declared-states": (huge_declared_states, ["data/demo_0/states", "DISCERN_MAX_ARRAY_BYTES"]),
    "huge-chunk": (huge_chunk, ["data/demo_0/obs/image", "DISCERN_MAX_CHUNK_BYTES"]),
    "nan-env-args": (nan_env_args, ["env_args", "NaN"]),
    "deeply-nested-env-args": (deep_env_args, ["env_args", "nested too deeply"]),
}

FREEZERS = ["integer-mask", "2d-mask", "group-mask", "dangling-soft-link", "hard-link-to-own-demo",
            "external-link-missing-file", "external-link-not-hdf5", "obs-subgroup", "scalar-obs"]
"""The nine files that froze the API before (an exception inside a suspended h5py iteration)."""


def compression_bomb(path: Path, mebibytes: int, *, key: str = "robot0_eef_pos") -> Path:
    """A valid one-demo file whose obs `key` holds `mebibytes` MiB of gzip-compressed zeros (a few kB a MiB)."""
    width = 1024  # float64 values a step: 8 KiB
    steps = mebibytes * 128
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps({"env_name": "Lift"})
        demo = data.create_group("demo_0")
        demo.create_dataset("actions", shape=(steps, 7), dtype="f8", chunks=(min(steps, 4096), 7),
                               compression="gzip")
        bomb = demo.create_dataset(f"obs/{key}", shape=(steps, width), dtype="f8", chunks=(128, width),
                                   compression="gzip")
        zeros = np.zeros((min(steps, 8192), width))
        for start in range(0, steps, len(zeros)):
            bomb[start:start + len(zeros)] = zeros[: steps - start]
    return path
