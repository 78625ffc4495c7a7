"""GET /datasets/{id}/suggested-order: a label-free order of a dataset no one has labeled yet, computed from the
stored file once, kept in SQL, paged and filtered like the demo listing; on SQLite and PostgreSQL."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa

from server.models import Dataset, SuggestedScore
from tests.api.conftest import Api, make_settings, start_api
from worker.baselines import JerkRanker, SparcRanker
from worker.demofile import DemoWriter
from worker.l2d.data import Ranking, load_demos
from worker.methods import LABEL_FREE


def order(api: Api, dataset_id: int, **params):  # type: ignore[no-untyped-def]
    return api.client.get(f"/api/v1/datasets/{dataset_id}/suggested-order", params=params, headers=api.labeler)


def stored(api: Api, dataset_id: int) -> dict[str, int]:
    """Rows kept per method."""
    with api.database.engine.connect() as connection:
        rows = connection.execute(sa.select(SuggestedScore.method, sa.func.count()).where(
            SuggestedScore.dataset_id == dataset_id).group_by(SuggestedScore.method)).all()
    return dict(rows)


def test_a_dataset_without_labels_gets_a_suggested_order(api: Api, demo_file: Path) -> None:
    dataset = api.upload(demo_file)
    assert dataset["label_counts"]["unlabeled"] == 12
    response = order(api, dataset["id"])  # sparc by default
    assert response.status_code == 200, response.text
    body = response.json()
    assert (body["dataset_id"], body["method"], body["total"], body["offset"], body["limit"]) == (
        dataset["id"], "sparc", 12, 0, 100)
    assert body["description"] == "smoothest end-effector motion first (spectral arc length of its speed), no labels needed"
    items = body["items"]
    assert [i["rank"] for i in items] == list(range(1, 13))
    # demo_1 holds a NaN in its positions: no score, last, and why.
    assert items[-1]["name"] == "demo_1"
    assert items[-1]["score"] is None and "non-finite values" in items[-1]["problem"]
    scored = items[:-1]
    assert all(i["problem"] is None and i["score"] < 0 for i in scored)
    # The library's own numbers, best first; and each item is the demo listing's item plus rank and score.
    demos = [d for d in load_demos(demo_file, obs_keys=["robot0_eef_pos"]) if d.name != "demo_1"]
    expected = Ranking.from_scores("sparc", SparcRanker().score(demos)).scores
    assert [(i["name"], i["score"]) for i in scored] == [(s.demo, pytest.approx(s.score, rel=1e-12)) for s in expected]
    listed = {d["name"]: d for d in api.client.get(f"/api/v1/datasets/{dataset['id']}/demos",
                                                   headers=api.labeler).json()["items"]}
    assert all({k: v for k, v in i.items() if k not in ("rank", "score", "problem")} == listed[i["name"]]
               for i in items)
    assert stored(api, dataset["id"]) == {"sparc": 12}


def test_the_order_is_kept_paged_and_filtered_without_reading_the_file_again(api: Api, demo_file: Path) -> None:
    dataset = api.upload(demo_file)
    # It filters by filter key and source as a labeler: blind labeling (tests/api/test_blind_mode.py) off.
    api.client.put(f"/api/v1/datasets/{dataset['id']}/labeling-settings", json={"blind_labeling": False},
                   headers=api.admin)
    whole = order(api, dataset["id"], method="jerk", limit=1000).json()["items"]
    # Kept: with the stored file gone, every page and filter still answers from SQL.
    with api.database.transaction(write=False) as session:
        key = session.get(Dataset, dataset["id"]).blob_key
    api.app.state.blobs.delete(key)
    pages = [order(api, dataset["id"], method="jerk", offset=offset, limit=5).json() for offset in (0, 5, 10)]
    assert [p["total"] for p in pages] == [12, 12, 12]
    assert [i for p in pages for i in p["items"]] == whole
    assert order(api, dataset["id"], method="jerk", offset=12).json()["items"] == []
    # Filters of the demo listing, applied to the kept order (ranks stay the whole order's).
    for demo, label in (("demo_4", "good"), ("demo_7", "good"), ("demo_2", "bad")):
        assert api.client.put(f"/api/v1/datasets/{dataset['id']}/demos/{demo}/label", json={"label": label},
                              headers=api.labeler).status_code == 200
    rank = {i["name"]: i["rank"] for i in whole}
    good = order(api, dataset["id"], method="jerk", label="good").json()
    assert good["total"] == 2 and [i["name"] for i in good["items"]] == sorted(["demo_4", "demo_7"], key=rank.get)
    assert [i["rank"] for i in good["items"]] == sorted(rank[d] for d in ("demo_4", "demo_7"))
    assert {i["label"] for i in good["items"]} == {"good"}
    unlabeled = order(api, dataset["id"], method="jerk", unlabeled="true").json()
    assert unlabeled["total"] == 9 and [i["rank"] for i in unlabeled["items"]] == sorted(
        r for d, r in rank.items() if d not in ("demo_2", "demo_4", "demo_7"))
    known = order(api, dataset["id"], method="jerk", filter_key="familiar_known").json()
    assert [i["name"] for i in known["items"]] == sorted((f"demo_{n}" for n in range(0, 12, 2)), key=rank.get)
    assert order(api, dataset["id"], method="jerk", source="better_operator_1").json()["total"] == 2
    assert stored(api, dataset["id"]) == {"jerk": 12}


def test_every_label_free_method_and_what_each_order_means(api: Api, demo_file: Path) -> None:
    dataset = api.upload(demo_file)
    for method in LABEL_FREE:
        body = order(api, dataset["id"], method=method).json()
        assert body["method"] == method and body["total"] == 12, body
        assert body["description"].endswith("no labels needed")
        scores = [i["score"] for i in body["items"] if i["score"] is not None]
        assert scores == sorted(scores, reverse=True)
    by_length = [i["name"] for i in order(api, dataset["id"], method="length").json()["items"]]
    assert by_length == [f"demo_{n}" for n in range(12)]  # lengths 20, 23, ...: shortest first, NaN no matter
    assert stored(api, dataset["id"]) == dict.fromkeys(LABEL_FREE, 12)
    # The rows go with the dataset.
    assert api.client.delete(f"/api/v1/datasets/{dataset['id']}", headers=api.admin).status_code == 204
    assert stored(api, dataset["id"]) == {}


def test_refusals_say_why_and_store_nothing(api: Api, demo_file: Path, tmp_path: Path) -> None:
    dataset = api.upload(demo_file)
    # It filters by filter key and source as a labeler: blind labeling (tests/api/test_blind_mode.py) off.
    api.client.put(f"/api/v1/datasets/{dataset['id']}/labeling-settings", json={"blind_labeling": False},
                   headers=api.admin)
    no_eef = tmp_path / "no_eef.hdf5"
    with DemoWriter(no_eef, {"env_name": "Lift", "type": 1, "env_kwargs": {}}) as writer:
        for steps in (10, 12):
            writer.add_demo({"object": np.zeros((steps, 4))}, np.zeros((steps, 7)))
    bare = api.upload(no_eef)
    before = api.snapshot()
    for dataset_id, params, code, phrase in (
        (dataset["id"], {"method": "smoothness"}, 422,
         "method: Input should be 'sparc', 'jerk', 'psd', 'length' or 'action_variance'"),
        (dataset["id"], {"method": "l2d"}, 422, "method: Input should be"),
        (dataset["id"], {"limit": 0}, 422, "limit"),
        (dataset["id"], {"offset": -1}, 422, "offset"),
        (dataset["id"], {"filter_key": "nope"}, 422, f"dataset {dataset['id']} has no filter key 'nope'"),
        (999, {}, 404, "no dataset with id 999"),
        (bare["id"], {"method": "psd"}, 422,
         f"method: psd reads obs/robot0_eef_pos, which dataset {bare['id']} ('no_eef.hdf5') lacks; it has: object"),
    ):
        response = order(api, dataset_id, **params)
        assert response.status_code == code, (params, response.text)
        assert phrase in response.json()["detail"], (params, response.json()["detail"])
    assert api.snapshot() == before
    assert order(api, bare["id"], method="length").json()["total"] == 2  # a method that reads no obs key


def test_a_dataset_too_large_to_order_in_a_request_is_refused(tmp_path: Path, database_url: str,
                                                              demo_file: Path) -> None:
    # 12 demos of 20..53 steps: 438 steps, each 3 eef values and 7 actions.
    api = start_api(make_settings(tmp_path, database_url, max_suggested_order_values=4379))
    try:
        dataset = api.upload(demo_file)
        before = api.snapshot()
        refused = order(api, dataset["id"], method="jerk")
        assert refused.status_code == 413
        assert ("would read 4380 values, more than the limit of 4379 (DISCERN_MAX_SUGGESTED_ORDER_VALUES)"
                in refused.json()["detail"])
        assert api.snapshot() == before
        api.app.state.settings = api.settings.model_copy(update={"max_suggested_order_values": 4380})
        assert order(api, dataset["id"], method="jerk").status_code == 200
        assert order(api, dataset["id"], method="length").status_code == 200  # actions only: 3066 values
    finally:
        api.client.close()
        api.database.dispose()


def test_the_files_control_rate_is_used(api: Api, tmp_path: Path) -> None:
    """Jerk is in m/s^3, so it depends on the rate a file declares (robomimic's env_kwargs.control_freq)."""
    positions = np.stack([np.linspace(0, 1, 30) ** 3, np.zeros(30), np.zeros(30)], 1)
    for rate in (20, 10):
        path = tmp_path / f"rate{rate}.hdf5"
        with DemoWriter(path, {"env_name": "Lift", "type": 1, "env_kwargs": {"control_freq": rate}}) as writer:
            writer.add_demo({"robot0_eef_pos": positions}, np.zeros((30, 7)))
        dataset = api.upload(path)
        [item] = order(api, dataset["id"], method="jerk").json()["items"]
        [expected] = JerkRanker(control_rate_hz=rate).score(load_demos(path, obs_keys=["robot0_eef_pos"]))
        assert item["score"] == pytest.approx(expected.score)
