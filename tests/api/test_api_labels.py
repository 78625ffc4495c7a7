"""Labels over HTTP: set, clear, history with labeler and time, counts, import from masks, concurrency. Read back
as an admin, who sees every labeler's acts (a labeler of a blind dataset sees only their own: test_blind_mode)."""

from __future__ import annotations

import shutil
import threading
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime, timedelta
from pathlib import Path

import h5py
import pytest
from fastapi.testclient import TestClient

from tests.api.conftest import Api
from worker.demofile import DemoFile
from worker.l2d.data import labels_from_masks


@pytest.fixture
def dataset(api: Api, demo_file) -> dict:
    return api.upload(demo_file)


def _url(dataset: dict, demo: str = "demo_4") -> str:
    return f"/api/v1/datasets/{dataset['id']}/demos/{demo}"


def _counts(api: Api, dataset: dict) -> dict:
    response = api.client.get(f"/api/v1/datasets/{dataset['id']}/label-counts", headers=api.admin)
    assert response.status_code == 200
    return response.json()


def test_put_records_labeler_and_time_and_keeps_history(api: Api, dataset) -> None:
    start = datetime.now(UTC) - timedelta(seconds=1)
    first = api.client.put(f"{_url(dataset)}/label", json={"label": "okay"}, headers=api.labeler)
    assert first.status_code == 200, first.text
    body = first.json()
    assert (body["demo"], body["label"]) == ("demo_4", "okay")
    assert body["event"]["labeler"] == "lena"
    assert body["event"]["origin"] == "api"
    assert start <= datetime.fromisoformat(body["event"]["created_at"]) <= datetime.now(UTC) + timedelta(seconds=1)

    api.client.put(f"{_url(dataset)}/label", json={"label": "good"}, headers=api.admin)
    cleared = api.client.delete(f"{_url(dataset)}/label", headers=api.labeler)
    assert cleared.status_code == 200
    assert cleared.json()["label"] is None
    api.client.put(f"{_url(dataset)}/label", json={"label": "bad"}, headers=api.labeler)
    api.client.put(f"{_url(dataset)}/label", json={"label": None}, headers=api.labeler)  # null clears too

    history = api.client.get(f"{_url(dataset)}/labels", headers=api.admin).json()
    assert [(e["label"], e["labeler"]) for e in history] == [
        ("okay", "lena"), ("good", "root"), (None, "lena"), ("bad", "lena"), (None, "lena")]
    assert history[0]["id"] == body["event"]["id"]
    times = [datetime.fromisoformat(e["created_at"]) for e in history]
    assert times == sorted(times)
    assert api.client.get(_url(dataset), headers=api.admin).json()["label"] is None
    # Other demos untouched.
    assert api.client.get(f"{_url(dataset, 'demo_5')}/labels", headers=api.admin).json() == []


def test_history_keeps_the_name_of_a_deleted_token(api: Api, dataset) -> None:
    temp = api.token("temp", "labeler")
    api.client.put(f"{_url(dataset)}/label", json={"label": "good"}, headers=temp)
    token_id = next(t["id"] for t in api.client.get("/api/v1/tokens", headers=api.admin).json()
                    if t["name"] == "temp")
    assert api.client.delete(f"/api/v1/tokens/{token_id}", headers=api.admin).status_code == 204
    history = api.client.get(f"{_url(dataset)}/labels", headers=api.admin).json()
    assert [(e["label"], e["labeler"]) for e in history] == [("good", "temp")]


def test_counts(api: Api, dataset) -> None:
    assert _counts(api, dataset) == {"good": 0, "okay": 0, "bad": 0, "unlabeled": 12, "total": 12}
    for demo, label in (("demo_0", "good"), ("demo_1", "good"), ("demo_2", "bad"), ("demo_3", "okay")):
        api.client.put(f"{_url(dataset, demo)}/label", json={"label": label}, headers=api.labeler)
    api.client.delete(f"{_url(dataset, 'demo_3')}/label", headers=api.labeler)
    assert _counts(api, dataset) == {"good": 2, "okay": 0, "bad": 1, "unlabeled": 9, "total": 12}


def test_import_from_masks_with_the_default_mapping(api: Api, dataset) -> None:
    """The dataset says which mapping the default is (the UI's import dialog starts from it), and imports by it."""
    default = {"better": "good", "okay": "okay", "worse": "bad"}
    assert dataset["default_label_mapping"] == default
    listed = api.client.get("/api/v1/datasets", headers=api.admin).json()  # a blind labeler is shown none
    assert [d["default_label_mapping"] for d in listed] == [default]
    url = f"/api/v1/datasets/{dataset['id']}/label-imports"
    api.client.put(f"{_url(dataset, 'demo_0')}/label", json={"label": "good"}, headers=api.labeler)
    response = api.client.post(url, json={}, headers=api.admin)
    assert response.status_code == 200, response.text
    assert response.json() == {"labeled": 11, "unchanged": 1, "cleared": 0,
                               "counts": {"good": 4, "okay": 4, "bad": 4, "unlabeled": 0, "total": 12}}
    history = api.client.get(f"{_url(dataset, 'demo_9')}/labels", headers=api.admin).json()
    assert [(e["label"], e["origin"], e["labeler"]) for e in history] == [("bad", "mask:worse", "root")]
    # Importing again changes nothing and adds no history.
    again = api.client.post(url, json={}, headers=api.admin).json()
    assert (again["labeled"], again["unchanged"]) == (0, 12)
    assert len(api.client.get(f"{_url(dataset, 'demo_9')}/labels", headers=api.admin).json()) == 1


