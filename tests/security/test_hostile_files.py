"""Hostile uploads: each is refused with a 422 naming the object, changes nothing stored, reads nothing outside
itself, and leaves the service answering; reads of accepted files cost only what they answer.

Every file is made by code (tests/security/hostile_files.py). The API tests run on SQLite and PostgreSQL.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from tests.api.conftest import Api, make_settings, start_api, write_demo_file
from tests.security.hostile_files import (
    FREEZERS,
    HOSTILE,
    STEPS,
    compression_bomb,
    external_link,
    external_storage,
    virtual_dataset,
)
from worker.demofile import DemoFile, DemoFileError, DemoWriter, write_subset


def _within(seconds: float, call: Any) -> Any:
    """call() in another thread; fails if it has not returned within `seconds` (a held lock, a blocked loop)."""
    result: dict[str, Any] = {}
    thread = threading.Thread(target=lambda: result.setdefault("value", call()), daemon=True)
    thread.start()
    thread.join(seconds)
    assert not thread.is_alive(), f"no answer within {seconds} s"
    return result["value"]


def _responsive(api: Api, probe_file: Path) -> None:
    """The API answers, and HDF5 can still be opened from another thread (h5py's global lock is free)."""
    response = _within(1.0, lambda: api.client.get("/api/v1/health"))
    assert response.status_code == 200, response.text
    _within(1.0, lambda: h5py.File(probe_file, "r").close())


@pytest.fixture
def loaded(api: Api, demo_file: Path) -> tuple[Api, Path]:
    """An API holding one dataset; its blob is the server file the hostile uploads try to reach."""
    dataset = api.upload(demo_file)
    with api.database.engine.connect() as connection:
        key = connection.exec_driver_sql(f"SELECT blob_key FROM datasets WHERE id = {dataset['id']}").scalar_one()
    return api, api.app.state.blobs.local_path(key)


def _refused(api: Api, path: Path, phrases: list[str]) -> dict[str, Any]:
    before = api.snapshot()
    response = api.upload_response(path, "hostile.hdf5")
    assert response.status_code == 422, response.text
    detail = response.json()["detail"]
    for phrase in phrases:
        assert phrase in detail, detail
    assert str(api.settings.data_dir) not in detail  # no server path in the message
    assert api.snapshot() == before
    return response.json()


@pytest.mark.parametrize("case", list(HOSTILE))
def test_hostile_upload_is_refused_naming_the_object(loaded, tmp_path, case) -> None:
    api, secret = loaded
    make, phrases = HOSTILE[case]
    path = tmp_path / "hostile.hdf5"
    make(path, secret)
    _refused(api, path, phrases)
    _responsive(api, secret)


def test_the_nine_files_that_froze_the_api_leave_it_answering(loaded, tmp_path, demo_file) -> None:
    api, secret = loaded
    for case in FREEZERS:
        make, _ = HOSTILE[case]
        path = tmp_path / f"{case}.hdf5"
        make(path, secret)
        response = _within(5.0, lambda p=path, case=case: api.upload_response(p, f"{case}.hdf5"))
        assert response.status_code == 422, (case, response.text)
        _responsive(api, secret)
    # and it still does real work afterwards
    other = api.upload(write_demo_file(tmp_path / "fresh.hdf5", 3, seed=7))
    response = api.client.get(f"/api/v1/datasets/{other['id']}/demos/demo_0/trajectory", headers=api.labeler)
    assert response.status_code == 200, response.text


@pytest.mark.parametrize(
    ("limit", "value", "make", "phrases"),
    [
        ("max_demos", 3, lambda p: write_demo_file(p, 4), ["4 demos", "limit of 3", "DISCERN_MAX_DEMOS"]),
        ("max_array_bytes", 8 * 2**20, lambda p: compression_bomb(p, 16),
         ["data/demo_0/obs/robot0_eef_pos", "16777216 bytes", "DISCERN_MAX_ARRAY_BYTES"]),
        ("max_attribute_bytes", 1024, lambda p: _env_args_of(p, 4096),
         ["data attr env_args", "DISCERN_MAX_ATTRIBUTE_BYTES"]),
        ("max_objects", 5, lambda p: write_demo_file(p, 3), ["more than 5 members", "DISCERN_MAX_OBJECTS"]),
    ],
    ids=["demos", "array-bytes", "attribute-bytes", "objects"],
)
def test_declared_sizes_past_the_configured_limits_are_refused(tmp_path, database_url, limit, value, make,
                                                               phrases) -> None:
    api = start_api(make_settings(tmp_path, database_url, **{limit: value}))
    try:
        path = tmp_path / "big.hdf5"
        make(path)
        _refused(api, path, phrases)
    finally:
        api.client.close()
        api.database.dispose()


def _env_args_of(path: Path, size: int) -> Path:
    with DemoWriter(path, {"env_name": "Lift", "padding": "x" * size}) as writer:
        writer.add_demo({"robot0_eef_pos": np.zeros((5, 3))}, np.zeros((5, 7)))
    return path


def test_a_compression_bomb_is_read_only_as_far_as_a_request_asks(api, tmp_path) -> None:
    """256 MiB of zeros in a file of a few hundred kB: accepted (within the limits), and every read is bounded."""
    path = compression_bomb(tmp_path / "bomb.hdf5", 256)
    assert path.stat().st_size < 2 * 2**20
    dataset = api.upload(path)
    url = f"/api/v1/datasets/{dataset['id']}/demos/demo_0/trajectory"
    whole = api.client.get(url, params={"keys": "obs/robot0_eef_pos"}, headers=api.labeler)
    assert whole.status_code == 413, whole.text
    assert "33554432 values" in whole.json()["detail"] and "shorter window" in whole.json()["detail"]

    strided = api.client.get(url, params={"keys": "obs/robot0_eef_pos", "stride": 128}, headers=api.labeler)
    assert strided.status_code == 200, strided.text
    body = strided.json()
    assert body["arrays"]["obs/robot0_eef_pos"]["shape"] == [256, 1024]
    assert body["steps"][:3] == [0, 128, 256]

    window = api.client.get(url, params={"keys": "actions,obs/robot0_eef_pos", "start": 1000, "stop": 1010},
                            headers=api.labeler)
    assert window.status_code == 200, window.text
    body = window.json()
    assert body["steps"] == list(range(1000, 1010)) and (body["start"], body["stop"]) == (1000, 1010)
    assert body["arrays"]["actions"]["shape"] == [10, 7]

    for params, phrase in [({"start": 10**6}, "start"), ({"start": 5, "stop": 5}, "stop")]:
        response = api.client.get(url, params=params, headers=api.labeler)
        assert response.status_code == 422 and phrase in response.json()["detail"], response.text


def test_a_frame_of_a_huge_declared_image_is_refused_unread(api, tmp_path) -> None:
    path = tmp_path / "huge_image.hdf5"
    with h5py.File(path, "w") as f:
        demo = f.create_group("data/demo_0")
        demo.create_dataset("actions", data=np.zeros((STEPS, 7)))
        demo.create_dataset("obs/agentview_image", shape=(STEPS, 8192, 8192, 3), dtype="u1",
                            chunks=(1, 256, 256, 3), compression="gzip")
    dataset = api.upload(path)
    response = api.client.get(f"/api/v1/datasets/{dataset['id']}/demos/demo_0/frames/agentview_image/0",
                              headers=api.labeler)
    assert response.status_code == 413, response.text
    assert "201326592 bytes" in response.json()["detail"] and "DISCERN_MAX_FRAME_BYTES" in response.json()["detail"]


# ------------------------------------------------------------------ readers, should a file slip past validation


@pytest.fixture
def secret_file(tmp_path) -> Path:
    path = tmp_path / "secret.hdf5"
    with DemoWriter(path, {"env_name": "Lift"}, compression=None) as writer:
        writer.add_demo({"robot0_eef_pos": np.ones((STEPS, 3))}, np.ones((STEPS, 7)))
    return path


@pytest.mark.parametrize("make", [external_storage, external_link, virtual_dataset],
                         ids=["external-storage", "external-link", "virtual-dataset"])
def test_readers_never_follow_a_pointer_out_of_the_file(tmp_path, secret_file, make) -> None:
    path = tmp_path / "hostile.hdf5"
    make(path, secret_file)
    with DemoFile(path) as f:
        with pytest.raises(DemoFileError, match="leak"):
            f.obs("demo_0", "leak")
        with pytest.raises(DemoFileError, match="leak"):
            f.window("demo_0", "obs/leak", 0, 2)
        with pytest.raises(DemoFileError, match="leak"):
            f.info("demo_0")
    target = tmp_path / "copy.hdf5"
    with pytest.raises(DemoFileError, match="leak"):
        write_subset(path, target, ["demo_0"], validated=True)  # an export checks what it copies anyway
    assert not target.exists()


def test_an_obs_key_from_a_request_cannot_walk_a_path(tmp_path) -> None:
    path = write_demo_file(tmp_path / "ok.hdf5", 3)
    with DemoFile(path) as f:
        for key in ["../demo_1/obs/robot0_eef_pos", "/data/demo_1/actions", "a/b", ".."]:
            with pytest.raises(DemoFileError, match="without '/'|invalid member"):
                f.obs("demo_0", key)


def test_a_demo_is_looked_up_by_name_without_listing_the_file(tmp_path) -> None:
    """A trajectory request on a file of 100,000 demos must not list them all: the lookup never lists, as a
    file whose listing fails (a second name for demo 0) shows."""
    path = write_demo_file(tmp_path / "ok.hdf5", 3)
    with h5py.File(path, "r+") as f:
        f.copy(f["data/demo_1"], f["data"], name="demo_01")
    with DemoFile(path) as f:
        assert f.window("demo_2", "actions", 0, 4, 2).shape == (2, 7)
        with pytest.raises(DemoFileError, match="demo_01"):
            f.demo_names


@pytest.mark.parametrize("case", list(HOSTILE))
def test_the_cli_refuses_a_hostile_file_as_an_upload_is_refused(tmp_path, secret_file, case) -> None:
    """`discern info` and `discern rank` (here with a method that trains nothing) validate a file as an upload
    is validated, so a file given on a command line reads nothing outside itself either: one line, exit 2."""
    from typer.testing import CliRunner

    from server.cli import app

    make, phrases = HOSTILE[case]
    path = tmp_path / "hostile.hdf5"
    make(path, secret_file)
    for command in (["info", str(path)], ["rank", str(path), "--method", "length", "--out", str(tmp_path / "o.h5")]):
        result = _within(30.0, lambda command=command: CliRunner().invoke(app, command))
        assert result.exit_code == 2, (command, result.output)
        assert result.stdout == "" and len(result.stderr.strip().splitlines()) == 1, result.stderr
        for phrase in phrases:
            assert phrase in result.stderr, (command, result.stderr)
    assert not (tmp_path / "o.h5").exists()
