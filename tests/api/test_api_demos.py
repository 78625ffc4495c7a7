"""Demos over HTTP: paging, sorting, filters, one demo, trajectory arrays."""

from __future__ import annotations

import math

import numpy as np
import pytest
import sqlalchemy as sa

from tests.api.conftest import Api
from worker.demofile import DemoFile

LENGTH = {f"demo_{i}": 20 + 3 * i for i in range(12)}


@pytest.fixture
def dataset(api: Api, demo_file) -> dict:
    dataset = api.upload(demo_file)
    # These tests read sources and filter keys as a labeler: blind labeling (tests/api/test_blind_mode.py) off.
    api.client.put(f"/api/v1/datasets/{dataset['id']}/labeling-settings", json={"blind_labeling": False},
                   headers=api.admin)
    labels = {"demo_3": "good", "demo_10": "bad", "demo_5": "okay", "demo_0": "good", "demo_7": "bad"}
    for name, label in labels.items():
        response = api.client.put(f"/api/v1/datasets/{dataset['id']}/demos/{name}/label", json={"label": label},
                                  headers=api.labeler)
        assert response.status_code == 200
    return dataset


def _names(api: Api, dataset: dict, **params) -> list[str]:  # type: ignore[no-untyped-def]
    response = api.client.get(f"/api/v1/datasets/{dataset['id']}/demos", params=params, headers=api.labeler)
    assert response.status_code == 200, response.text
    return [d["name"] for d in response.json()["items"]]


def test_paging_in_numeric_name_order(api: Api, dataset) -> None:
    url = f"/api/v1/datasets/{dataset['id']}/demos"
    page = api.client.get(url, params={"limit": 5, "offset": 8}, headers=api.labeler).json()
    assert page["total"] == 12
    assert (page["offset"], page["limit"]) == (8, 5)
    assert [d["name"] for d in page["items"]] == ["demo_8", "demo_9", "demo_10", "demo_11"]
    first = page = api.client.get(url, params={"limit": 2}, headers=api.labeler).json()["items"][0]
    assert first == {
        "id": first["id"], "name": "demo_0", "length": 20, "source": "better_operator_1", "label": "good",
        "obs": {"agentview_image": {"shape": [8, 8, 3], "dtype": "uint8"},
                "object": {"shape": [10], "dtype": "float64"},
                "robot0_eef_pos": {"shape": [3], "dtype": "float64"}},
        "action": {"shape": [7], "dtype": "float64"},
    }
    everything = [n for offset in range(0, 12, 5) for n in _names(api, dataset, limit=5, offset=offset)]
    assert everything == [f"demo_{i}" for i in range(12)]


def test_sorting(api: Api, dataset) -> None:
    assert _names(api, dataset, sort="-name")[:3] == ["demo_11", "demo_10", "demo_9"]
    assert _names(api, dataset, sort="length") == sorted(LENGTH, key=LENGTH.get)
    assert _names(api, dataset, sort="-length") == sorted(LENGTH, key=LENGTH.get, reverse=True)
    # best first, ties by number, unlabeled last in both directions
    unlabeled = [f"demo_{i}" for i in (1, 2, 4, 6, 8, 9, 11)]
    assert _names(api, dataset, sort="label") == ["demo_0", "demo_3", "demo_5", "demo_7", "demo_10", *unlabeled]
    assert _names(api, dataset, sort="-label") == ["demo_7", "demo_10", "demo_5", "demo_0", "demo_3", *unlabeled]
    by_source = _names(api, dataset, sort="source")
    assert by_source[:2] == ["demo_0", "demo_1"]  # better_operator_1
    assert by_source[-2:] == ["demo_10", "demo_11"]  # worse_operator_2
    assert _names(api, dataset, sort="-source")[:2] == ["demo_10", "demo_11"]


@pytest.mark.parametrize("params", [{"sort": "name"}, {"sort": "-name"}, {"sort": "length"}, {"sort": "-length"},
                                    {"label": "good"}], ids=lambda p: "&".join(f"{k}={v}" for k, v in p.items()))
