"""Datasets over HTTP: upload (raw and multipart), index, dedupe, list, get, delete."""

from __future__ import annotations

import hashlib
import os
import re
import time

from sqlalchemy import func, select

from server.app import create_app
from server.models import FilterKeyDemo, IndexedDemo
from tests.api.conftest import Api, make_settings
from worker.demofile import DemoFile


def test_raw_upload_indexes_demos_masks_and_sources(api: Api, demo_file) -> None:
    response = api.upload_response(demo_file, "small mh")
    assert response.status_code == 201, response.text
    dataset = response.json()
    assert dataset["name"] == "small mh"
    assert dataset["sha256"] == hashlib.sha256(demo_file.read_bytes()).hexdigest()
    assert dataset["size_bytes"] == demo_file.stat().st_size
    assert dataset["num_demos"] == 12
    assert dataset["total_steps"] == sum(20 + 3 * i for i in range(12))
    assert dataset["env_name"] == "Lift"
    assert dataset["created_by"] == "root"
    assert dataset["obs_keys"] == {
        "agentview_image": {"shape": [8, 8, 3], "dtype": "uint8"},
        "object": {"shape": [10], "dtype": "float64"},
        "robot0_eef_pos": {"shape": [3], "dtype": "float64"},
    }
    keys = {k["name"]: k["size"] for k in dataset["filter_keys"]}
    assert keys["better"] == keys["okay"] == keys["worse"] == 4
    assert keys["familiar_known"] == keys["familiar_unknown"] == 6
    assert dataset["sources"] == [f"{level}_operator_{n}" for level in ("better", "okay", "worse") for n in (1, 2)]

    # The stored blob is the uploaded file, byte for byte.
    (key,) = api.app.state.blobs.keys()
    assert api.app.state.blobs.local_path(key).read_bytes() == demo_file.read_bytes()
    assert api.snapshot()["staging"] == []

    demo = api.client.get(f"/api/v1/datasets/{dataset['id']}/demos/demo_2", headers=api.admin).json()
    assert demo["length"] == 26
    assert demo["source"] == "better_operator_2"
    assert demo["filter_keys"] == ["better", "better_operator_2", "familiar_known"]
    assert demo["action"] == {"shape": [7], "dtype": "float64"}
    with api.database.transaction(write=False) as session:
        memberships = session.scalar(select(func.count()).select_from(FilterKeyDemo))
    with DemoFile(demo_file) as f:
        assert memberships == sum(len(m) for m in f.masks.values())


def test_multipart_upload_takes_the_file_name_or_a_name_field(api: Api, demo_file, other_demo_file) -> None:
    response = api.upload_response(demo_file, multipart=True)
    assert response.status_code == 201, response.text
    assert response.json()["name"] == "small_mh.hdf5"

    response = api.client.post("/api/v1/datasets", headers=api.admin,
                               data={"name": "named by field"},
                               files={"file": ("ignored.hdf5", other_demo_file.read_bytes())})
    assert response.status_code == 201, response.text
    assert response.json()["name"] == "named by field"
    assert response.json()["num_demos"] == 6


def test_the_same_bytes_twice_return_the_existing_dataset(api: Api, demo_file) -> None:
    first = api.upload_response(demo_file, "first")
    assert first.status_code == 201
    before = api.snapshot()
    again = api.upload_response(demo_file, "second name", multipart=True)
    assert again.status_code == 200, again.text
    assert again.json() == first.json()
    assert api.snapshot() == before  # no second blob, no new rows, nothing left in staging


def test_list_and_get(api: Api, demo_file, other_demo_file) -> None:
    assert api.client.get("/api/v1/datasets", headers=api.labeler).json() == []
    a = api.upload(demo_file)
    b = api.upload(other_demo_file)
    # An admin's view, as the upload answered; a labeler's blind view is tests/api/test_blind_mode.py's.
    listed = api.client.get("/api/v1/datasets", headers=api.admin).json()
    assert [d["id"] for d in listed] == [a["id"], b["id"]]
    assert listed[0] == a
    got = api.client.get(f"/api/v1/datasets/{b['id']}", headers=api.admin)
    assert got.status_code == 200
    assert got.json() == b
    assert b["label_counts"] == {"good": 0, "okay": 0, "bad": 0, "unlabeled": 6, "total": 6}

    # The list carries each dataset's label counts, as GET .../label-counts has them.
    for demo, label in (("demo_0", "good"), ("demo_1", "bad"), ("demo_2", "bad")):
        api.client.put(f"/api/v1/datasets/{b['id']}/demos/{demo}/label", json={"label": label},
                       headers=api.labeler)
    listed = {d["id"]: d for d in api.client.get("/api/v1/datasets", headers=api.labeler).json()}
    assert listed[b["id"]]["label_counts"] == {"good": 1, "okay": 0, "bad": 2, "unlabeled": 3, "total": 6}
    assert listed[b["id"]]["label_counts"] == api.client.get(f"/api/v1/datasets/{b['id']}/label-counts",
                                                             headers=api.labeler).json()
    assert listed[a["id"]]["label_counts"]["unlabeled"] == 12


