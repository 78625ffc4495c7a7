"""Blind labeling: a labeler of a blind dataset (the default) is sent no source, operator or filter key, in any
answer, and may not filter or sort by them; they are shown only their own labels (lists, filters, sorts, counts,
history, undo, the suggestions); an admin sees everything and switches it per dataset."""

from __future__ import annotations

import json

import pytest

from tests.api.conftest import Api


@pytest.fixture
def dataset(api: Api, demo_file) -> dict:
    return api.upload(demo_file)


# Every filter key and operator name of the test file (tests/mh_layout.py): none may appear in a blind answer.
REVEALING = ("better", "worse", "operator", "familiar", "okay_operator")


def _assert_hidden(body: object) -> None:
    text = json.dumps(body)
    for word in REVEALING:
        assert word not in text, f"{word!r} in {text[:400]}"


def _get(api: Api, path: str, headers: dict, **params) -> object:  # type: ignore[no-untyped-def]
    response = api.client.get(f"/api/v1{path}", params=params, headers=headers)
    assert response.status_code == 200, response.text
    return response.json()


def test_a_labeler_of_a_new_dataset_is_sent_no_source_or_filter_key(api: Api, dataset) -> None:
    ds = dataset["id"]
    api.client.post(f"/api/v1/datasets/{ds}/label-imports", json={}, headers=api.admin)  # origins name mask keys
    answers = [
        _get(api, f"/datasets/{ds}", api.labeler),
        _get(api, "/datasets", api.labeler),
        _get(api, f"/datasets/{ds}/demos", api.labeler, limit=100),
        _get(api, f"/datasets/{ds}/demos/demo_10", api.labeler),
        _get(api, f"/datasets/{ds}/demos/demo_10/labels", api.labeler),
        _get(api, f"/datasets/{ds}/suggested-order", api.labeler, limit=100),
    ]
    for body in answers:
        _assert_hidden(body)
    shown = answers[0]
    assert shown["blind_labeling"] is True and shown["hidden"] is True
    assert shown["sources"] == [] and shown["filter_keys"] == [] and shown["default_label_mapping"] == {}
    assert answers[3]["filter_keys"] == [] and answers[3]["source"] is None
    # The imported labels are the admin's: the labeler is shown none of them (only their own), nor their acts.
    assert answers[3]["label"] is None and answers[4] == []
    # The rest of the answers is intact: names, lengths.
    assert answers[3]["name"] == "demo_10" and answers[3]["length"] == 50
    assert shown["num_demos"] == 12 and shown["label_counts"]["bad"] == 4

    # The admin sees all of it on the same dataset.
    admin_demo = _get(api, f"/datasets/{ds}/demos/demo_10", api.admin)
    assert admin_demo["source"] == "worse_operator_2"
    assert admin_demo["filter_keys"] == ["familiar_known", "worse", "worse_operator_2"]
    admin_set = _get(api, f"/datasets/{ds}", api.admin)
    assert admin_set["hidden"] is False and "better_operator_1" in admin_set["sources"]
    assert _get(api, f"/datasets/{ds}/demos/demo_10/labels", api.admin)[0]["origin"] == "mask:worse"


def _names(api: Api, ds: int, headers: dict, path: str = "demos", **params) -> list[str]:  # type: ignore[no-untyped-def]
    return [d["name"] for d in _get(api, f"/datasets/{ds}/{path}", headers, limit=100, **params)["items"]]


def _label(api: Api, ds: int, demo: str, label: str | None, headers: dict) -> None:
    response = api.client.put(f"/api/v1/datasets/{ds}/demos/{demo}/label", json={"label": label}, headers=headers)
    assert response.status_code == 200, response.text