def test_demo_pages_read_in_index_order(api: Api, dataset, params) -> None:
    """A page of 10,000 demos must not sort them all: SQLite's plan for the page's query uses an index and no
    temporary B-tree (the -length page without its own index sorted every run of equal lengths up to the
    offset, 13 ms for the last page)."""
    if not api.database.is_sqlite:
        pytest.skip("the plan is SQLite's; PostgreSQL picks by table statistics")
    pages: list[tuple[str, object]] = []

    def keep(conn, cursor, statement, parameters, context, executemany) -> None:  # type: ignore[no-untyped-def]
        if "FROM demos" in statement and "LIMIT" in statement:
            pages.append((statement, parameters))

    sa.event.listen(api.database.engine, "before_cursor_execute", keep)
    try:
        assert _names(api, dataset, offset=1, **params)
    finally:
        sa.event.remove(api.database.engine, "before_cursor_execute", keep)
    assert len(pages) == 1
    with api.database.engine.connect() as connection:
        plan = [row[-1] for row in connection.exec_driver_sql(f"EXPLAIN QUERY PLAN {pages[0][0]}", pages[0][1])]
    assert any("USING INDEX" in step or "USING COVERING INDEX" in step for step in plan), plan
    assert not any("TEMP B-TREE" in step for step in plan), plan


def test_postgresql_knows_an_uploaded_dataset_at_once(api: Api, dataset) -> None:
    """PostgreSQL plans a demo page by its table statistics. Before anything refreshed them after an upload, it
    took 10,000 new demos for a few dozen and sorted every page on disk (22.9 ms a page against 2.1 ms), until
    autovacuum came round, a minute later, or never where it is off. The upload refreshes them when it commits:
    the planner's count of demos and filter-key rows is the dataset's (a truncated table's count is -1, unknown)."""
    if api.database.is_sqlite:
        pytest.skip("SQLite's planner reads no statistics here; its page plans are checked above")
    counts = api.client.get(f"/api/v1/datasets/{dataset['id']}", headers=api.admin).json()
    members = sum(key["size"] for key in counts["filter_keys"])
    with api.database.engine.connect() as connection:
        planned = dict(connection.exec_driver_sql(
            "SELECT relname, reltuples FROM pg_class WHERE oid IN ('demos'::regclass, 'filter_key_demos'::regclass)"
        ).all())
    assert planned == {"demos": dataset["num_demos"], "filter_key_demos": members}


def test_filters(api: Api, dataset) -> None:
    assert _names(api, dataset, label="good") == ["demo_0", "demo_3"]
    assert _names(api, dataset, label=["good", "bad"]) == ["demo_0", "demo_3", "demo_7", "demo_10"]
    assert _names(api, dataset, unlabeled="true") == [f"demo_{i}" for i in (1, 2, 4, 6, 8, 9, 11)]
    assert _names(api, dataset, unlabeled="false") == ["demo_0", "demo_3", "demo_5", "demo_7", "demo_10"]
    assert _names(api, dataset, label="okay", unlabeled="true") == [f"demo_{i}" for i in (1, 2, 4, 5, 6, 8, 9, 11)]
    assert _names(api, dataset, source="okay_operator_2") == ["demo_6", "demo_7"]
    assert _names(api, dataset, source="nobody") == []
    assert _names(api, dataset, filter_key="familiar_unknown", label="bad") == ["demo_7"]
    page = api.client.get(f"/api/v1/datasets/{dataset['id']}/demos",
                          params={"filter_key": "familiar_known", "limit": 2}, headers=api.labeler).json()
    assert page["total"] == 6
    assert [d["name"] for d in page["items"]] == ["demo_0", "demo_2"]


def test_one_demo(api: Api, dataset) -> None:
    demo = api.client.get(f"/api/v1/datasets/{dataset['id']}/demos/demo_10", headers=api.labeler).json()
    assert demo["name"] == "demo_10"
    assert demo["length"] == 50
    assert demo["label"] == "bad"
    assert demo["source"] == "worse_operator_2"
    assert demo["filter_keys"] == ["familiar_known", "worse", "worse_operator_2"]


