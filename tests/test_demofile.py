"""Tests for worker.demofile: reading real-world robomimic quirks, validation errors, writing."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from worker.demofile import (
    ArrayInfo,
    DemoFile,
    DemoFileError,
    DemoWriter,
    Verdict,
    abbreviated,
    add_masks,
    demo_sort_key,
    validate,
    write_export,
    write_subset,
)
from worker.demofile import writing as demofile_writing

ENV_ARGS = {"env_name": "Lift", "type": 1, "env_kwargs": {"robots": ["Panda"], "control_freq": 20}}
MODEL_XML = "<mujoco model='lift'><worldbody/></mujoco>"
MH_KEYS = [
    "better", "okay", "worse",
    "better_operator_1", "better_operator_2", "okay_operator_1", "okay_operator_2",
    "worse_operator_1", "worse_operator_2",
    "train", "valid", "better_train", "better_valid",
]  # fmt: skip


def _arrays(steps: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "eef_pos": rng.normal(size=(steps, 3)),
        "image": rng.integers(0, 255, size=(steps, 4, 4, 3), dtype=np.uint8),
        "actions": rng.normal(size=(steps, 7)).astype(np.float32),
        "states": rng.normal(size=(steps, 9)),
        "rewards": rng.random(steps),
        "dones": (np.arange(steps) == steps - 1).astype(np.int64),
    }


def _write_raw_demo(data: h5py.Group, name: str, steps: int, seed: int, *, full: bool) -> dict:
    """A demo written directly with h5py; full=True adds every optional member."""
    arr = _arrays(steps, seed)
    g = data.create_group(name)
    g.create_dataset("actions", data=arr["actions"], compression="gzip", chunks=(2, 7))
    g.create_dataset("obs/eef_pos", data=arr["eef_pos"])
    g.create_dataset("obs/image", data=arr["image"], compression="gzip", chunks=(1, 4, 4, 3))
    if full:
        g.create_dataset("next_obs/eef_pos", data=arr["eef_pos"] + 1)
        g.create_dataset("next_obs/image", data=arr["image"])
        g.create_dataset("states", data=arr["states"])
        g.create_dataset("rewards", data=arr["rewards"])
        g.create_dataset("dones", data=arr["dones"])
        g.attrs["model_file"] = MODEL_XML
    return arr


@pytest.fixture
def quirky(tmp_path: Path) -> tuple[Path, dict[str, dict]]:
    """Every real-file quirk at once: demos out of order and non-contiguous, env_args as bytes,
    no total, numpy-int / missing num_samples, masks as fixed-length, vlen str and vlen bytes."""
    path = tmp_path / "quirky.hdf5"
    arrays = {}
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = np.bytes_(json.dumps(ENV_ARGS).encode())
        arrays["demo_10"] = _write_raw_demo(data, "demo_10", 4, 10, full=False)
        arrays["demo_2"] = _write_raw_demo(data, "demo_2", 6, 2, full=True)
        arrays["demo_0"] = _write_raw_demo(data, "demo_0", 5, 0, full=True)
        data["demo_2"].attrs["num_samples"] = np.int64(6)
        data["demo_2"].attrs["operator"] = np.bytes_(b"operator_1")
        data["demo_0"].attrs["num_samples"] = 5
        # Not demos: ignored.
        data.create_dataset("stats", data=np.zeros(3))
        data.create_group("extra")
        mask = f.create_group("mask")
        for key in MH_KEYS:
            mask.create_dataset(key, data=np.array([], dtype="S1"))
        del mask["better"], mask["okay_operator_1"], mask["train"]
        mask.create_dataset("better", data=np.array([b"demo_10", b"demo_2"], dtype="S7"))
        mask.create_dataset(
            "okay_operator_1", data=["demo_0", "demo_10"], dtype=h5py.string_dtype("utf-8")
        )
        mask.create_dataset(
            "train", data=[b"demo_2", b"demo_0", b"demo_10"], dtype=h5py.string_dtype("ascii")
        )
    return path, arrays


# --------------------------------------------------------------------------- reader


def test_demo_sort_key_is_numeric():
    assert sorted(["demo_10", "demo_2", "demo_1"], key=demo_sort_key) == ["demo_1", "demo_2", "demo_10"]
    for bad in ("demo_x", "demo_", "demo_1a", "demo-1"):
        with pytest.raises(DemoFileError, match="badly named"):
            demo_sort_key(bad)


def test_reader_handles_real_file_quirks(quirky):
    path, arrays = quirky
    with DemoFile(path) as f:
        assert f.demo_names == ["demo_0", "demo_2", "demo_10"]
        assert f.env_args == ENV_ARGS
        assert f.total is None
        assert set(f.masks) == set(MH_KEYS)
        assert f.masks["better"] == ["demo_10", "demo_2"]
        assert f.masks["okay_operator_1"] == ["demo_0", "demo_10"]
        assert f.masks["train"] == ["demo_2", "demo_0", "demo_10"]
        assert f.masks["worse_operator_2"] == []
        assert all(isinstance(n, str) for names in f.masks.values() for n in names)
        assert f.mask("better") == ["demo_10", "demo_2"]

        full = f.info("demo_2")
        assert full.name == "demo_2"
        assert full.length == 6
        assert full.num_samples == 6 and type(full.num_samples) is int
        assert full.obs == {"eef_pos": ArrayInfo((3,), "float64"), "image": ArrayInfo((4, 4, 3), "uint8")}
        assert full.action == ArrayInfo((7,), "float32")
        assert (full.has_states, full.has_rewards, full.has_dones) == (True, True, True)
        assert full.has_next_obs and full.has_model_file

        bare = f.info("demo_10")
        assert (bare.length, bare.num_samples) == (4, None)
        assert not (bare.has_states or bare.has_rewards or bare.has_dones)
        assert not (bare.has_next_obs or bare.has_model_file)
        assert [i.name for i in f.infos()] == ["demo_0", "demo_2", "demo_10"]
        assert f.obs_keys() == full.obs

        for name, arr in arrays.items():
            assert f.length(name) == len(arr["actions"])
            np.testing.assert_array_equal(f.actions(name), arr["actions"])
            np.testing.assert_array_equal(f.obs(name, "image"), arr["image"])
            got = f.obs_dict(name)
            assert list(got) == ["eef_pos", "image"]
            np.testing.assert_array_equal(got["eef_pos"], arr["eef_pos"])
        assert list(f.obs_dict("demo_0", ["image"])) == ["image"]
        np.testing.assert_array_equal(f.states("demo_2"), arrays["demo_2"]["states"])
        np.testing.assert_array_equal(f.rewards("demo_2"), arrays["demo_2"]["rewards"])
        np.testing.assert_array_equal(f.dones("demo_2"), arrays["demo_2"]["dones"])
        assert f.states("demo_10") is None and f.rewards("demo_10") is None and f.dones("demo_10") is None
        assert f.model_file("demo_2") == MODEL_XML and f.model_file("demo_10") is None
        assert f.demo_attrs("demo_2") == {"num_samples": 6, "operator": "operator_1", "model_file": MODEL_XML}
        assert validate(path) == f.infos()


def test_reader_env_args_as_str_or_missing_and_total(tmp_path):
    for env_args, expected in ((json.dumps(ENV_ARGS), ENV_ARGS), (None, None)):
        path = tmp_path / "f.hdf5"
        with h5py.File(path, "w") as f:
            data = f.create_group("data")
            if env_args is not None:
                data.attrs["env_args"] = env_args
            data.attrs["total"] = np.int64(5)
            _write_raw_demo(data, "demo_0", 5, 0, full=False)
        with DemoFile.open(path) as f:
            assert f.env_args == expected
            assert f.total == 5 and type(f.total) is int
            assert f.masks == {}


def test_reader_errors_name_demo_key_and_filter_key(quirky):
    path, _ = quirky
    with DemoFile(path) as f:
        with pytest.raises(DemoFileError, match="unknown demo 'demo_7'"):
            f.info("demo_7")
        with pytest.raises(DemoFileError, match="demo_7"):
            f.actions("demo_7")
        with pytest.raises(DemoFileError, match="unknown obs key 'depth' in demo_2.*eef_pos, image"):
            f.obs("demo_2", "depth")
        with pytest.raises(DemoFileError, match="'nope'.*known filter keys: .*better_operator_1"):
            f.mask("nope")


def test_validate_never_reads_demo_arrays(quirky, monkeypatch):
    path, _ = quirky
    original = h5py.Dataset.__getitem__

    def guarded(self, args, *rest, **kw):
        assert not self.name.startswith("/data/"), f"validate read {self.name}"
        return original(self, args, *rest, **kw)

    monkeypatch.setattr(h5py.Dataset, "__getitem__", guarded)
    assert [i.name for i in validate(path)] == ["demo_0", "demo_2", "demo_10"]
    with DemoFile(path) as f, pytest.raises(AssertionError, match="read /data/demo_0/actions"):
        f.actions("demo_0")  # the guard itself works


# --------------------------------------------------------------------------- validation errors


def _valid_file(path: Path, *, demos: int = 2, steps: int = 5) -> Path:
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        data.attrs["env_args"] = json.dumps(ENV_ARGS)
        for i in range(demos):
            _write_raw_demo(data, f"demo_{i}", steps, i, full=True)
            data[f"demo_{i}"].attrs["num_samples"] = steps
        data.attrs["total"] = demos * steps
        f.create_dataset("mask/better", data=np.array([b"demo_0"], dtype="S6"))
    return path


def _broken(tmp_path: Path, change) -> Path:
    path = _valid_file(tmp_path / "broken.hdf5")
    with h5py.File(path, "a") as f:
        change(f)
    return path


def test_valid_file_passes(tmp_path):
    infos = validate(_valid_file(tmp_path / "ok.hdf5"))
    assert [(i.name, i.length) for i in infos] == [("demo_0", 5), ("demo_1", 5)]


def test_validate_missing_file(tmp_path):
    with pytest.raises(DemoFileError, match="does not exist"):
        validate(tmp_path / "absent.hdf5")


def test_validate_text_file(tmp_path):
    path = tmp_path / "notes.hdf5"
    path.write_text("demo_0,demo_1\n")
    with pytest.raises(DemoFileError, match="not an HDF5 file"):
        validate(path)


def test_validate_empty_file(tmp_path):
    path = tmp_path / "empty.hdf5"
    path.touch()
    with pytest.raises(DemoFileError, match="not an HDF5 file"):
        validate(path)


def test_validate_truncated_file(tmp_path):
    good = _valid_file(tmp_path / "good.hdf5").read_bytes()
    path = tmp_path / "truncated.hdf5"
    path.write_bytes(good[: len(good) // 2])
    with pytest.raises(DemoFileError, match="cannot be read as HDF5"):
        validate(path)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda f: f.move("data", "other"), "no 'data' group"),
        (lambda f: [f["data"].pop(k) for k in ("demo_0", "demo_1")], "no demo_\\* groups"),
        (lambda f: f["data"].move("demo_1", "demo_x"), "badly named demo group 'demo_x'"),
        (lambda f: f["data"].create_dataset("demo_7", data=[1]), "data/demo_7 is not a group"),
        (lambda f: f["data/demo_1"].pop("obs"), "demo_1 has no 'obs' group"),
        (
            lambda f: [f["data/demo_1/obs"].pop(k) for k in ("eef_pos", "image")],
            "demo_1 has an empty 'obs' group",
        ),
        (lambda f: f["data/demo_1"].pop("actions"), "demo_1 has no 'actions' dataset"),
        (
            lambda f: f["data/demo_1"].attrs.modify("num_samples", 7),
            "demo_1: attr num_samples is 7 but actions has 5 steps",
        ),
        (lambda f: f["data"].attrs.modify("env_args", "{not json"), "env_args is not valid JSON"),
        (lambda f: f["data"].attrs.modify("env_args", "[1, 2]"), "env_args must be a JSON object"),
        (
            lambda f: f.create_dataset("mask/okay", data=np.array([b"demo_1", b"demo_7"])),
            "mask 'okay' names demos not in the file: demo_7",
        ),
    ],
    ids=[
        "no-data", "no-demos", "bad-name", "demo-not-group", "no-obs", "empty-obs",
        "no-actions", "num-samples", "bad-json", "json-not-object", "mask-unknown-demo",
    ],
)
def test_validate_structural_errors(tmp_path, change, message):
    with pytest.raises(DemoFileError, match=message):
        validate(_broken(tmp_path, change))


@pytest.mark.parametrize("where", ["obs/eef_pos", "next_obs/image", "states", "rewards", "dones"])
def test_validate_length_mismatch_names_array_and_lengths(tmp_path, where):
    def shorten(f):
        full = f"data/demo_1/{where}"
        values = f[full][()]
        del f[full]
        f.create_dataset(full, data=values[:4])

    with pytest.raises(DemoFileError, match=f"demo_1: {where} has 4 steps but actions has 5"):
        validate(_broken(tmp_path, shorten))


# --------------------------------------------------------------------------- DemoWriter


def _write_three(path: Path) -> dict[str, dict]:
    written = {}
    with DemoWriter(path, ENV_ARGS) as w:
        for i, steps in enumerate((5, 3, 4)):
            arr = _arrays(steps, i)
            name = w.add_demo(
                {"eef_pos": arr["eef_pos"], "image": arr["image"]},
                arr["actions"],
                rewards=arr["rewards"],
                dones=arr["dones"],
                states=arr["states"],
                next_obs={"eef_pos": arr["eef_pos"] + 1} if i == 0 else None,
                model_file=MODEL_XML if i == 1 else None,
                attrs={"seed": i, "operator": f"op_{i}"},
            )
            written[name] = arr
        assert w.demo_names == ["demo_0", "demo_1", "demo_2"]
        w.set_mask("better", ["demo_2", "demo_0"])
        w.set_mask("worse", ["demo_1"])
        w.set_mask("okay", [])
        assert not path.exists()  # nothing in place before close
    return written


def test_writer_round_trip(tmp_path):
    path = tmp_path / "sim.hdf5"
    written = _write_three(path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sim.hdf5"]  # temp file gone
    infos = validate(path)
    assert [(i.name, i.length, i.num_samples) for i in infos] == [
        ("demo_0", 5, 5), ("demo_1", 3, 3), ("demo_2", 4, 4),
    ]  # fmt: skip
    with DemoFile(path) as f:
        assert f.env_args == ENV_ARGS
        assert f.total == 12
        assert f.masks == {"better": ["demo_2", "demo_0"], "okay": [], "worse": ["demo_1"]}
        for name, arr in written.items():
            np.testing.assert_array_equal(f.actions(name), arr["actions"])
            assert f.actions(name).dtype == np.float32
            np.testing.assert_array_equal(f.obs(name, "image"), arr["image"])
            np.testing.assert_array_equal(f.obs(name, "eef_pos"), arr["eef_pos"])
            np.testing.assert_array_equal(f.states(name), arr["states"])
            np.testing.assert_array_equal(f.rewards(name), arr["rewards"])
            np.testing.assert_array_equal(f.dones(name), arr["dones"])
        assert f.info("demo_0").has_next_obs and not f.info("demo_1").has_next_obs
        assert f.model_file("demo_1") == MODEL_XML and f.model_file("demo_0") is None
        assert f.demo_attrs("demo_2") == {"seed": 2, "operator": "op_2", "num_samples": 4}
    with h5py.File(path, "r") as h:
        assert h["data/demo_0/obs/image"].compression == "gzip"
        assert h["mask/better"].dtype.kind == "S"  # robomimic's fixed-length byte strings
        assert isinstance(h["data"].attrs["env_args"], str)


def test_writer_uncompressed(tmp_path):
    path = tmp_path / "raw.hdf5"
    with DemoWriter(path, {}, compression=None) as w:
        w.add_demo({"x": np.zeros((2, 1))}, np.zeros((2, 1)))
    with h5py.File(path, "r") as h:
        assert h["data/demo_0/actions"].compression is None


def test_writer_env_args_with_numpy_values(tmp_path):
    path = tmp_path / "np.hdf5"
    with DemoWriter(path, {"env_kwargs": {"gain": np.float32(0.5), "pos": np.array([1, 2])}}) as w:
        w.add_demo({"x": np.zeros((2, 1))}, np.zeros((2, 1)))
    with DemoFile(path) as f:
        assert f.env_args == {"env_kwargs": {"gain": 0.5, "pos": [1, 2]}}


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"obs": {"x": np.zeros((4, 2))}}, "demo_1: obs/x has 4 steps but actions has 3"),
        ({"rewards": np.zeros(2)}, "demo_1: rewards has 2 steps but actions has 3"),
        ({"dones": np.zeros(4)}, "demo_1: dones has 4 steps but actions has 3"),
        ({"states": np.zeros((1, 3))}, "demo_1: states has 1 steps but actions has 3"),
        ({"next_obs": {"x": np.zeros((2, 2))}}, "demo_1: next_obs/x has 2 steps"),
        ({"obs": {}}, "demo_1: obs is empty"),
        ({"actions": np.zeros((0, 2))}, "demo_1: actions has length 0"),
        ({"attrs": {"num_samples": 3}}, "num_samples are set by the writer"),
    ],
)
def test_writer_rejects_bad_demo_and_keeps_going(tmp_path, kwargs, message):
    path = tmp_path / "w.hdf5"
    with DemoWriter(path, ENV_ARGS) as w:
        w.add_demo({"x": np.zeros((3, 2))}, np.zeros((3, 2)))
        args = {"obs": {"x": np.zeros((3, 2))}, "actions": np.zeros((3, 2))} | kwargs
        with pytest.raises(DemoFileError, match=message):
            w.add_demo(args.pop("obs"), args.pop("actions"), **args)
        assert w.add_demo({"x": np.ones((2, 2))}, np.ones((2, 2))) == "demo_1"
    assert [i.length for i in validate(path)] == [3, 2]


def test_writer_set_mask_unknown_demo(tmp_path):
    with DemoWriter(tmp_path / "w.hdf5", ENV_ARGS) as w:
        w.add_demo({"x": np.zeros((3, 2))}, np.zeros((3, 2)))
        with pytest.raises(DemoFileError, match="mask 'better' names demos not written yet: demo_1"):
            w.set_mask("better", ["demo_0", "demo_1"])


def test_writer_is_atomic_on_exception(tmp_path):
    path = tmp_path / "sim.hdf5"
    path.write_bytes(b"previous contents")
    with pytest.raises(RuntimeError, match="simulator crashed"), DemoWriter(path, ENV_ARGS) as w:
        w.add_demo({"x": np.zeros((3, 2))}, np.zeros((3, 2)))
        raise RuntimeError("simulator crashed")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sim.hdf5"]
    assert path.read_bytes() == b"previous contents"


def test_writer_refuses_empty_file(tmp_path):
    with pytest.raises(DemoFileError, match="no demos were added"), DemoWriter(tmp_path / "w.hdf5", ENV_ARGS):
        pass
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- write_subset


def _compare_demo(src: DemoFile, old: str, dst: DemoFile, new: str) -> None:
    assert dst.demo_attrs(new) == src.demo_attrs(old)
    np.testing.assert_array_equal(dst.actions(new), src.actions(old))
    for key in src.obs_keys():
        np.testing.assert_array_equal(dst.obs(new, key), src.obs(old, key))
    for getter in (DemoFile.states, DemoFile.rewards, DemoFile.dones):
        a, b = getter(src, old), getter(dst, new)
        assert (a is None) == (b is None)
        if a is not None:
            np.testing.assert_array_equal(a, b)


def _storage(path: Path, demo: str) -> dict[str, tuple]:
    with h5py.File(path, "r") as h:
        g = h["data"][demo]
        return {
            k: (g[k].dtype, g[k].compression, g[k].compression_opts, g[k].chunks)
            for k in ("actions", "obs/image", "obs/eef_pos")
        }


def test_write_subset_keeps_names(quirky, tmp_path):
    src, _ = quirky
    with h5py.File(src, "a") as h:
        h["data"].attrs["note"] = "kept"
    dst = tmp_path / "subset.hdf5"
    mapping = write_subset(src, dst, ["demo_10", "demo_0"], extra_masks={"discern_good": ["demo_0"]})
    assert mapping == {"demo_10": "demo_10", "demo_0": "demo_0"}
    assert [i.name for i in validate(dst)] == ["demo_0", "demo_10"]
    with DemoFile(src) as s, DemoFile(dst) as d:
        for old, new in mapping.items():
            _compare_demo(s, old, d, new)
        assert d.env_args == ENV_ARGS
        assert d.total == 4 + 5
        assert set(d.masks) == set(MH_KEYS) | {"discern_good"}
        assert d.masks["better"] == ["demo_10"]
        assert d.masks["train"] == ["demo_0", "demo_10"]  # source order kept
        assert d.masks["okay_operator_1"] == ["demo_0", "demo_10"]
        assert d.masks["worse"] == []  # empty keys kept
        assert d.masks["discern_good"] == ["demo_0"]
    with h5py.File(dst, "r") as h:
        assert list(h["data"]) == ["demo_0", "demo_10"]  # no extra groups, demo_2 dropped
        assert h["data"].attrs["note"] == "kept"
        assert isinstance(h["data"].attrs["env_args"], bytes)  # stored type kept (fixed-length)
        assert all(h["mask"][k].dtype.kind == "S" for k in h["mask"])
    for demo in ("demo_10", "demo_0"):
        storage = _storage(dst, demo)
        assert storage == _storage(src, demo)
        assert storage["actions"][1:] == ("gzip", 4, (2, 7))


def test_write_subset_renumbers_in_given_order(quirky, tmp_path):
    src, _ = quirky
    dst = tmp_path / "renum.hdf5"
    mapping = write_subset(
        src, dst, ["demo_10", "demo_2"], renumber=True, extra_masks={"picked": ["demo_2"]}
    )
    assert mapping == {"demo_10": "demo_0", "demo_2": "demo_1"}
    with DemoFile(src) as s, DemoFile(dst) as d:
        assert d.demo_names == ["demo_0", "demo_1"]
        for old, new in mapping.items():
            _compare_demo(s, old, d, new)
        assert d.model_file("demo_1") == MODEL_XML
        assert d.total == 4 + 6
        assert d.masks["better"] == ["demo_0", "demo_1"]
        assert d.masks["train"] == ["demo_1", "demo_0"]
        assert d.masks["okay_operator_1"] == ["demo_0"]
        assert d.masks["picked"] == ["demo_1"]
    assert _storage(dst, "demo_0") == _storage(src, "demo_10")
    validate(dst)


@pytest.mark.parametrize(
    ("demos", "extra", "message"),
    [
        (["demo_0", "demo_3"], None, "unknown demo 'demo_3'"),
        (["demo_0", "demo_2", "demo_0"], None, "more than once: demo_0"),
        ([], None, "no demos chosen"),
        (["demo_0"], {"picked": ["demo_2"]}, "'picked' names demos that are not being copied: demo_2"),
        (["demo_0"], {"better": ["demo_0"]}, "extra mask 'better' already exists"),
        (["demo_0"], {"a/b": ["demo_0"]}, "invalid filter key 'a/b'"),
    ],
)
def test_write_subset_rejects_bad_selection_before_writing(quirky, tmp_path, demos, extra, message):
    src, _ = quirky
    dst = tmp_path / "out.hdf5"
    with pytest.raises(DemoFileError, match=message):
        write_subset(src, dst, demos, extra_masks=extra)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["quirky.hdf5"]


def test_write_subset_refuses_to_overwrite_source(quirky):
    src, _ = quirky
    before = src.read_bytes()
    with pytest.raises(DemoFileError, match="is the source file"):
        write_subset(src, src.parent / "." / src.name, ["demo_0"])
    assert src.read_bytes() == before


def test_write_subset_is_atomic(quirky, tmp_path, monkeypatch):
    src, _ = quirky
    dst = tmp_path / "out.hdf5"
    dst.write_bytes(b"old export")

    def failing(*args, **kwargs):
        raise RuntimeError("disk full")

    monkeypatch.setattr(demofile_writing, "_write_masks", failing)  # where write_subset looks it up
    with pytest.raises(RuntimeError, match="disk full"):
        write_subset(src, dst, ["demo_0"])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.hdf5", "quirky.hdf5"]
    assert dst.read_bytes() == b"old export"


def test_add_masks_writes_and_replaces_filter_keys_in_place(quirky, tmp_path):
    src, _ = quirky
    copy = tmp_path / "copy.hdf5"
    copy.write_bytes(src.read_bytes())
    add_masks(copy, {"discern_selected": ["demo_2", "demo_0"], "better": ["demo_0"]})
    with DemoFile(copy) as f:
        assert f.masks["discern_selected"] == ["demo_2", "demo_0"]
        assert f.masks["better"] == ["demo_0"]  # replaced
        assert f.masks["train"] == ["demo_2", "demo_0", "demo_10"]  # others untouched
    before = copy.read_bytes()
    with pytest.raises(DemoFileError, match=r"mask 'x' names demos not in the file: demo_7"):
        add_masks(copy, {"discern_selected": ["demo_0"], "x": ["demo_7"]})
    with pytest.raises(DemoFileError, match="invalid filter key"):
        add_masks(copy, {"a/b": ["demo_0"]})
    assert copy.read_bytes() == before  # nothing written when a key is refused


def test_write_subset_of_a_validated_file_skips_the_checks_not_the_result(quirky, tmp_path):
    src, _ = quirky
    checked, trusted = tmp_path / "checked.hdf5", tmp_path / "trusted.hdf5"
    write_subset(src, checked, ["demo_2", "demo_0"])
    write_subset(src, trusted, ["demo_2", "demo_0"], validated=True)
    with DemoFile(checked) as a, DemoFile(trusted) as b:
        assert (a.demo_names, a.total, a.masks, a.env_args) == (b.demo_names, b.total, b.masks, b.env_args)
    with h5py.File(src, "a") as h:  # break demo_0: the default still checks every chosen demo
        del h["data/demo_0/obs/eef_pos"]
        h["data/demo_0/obs"].create_dataset("eef_pos", data=np.zeros((2, 3)))
    with pytest.raises(DemoFileError, match="demo_0: obs/eef_pos has 2 steps but actions has 5"):
        write_subset(src, tmp_path / "refused.hdf5", ["demo_0"])
    assert not (tmp_path / "refused.hdf5").exists()


# --------------------------------------------------------------------------- write_export

PROVENANCE = {"written_by": "a test", "method": "l2d", "config": {"critic_steps": 20}}


def _verdict_attrs(path: Path) -> dict[str, dict]:
    with h5py.File(path, "r") as h:
        return {name: {k: g.attrs[k] for k in ("discern_rank", "discern_score", "discern_label") if k in g.attrs}
                for name, g in h["data"].items() if name.startswith("demo_")}


def test_write_export_records_each_demos_verdict_and_what_chose_them(quirky, tmp_path):
    src, _ = quirky
    dst = tmp_path / "export.hdf5"
    verdicts = {"demo_10": Verdict(1, 0.75, "good"), "demo_0": Verdict(2, -0.5)}
    write_export(src, dst, ["demo_10", "demo_0"], provenance=PROVENANCE, verdicts=verdicts)
    assert [i.name for i in validate(dst)] == ["demo_0", "demo_10"]  # still a robomimic file, nothing else added
    with h5py.File(dst, "r") as h, h5py.File(src, "r") as original:
        record = json.loads(h.attrs["discern_provenance"])
        assert sorted(h["data/demo_10"]) == sorted(original["data/demo_10"])  # no new members
    assert {k: record[k] for k in PROVENANCE} == PROVENANCE and record["written_at"]
    assert _verdict_attrs(dst) == {"demo_10": {"discern_rank": 1, "discern_score": 0.75, "discern_label": "good"},
                                   "demo_0": {"discern_rank": 2, "discern_score": -0.5}}  # no label: none
    with DemoFile(dst) as f:
        assert f.masks["discern_selected"] == ["demo_10", "demo_0"]
        assert f.demo_attrs("demo_0")["num_samples"] == 5  # robomimic's attributes as they were

    # An export of an export: the verdicts are the new ranking's; a demo it gives none keeps none.
    again = tmp_path / "again.hdf5"
    write_export(dst, again, ["demo_0", "demo_10"], provenance={"method": "sparc"},
                 verdicts={"demo_0": Verdict(1, 3.0)})
    assert _verdict_attrs(again) == {"demo_0": {"discern_rank": 1, "discern_score": 3.0}, "demo_10": {}}


def test_write_export_as_a_mask_copies_the_whole_file(quirky, tmp_path):
    src, _ = quirky
    dst = tmp_path / "mask.hdf5"
    write_export(src, dst, ["demo_2"], provenance=PROVENANCE, verdicts={"demo_2": Verdict(4, 0.1, "okay")},
                 mode="mask")
    with DemoFile(dst) as f, DemoFile(src) as s:
        assert f.demo_names == s.demo_names
        assert f.masks == {**s.masks, "discern_selected": ["demo_2"]}
    assert _verdict_attrs(dst) == {"demo_0": {}, "demo_2": {"discern_rank": 4, "discern_score": 0.1,
                                                             "discern_label": "okay"}, "demo_10": {}}


@pytest.mark.parametrize(("demos", "verdicts", "provenance", "kwargs", "error", "message"), [
    (["demo_0"], {"demo_2": Verdict(1, 1.0)}, PROVENANCE, {}, DemoFileError, "not exported: demo_2"),
    (["demo_0", "demo_0"], {}, PROVENANCE, {}, DemoFileError, "more than once: demo_0"),
    ([], {}, PROVENANCE, {}, DemoFileError, "no demos chosen"),
    (["demo_0"], {}, {"score": float("nan")}, {}, ValueError, "provenance is not plain JSON"),
    (["demo_0"], {}, PROVENANCE, {"mode": "copy"}, ValueError, "mode must be 'subset' or 'mask'"),
    (["demo_7"], {}, PROVENANCE, {"mode": "mask"}, DemoFileError, "unknown demos demo_7"),
    (["demo_7"], {}, PROVENANCE, {}, DemoFileError, "unknown demo 'demo_7'"),
])
def test_write_export_refuses_before_writing(quirky, tmp_path, demos, verdicts, provenance, kwargs, error,
                                             message):
    src, _ = quirky
    dst = tmp_path / "out.hdf5"
    dst.write_bytes(b"old export")
    with pytest.raises(error, match=message):
        write_export(src, dst, demos, provenance=provenance, verdicts=verdicts, **kwargs)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.hdf5", "quirky.hdf5"]  # no temp file left
    assert dst.read_bytes() == b"old export"


def test_write_export_as_a_mask_validates_a_file_not_validated_before(quirky, tmp_path):
    src, _ = quirky
    with h5py.File(src, "a") as h:
        h["data/demo_0"]["link"] = h5py.SoftLink("/data/demo_2")
    with pytest.raises(DemoFileError, match="soft link"):
        write_export(src, tmp_path / "out.hdf5", ["demo_0"], provenance=PROVENANCE, verdicts={}, mode="mask")
    assert not (tmp_path / "out.hdf5").exists()


def test_abbreviated_names_the_first_ten_and_how_many_in_all():
    """The one spelling of a list of demo names in an error message, here's and the server's."""
    names = [f"demo_{i}" for i in range(12)]
    assert abbreviated(names[:10]) == ", ".join(names[:10])
    assert abbreviated(names) == ", ".join(names[:10]) + ", ... (12 in all)"
    assert abbreviated(names, limit=2) == "demo_0, demo_1, ... (12 in all)"
    assert abbreviated([]) == ""


def test_reading_every_demo_of_a_big_file_keeps_a_bounded_number_of_hdf5_objects_open(tmp_path):
    """Every open HDF5 object pins its metadata: a reader that kept each demo's groups and datasets open grew
    the server by 1.2 GB while it validated a 10,000-demo upload."""
    from worker.demofile.reading import OPEN_DEMOS

    path = tmp_path / "many.hdf5"
    with DemoWriter(path, ENV_ARGS, compression=None) as w:
        for i in range(4 * OPEN_DEMOS):
            w.add_demo({"eef_pos": np.full((3, 3), float(i))}, np.zeros((3, 7)), states=np.zeros((3, 5)))

    def open_objects(f: DemoFile) -> int:
        return h5py.h5f.get_obj_count(f._h5.id, h5py.h5f.OBJ_ALL)

    with DemoFile(path) as f:
        names = f.demo_names
        for name in names[: 2 * OPEN_DEMOS]:
            f.info(name)
            f.obs(name, "eef_pos")
        halfway = open_objects(f)
        for name in names[2 * OPEN_DEMOS:]:
            f.info(name)
            assert f.obs(name, "eef_pos")[0, 0] == float(names.index(name))
        assert open_objects(f) == halfway
        assert f.obs(names[0], "eef_pos")[0, 0] == 0.0  # a demo dropped from the cache opens again
    assert len(validate(path)) == 4 * OPEN_DEMOS