def test_hyperparameter_defaults_are_l2d_configs(api: Api) -> None:
    from worker.l2d.config import L2DConfig, limits_json

    found = api.client.get("/api/v1/jobs/hyperparameters", headers=api.labeler).json()
    assert found["methods"] == ["l2d", "preference", "sparc", "jerk", "psd", "length", "action_variance"]
    assert found["label_free"] == ["sparc", "jerk", "psd", "length", "action_variance"]
    assert L2DConfig.from_json(found["defaults"]) == L2DConfig()
    # the limits the config checks, for the form: every field's
    assert found["limits"] == limits_json() and set(found["limits"]) == set(found["defaults"])
    assert found["limits"]["batch_size"] == {"type": "integer", "minimum": 1, "maximum": 65_536}


def test_delete_removes_rows_and_blob(api: Api, demo_file, other_demo_file) -> None:
    keep = api.upload(other_demo_file)
    before = api.snapshot()
    doomed = api.upload(demo_file)
    api.client.put(f"/api/v1/datasets/{doomed['id']}/demos/demo_0/label", json={"label": "good"},
                   headers=api.labeler)
    response = api.client.delete(f"/api/v1/datasets/{doomed['id']}", headers=api.admin)
    assert response.status_code == 204, response.text
    after = api.snapshot()
    # Everything of the deleted dataset is gone (demos, filter keys, labels, blob); the other is intact.
    # Only the labeler's token row is new.
    assert {k: v for k, v in after["rows"].items() if k != "tokens"} == \
        {k: v for k, v in before["rows"].items() if k != "tokens"}
    assert after["blobs"] == before["blobs"]
    assert api.client.get(f"/api/v1/datasets/{doomed['id']}", headers=api.admin).status_code == 404
    assert api.client.get(f"/api/v1/datasets/{keep['id']}", headers=api.admin).status_code == 200
    # and the same bytes can come back as a new dataset
    again = api.upload_response(demo_file)
    assert again.status_code == 201
    assert again.json()["id"] != doomed["id"]


def test_delete_while_in_use_is_409_and_keeps_everything(api: Api, demo_file) -> None:
    dataset = api.upload(demo_file)
    # The jobs service registers such a check; here a stand-in says the dataset is being trained on.
    api.app.state.dataset_usage_checks.append(
        lambda session, ds: f"job 7 is training on {ds.name!r}" if ds.id == dataset["id"] else None
    )
    before = api.snapshot()
    response = api.client.delete(f"/api/v1/datasets/{dataset['id']}", headers=api.admin)
    assert response.status_code == 409
    assert response.json()["detail"] == (
        f"dataset {dataset['id']} is in use and cannot be deleted: job 7 is training on 'small_mh.hdf5'"
    )
    assert api.snapshot() == before
    api.app.state.dataset_usage_checks.clear()
    assert api.client.delete(f"/api/v1/datasets/{dataset['id']}", headers=api.admin).status_code == 204


def test_start_removes_uploads_a_crash_left_behind(tmp_path, database_url) -> None:
    settings = make_settings(tmp_path, database_url)
    settings.upload_dir.mkdir(parents=True)
    old, recent = settings.upload_dir / "upload-old.part", settings.upload_dir / "upload-recent.part"
    old.write_bytes(b"partial")
    recent.write_bytes(b"in progress elsewhere")
    two_days_ago = time.time() - 2 * 86400
    os.utime(old, (two_days_ago, two_days_ago))
    app = create_app(settings)
    app.state.database.dispose()
    assert not old.exists()
    assert recent.exists()


def test_generated_lift_dataset_indexes_like_the_file(api: Api, lift_file) -> None:
    """The simulator's real MH layout: six operators as sources, the paper's splits as filter keys."""
    dataset = api.upload(lift_file, multipart=True)
    with DemoFile(lift_file) as f:
        names = f.demo_names
        masks = f.masks
        lengths = {n: f.length(n) for n in names}
    assert dataset["num_demos"] == len(names)
    assert {k["name"] for k in dataset["filter_keys"]} == set(masks)
    operators = sorted(k for k in masks if re.fullmatch(r".+_operator_\d+", k))
    assert len(operators) == 6  # better/okay/worse x 2; not their _train/_valid halves
    assert dataset["sources"] == operators
    with api.database.transaction(write=False) as session:
        rows = {d.name: (d.length, d.source) for d in session.scalars(select(IndexedDemo))}
    for key in dataset["sources"]:
        for name in masks[key]:
            assert rows[name] == (lengths[name], key)