def test_a_blind_labeler_is_shown_only_their_own_labels(api: Api, dataset) -> None:
    ds = dataset["id"]
    alice = api.token("alice", "labeler")
    _label(api, ds, "demo_0", "good", api.admin)
    _label(api, ds, "demo_1", "bad", alice)
    _label(api, ds, "demo_0", "bad", api.labeler)  # lena's: the latest label of demo_0
    _label(api, ds, "demo_2", "okay", api.labeler)
    _label(api, ds, "demo_3", "good", api.labeler)
    _label(api, ds, "demo_3", None, api.labeler)  # lena took hers back; alice then labels it
    _label(api, ds, "demo_3", "okay", alice)

    lena = {d["name"]: d["label"] for d in _get(api, f"/datasets/{ds}/demos", api.labeler, limit=100)["items"]}
    assert {n: v for n, v in lena.items() if v} == {"demo_0": "bad", "demo_2": "okay"}
    assert _get(api, f"/datasets/{ds}/demos/demo_1", api.labeler)["label"] is None
    assert _names(api, ds, api.labeler, label="okay") == ["demo_2"]
    assert _names(api, ds, api.labeler, label="good") == []
    assert len(_names(api, ds, api.labeler, unlabeled="true")) == 10 and "demo_1" in _names(
        api, ds, api.labeler, unlabeled="true")
    assert _names(api, ds, api.labeler, sort="label")[:2] == ["demo_2", "demo_0"]  # okay, bad, then unlabeled
    assert sorted(_names(api, ds, api.labeler, "suggested-order", unlabeled="false")) == ["demo_0", "demo_2"]
    order = _get(api, f"/datasets/{ds}/suggested-order", api.labeler, limit=100)["items"]
    assert {d["name"]: d["label"] for d in order} == lena
    counts = {"good": 0, "okay": 1, "bad": 1, "unlabeled": 10, "total": 12}
    assert _get(api, f"/datasets/{ds}/label-counts", api.labeler) == counts
    history = _get(api, f"/datasets/{ds}/demos/demo_0/labels", api.labeler)
    assert [(e["label"], e["labeler"]) for e in history] == [("bad", "lena")]
    suggested = {i["demo"] for i in _get(api, f"/datasets/{ds}/label-next", api.labeler, limit=100)["items"]}
    assert suggested == set(lena) - {"demo_0", "demo_2"}

    # The admin sees the latest label anyone gave, and every act.
    admin = {d["name"]: d["label"] for d in _get(api, f"/datasets/{ds}/demos", api.admin, limit=100)["items"]}
    assert {n: v for n, v in admin.items() if v} == {"demo_0": "bad", "demo_1": "bad", "demo_2": "okay",
                                                     "demo_3": "okay"}
    assert _get(api, f"/datasets/{ds}/label-counts", api.admin) == {"good": 0, "okay": 2, "bad": 2, "unlabeled": 8,
                                                                   "total": 12}
    assert len(_get(api, f"/datasets/{ds}/demos/demo_0/labels", api.admin)) == 2
    assert _names(api, ds, api.admin, label="bad") == ["demo_0", "demo_1"]

    # Undo: demo_0 is the admin's good again, which lena is not shown; her counts lose the undone label.
    batch = api.client.post(f"/api/v1/datasets/{ds}/label-batches", json={"demos": ["demo_0", "demo_1"],
                                                                          "label": "okay"}, headers=api.labeler)
    assert batch.status_code == 200 and batch.json()["counts"] == counts | {"okay": 3, "bad": 0, "unlabeled": 9}
    undone = [api.client.post(f"/api/v1/datasets/{ds}/label-undo", headers=api.labeler).json() for _ in range(5)]
    # the batch (demo_1 is alice's bad again), demo_3's clear and good (alice labeled it since: kept), demo_2's
    # okay, and demo_0's bad: the admin's good again
    assert [u["restored"] for u in undone] == [[{"demo": "demo_0", "label": "bad"}, {"demo": "demo_1", "label": None}],
                                              [], [], [{"demo": "demo_2", "label": None}],
                                              [{"demo": "demo_0", "label": None}]]
    assert [len(u["kept"]) for u in undone] == [0, 1, 1, 0, 0]
    undone = undone[-1]
    assert undone["counts"] == counts | {"okay": 0, "bad": 0, "unlabeled": 12}
    assert _get(api, f"/datasets/{ds}/demos/demo_0", api.admin)["label"] == "good"

    # Not blind: the labeler sees the latest label anyone gave, as the admin does.
    assert api.client.put(f"/api/v1/datasets/{ds}/labeling-settings", json={"blind_labeling": False},
                          headers=api.admin).status_code == 200
    assert _get(api, f"/datasets/{ds}/demos/demo_0", api.labeler)["label"] == "good"
    assert _get(api, f"/datasets/{ds}/label-counts", api.labeler) == _get(api, f"/datasets/{ds}/label-counts",
                                                                          api.admin)


@pytest.mark.parametrize("params", [{"source": "better_operator_1"}, {"filter_key": "better"},
                                    {"sort": "source"}, {"sort": "-source"}])
def test_a_blind_labeler_may_not_filter_or_sort_by_the_file_groups(api: Api, dataset, params) -> None:
    for path in (f"/api/v1/datasets/{dataset['id']}/demos", f"/api/v1/datasets/{dataset['id']}/suggested-order"):
        if path.endswith("suggested-order") and "sort" in params:
            continue  # the order has no sort parameter
        response = api.client.get(path, params=params, headers=api.labeler)
        assert response.status_code == 403, response.text
        assert "labeled blind" in response.json()["detail"]
        assert api.client.get(path, params=params, headers=api.admin).status_code == 200


def test_an_admin_switches_blind_labeling_per_dataset(api: Api, dataset, other_demo_file) -> None:
    ds = dataset["id"]
    other = api.upload(other_demo_file)
    url = f"/api/v1/datasets/{ds}/labeling-settings"
    assert api.client.get(url, headers=api.labeler).json()["blind_labeling"] is True
    refused = api.client.put(url, json={"blind_labeling": False}, headers=api.labeler)
    assert refused.status_code == 403
    assert api.client.put(url, json={"blind_labeling": "sometimes"}, headers=api.admin).status_code == 422
    assert api.client.put(url, json={"blind": False}, headers=api.admin).status_code == 422  # a typo
    switched = api.client.put(url, json={"blind_labeling": False}, headers=api.admin)
    assert switched.status_code == 200, switched.text
    assert switched.json()["blind_labeling"] is False
    demo = _get(api, f"/datasets/{ds}/demos/demo_10", api.labeler)
    assert demo["source"] == "worse_operator_2" and "worse" in demo["filter_keys"]
    assert _get(api, f"/datasets/{ds}/demos", api.labeler, source="worse_operator_2")["total"] == 2
    # The other dataset is still blind.
    _assert_hidden(_get(api, f"/datasets/{other['id']}", api.labeler))
    assert _get(api, f"/datasets/{other['id']}/demos/demo_1", api.labeler)["source"] is None
