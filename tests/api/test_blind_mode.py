"""Blind labeling: a labeler of a blind dataset (the default) is sent no source, operator or filter key, in any
answer, and may not filter or sort by them; an admin sees everything and switches it per dataset."""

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
    assert answers[4][0]["origin"] == "mask" and answers[4][0]["label"] == "bad"
    # The rest of the answers is intact: names, lengths, labels.
    assert answers[3]["name"] == "demo_10" and answers[3]["length"] == 50 and answers[3]["label"] == "bad"
    assert shown["num_demos"] == 12 and shown["label_counts"]["bad"] == 4

    # The admin sees all of it on the same dataset.
    admin_demo = _get(api, f"/datasets/{ds}/demos/demo_10", api.admin)
    assert admin_demo["source"] == "worse_operator_2"
    assert admin_demo["filter_keys"] == ["familiar_known", "worse", "worse_operator_2"]
    admin_set = _get(api, f"/datasets/{ds}", api.admin)
    assert admin_set["hidden"] is False and "better_operator_1" in admin_set["sources"]
    assert _get(api, f"/datasets/{ds}/demos/demo_10/labels", api.admin)[0]["origin"] == "mask:worse"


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