def test_the_default_import_reads_good_and_bad_keys_as_the_cli_does(api: Api, demo_file: Path,
                                                                       tmp_path: Path) -> None:
    """A file whose quality keys are spelled good / okay / bad: the API labels it as `discern fit` reads it; a file
    with no quality key at all is refused, naming the keys it looks for."""
    plain = tmp_path / "plain_names.hdf5"
    shutil.copy(demo_file, plain)
    with h5py.File(plain, "r+") as f:
        f.move("mask/better", "mask/good")
        f.move("mask/worse", "mask/bad")
    dataset = api.upload(plain)
    shown = api.client.get(f"/api/v1/datasets/{dataset['id']}", headers=api.admin).json()
    assert shown["default_label_mapping"] == {"good": "good", "okay": "okay", "bad": "bad"}
    response = api.client.post(f"/api/v1/datasets/{dataset['id']}/label-imports", json={}, headers=api.admin)
    assert response.status_code == 200, response.text
    assert response.json()["counts"] == {"good": 4, "okay": 4, "bad": 4, "unlabeled": 0, "total": 12}
    with DemoFile(plain) as f:
        cli = labels_from_masks(f.masks)
    demos = api.client.get(f"/api/v1/datasets/{dataset['id']}/demos", params={"limit": 100},
                           headers=api.admin).json()["items"]
    assert {d["name"]: d["label"] for d in demos} == cli

    bare = tmp_path / "no_quality_keys.hdf5"
    shutil.copy(demo_file, bare)
    with h5py.File(bare, "r+") as f:
        for key in ("better", "okay", "worse"):
            del f[f"mask/{key}"]
    dataset = api.upload(bare)
    assert dataset["default_label_mapping"] == {}
    response = api.client.post(f"/api/v1/datasets/{dataset['id']}/label-imports", json={}, headers=api.admin)
    assert response.status_code == 422
    assert "has none of the quality filter keys (better, okay, worse, good, bad)" in response.text


def test_import_sets_up_a_known_unknown_split(api: Api, dataset) -> None:
    url = f"/api/v1/datasets/{dataset['id']}/label-imports"
    api.client.post(url, json={}, headers=api.admin)  # everything labeled first
    response = api.client.post(url, json={"filter_key": "familiar_known", "clear_others": True},
                               headers=api.admin)
    assert response.status_code == 200, response.text
    body = response.json()
    assert (body["labeled"], body["unchanged"], body["cleared"]) == (0, 6, 6)
    assert body["counts"] == {"good": 2, "okay": 2, "bad": 2, "unlabeled": 6, "total": 12}
    demos = api.client.get(f"/api/v1/datasets/{dataset['id']}/demos", params={"unlabeled": "false"},
                           headers=api.admin).json()["items"]
    assert [(d["name"], d["label"]) for d in demos] == [
        ("demo_0", "good"), ("demo_2", "good"), ("demo_4", "okay"), ("demo_6", "okay"),
        ("demo_8", "bad"), ("demo_10", "bad")]
    history = api.client.get(f"{_url(dataset, 'demo_1')}/labels", headers=api.admin).json()
    assert [(e["label"], e["origin"]) for e in history] == [("good", "mask:better"), (None, "import:cleared")]


def test_import_with_a_custom_mapping(api: Api, dataset) -> None:
    url = f"/api/v1/datasets/{dataset['id']}/label-imports"
    response = api.client.post(url, json={"mapping": {"okay_operator_1": "bad", "worse_operator_2": "okay"}},
                               headers=api.admin)
    assert response.status_code == 200, response.text
    assert response.json()["counts"] == {"good": 0, "okay": 2, "bad": 2, "unlabeled": 8, "total": 12}
    names = api.client.get(f"/api/v1/datasets/{dataset['id']}/demos", params={"label": "bad"},
                           headers=api.admin).json()["items"]
    assert [d["name"] for d in names] == ["demo_4", "demo_5"]


def test_two_labelers_on_one_demo_keep_a_consistent_history(api: Api, dataset) -> None:
    """Both send PUTs at once; every act is recorded once, in one order, and the label is the last one."""
    alice, bob = api.token("alice", "labeler"), api.token("bob", "labeler")
    rounds = 15
    plan = {"alice": (alice, ["good", "bad"] * rounds), "bob": (bob, ["okay", None] * rounds)}
    barrier = threading.Barrier(2)
    url = f"{_url(dataset, 'demo_7')}/label"

    def label_many(name: str) -> list[int]:
        headers, values = plan[name]
        client = TestClient(api.app)  # one client (and event loop thread) per labeler
        barrier.wait()
        ids = []
        for value in values:
            response = client.put(url, json={"label": value}, headers=headers)
            assert response.status_code == 200, response.text
            assert response.json()["label"] == value
            ids.append(response.json()["event"]["id"])
        return ids

    with ThreadPoolExecutor(2) as pool:
        futures = {name: pool.submit(label_many, name) for name in plan}
        ids = {name: future.result(timeout=120) for name, future in futures.items()}

    history = api.client.get(f"{_url(dataset, 'demo_7')}/labels", headers=api.admin).json()
    assert len(history) == 4 * rounds
    event_ids = [e["id"] for e in history]
    assert event_ids == sorted(event_ids) and len(set(event_ids)) == len(event_ids)
    times = [datetime.fromisoformat(e["created_at"]) for e in history]
    assert times == sorted(times)
    for name, (_, values) in plan.items():
        mine = [e for e in history if e["labeler"] == name]
        assert [e["label"] for e in mine] == values
        assert [e["id"] for e in mine] == ids[name]
    current = api.client.get(_url(dataset, "demo_7"), headers=api.admin).json()["label"]
    assert current == history[-1]["label"]
    counts = _counts(api, dataset)
    assert counts["total"] == 12
    assert counts["unlabeled"] == (11 if current is not None else 12)