def test_trajectory_arrays_match_the_file(api: Api, dataset, demo_file) -> None:
    url = f"/api/v1/datasets/{dataset['id']}/demos/demo_1/trajectory"
    response = api.client.get(url, params={"keys": ["obs/robot0_eef_pos,actions", "rewards"], "stride": 4},
                              headers=api.labeler)
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["demo"] == "demo_1"
    assert body["length"] == 23
    assert body["stride"] == 4
    assert body["steps"] == list(range(0, 23, 4))
    assert list(body["arrays"]) == ["obs/robot0_eef_pos", "actions", "rewards"]
    with DemoFile(demo_file) as f:
        expected_pos = f.obs("demo_1", "robot0_eef_pos")[::4]
        expected_actions = f.actions("demo_1")[::4]
    pos = body["arrays"]["obs/robot0_eef_pos"]
    assert pos["shape"] == [6, 3]
    assert pos["dtype"] == "float64"
    assert pos["data"][0][0] is None  # NaN in the file: null in JSON
    np.testing.assert_allclose(np.array(pos["data"][1:], dtype=float), expected_pos[1:])
    np.testing.assert_allclose(np.array(body["arrays"]["actions"]["data"]), expected_actions)
    assert body["arrays"]["rewards"]["data"] == [0.0] * 6


def test_trajectory_defaults_to_actions_and_low_dim_obs(api: Api, dataset) -> None:
    url = f"/api/v1/datasets/{dataset['id']}/demos/demo_0/trajectory"
    body = api.client.get(url, headers=api.labeler).json()
    assert list(body["arrays"]) == ["actions", "obs/object", "obs/robot0_eef_pos"]  # no image
    assert body["arrays"]["obs/object"]["shape"] == [20, 10]
    states = api.client.get(url, params={"keys": "states,dones", "stride": 7}, headers=api.labeler).json()
    assert states["arrays"]["states"]["shape"] == [math.ceil(20 / 7), 5]
    assert states["arrays"]["dones"]["data"] == [0.0, 0.0, 0.0]


def test_image_frames_as_jpeg(api: Api, dataset, demo_file) -> None:
    import io

    from PIL import Image

    from worker.demofile import DemoFile

    url = f"/api/v1/datasets/{dataset['id']}/demos/demo_2/frames/agentview_image"
    response = api.client.get(f"{url}/5", headers=api.labeler)
    assert response.status_code == 200 and response.headers["content-type"] == "image/jpeg"
    shown = np.asarray(Image.open(io.BytesIO(response.content)).convert("RGB")).astype(int)
    with DemoFile(demo_file) as f:
        stored = f.obs("demo_2", "agentview_image").astype(int)
    errors = np.abs(shown[None] - stored).mean(axis=(1, 2, 3))  # JPEG is lossy: closest to step 5 of all
    assert shown.shape == stored.shape[1:] and int(np.argmin(errors)) == 5 and errors[5] < 20
    token = api.labeler["Authorization"].removeprefix("Bearer ")
    assert api.client.get(f"{url}/5", params={"access_token": token}).content == response.content  # an <img>
    before = api.snapshot()
    for path, code, phrase in (
        (f"{url}/26", 404, "demo_2 has no step 26: it has steps 0 to 25"),
        (f"{url}/-1", 422, "step"),
        (f"/api/v1/datasets/{dataset['id']}/demos/demo_2/frames/robot0_eef_pos/0", 404,
         "no image obs 'robot0_eef_pos'; its image obs: agentview_image"),
        (f"/api/v1/datasets/{dataset['id']}/demos/demo_99/frames/agentview_image/0", 404, "demo_99"),
    ):
        response = api.client.get(path, headers=api.labeler)
        assert response.status_code == code and phrase in str(response.json()["detail"]), (path, response.text)
    assert api.snapshot() == before
