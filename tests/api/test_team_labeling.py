"""Labeling as a team: batch labels (all or none), undo of the last act, each labeler's own label, agreement
between labelers (Cohen's and Fleiss' kappa), the disagreements, and the consensus rule a train job reads."""

from __future__ import annotations

import pytest
from sklearn.metrics import cohen_kappa_score

from server.labels.agreement import fleiss_kappa
from server.models import Job
from tests.api.conftest import Api


@pytest.fixture
def dataset(api: Api, demo_file) -> dict:
    return api.upload(demo_file)


def _labels(api: Api, dataset: dict) -> dict[str, str | None]:
    items = api.client.get(f"/api/v1/datasets/{dataset['id']}/demos", params={"limit": 100},
                           headers=api.admin).json()["items"]
    return {d["name"]: d["label"] for d in items}


def _batch(api: Api, dataset: dict, demos: list[str], label: str | None, headers: dict):  # type: ignore[no-untyped-def]
    return api.client.post(f"/api/v1/datasets/{dataset['id']}/label-batches", json={"demos": demos, "label": label},
                           headers=headers)


def _undo(api: Api, dataset: dict, headers: dict):  # type: ignore[no-untyped-def]
    return api.client.post(f"/api/v1/datasets/{dataset['id']}/label-undo", headers=headers)


def _put(api: Api, dataset: dict, demo: str, label: str | None, headers: dict) -> None:
    response = api.client.put(f"/api/v1/datasets/{dataset['id']}/demos/{demo}/label", json={"label": label},
                              headers=headers)
    assert response.status_code == 200, response.text


def test_a_batch_labels_every_demo_in_one_act(api: Api, dataset) -> None:
    response = _batch(api, dataset, ["demo_3", "demo_1", "demo_10"], "bad", api.labeler)
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["demos"] == ["demo_3", "demo_1", "demo_10"] and body["label"] == "bad"
    assert body["counts"] == {"good": 0, "okay": 0, "bad": 3, "unlabeled": 9, "total": 12}
    labels = _labels(api, dataset)
    assert [n for n, label in labels.items() if label == "bad"] == ["demo_1", "demo_3", "demo_10"]
    history = api.client.get(f"/api/v1/datasets/{dataset['id']}/demos/demo_1/labels", headers=api.labeler).json()
    assert [(e["label"], e["labeler"]) for e in history] == [("bad", "lena")]


@pytest.mark.parametrize("demos, code, phrase", [
    (["demo_2", "demo_99", "nope"], 422, "has no demo demo_99, nope; nothing was labeled"),
    (["demo_2", "demo_2"], 422, "named more than once: demo_2"),
    (["demo_2", "demo\x003"], 422, "must not contain a NUL character"),
    ([], 422, "demos"),
    ("demo_2", 422, "demos"),
])
def test_a_bad_batch_labels_nothing(api: Api, dataset, demos, code, phrase) -> None:
    _put(api, dataset, "demo_2", "okay", api.labeler)
    before = api.snapshot()
    response = _batch(api, dataset, demos, "good", api.labeler)
    assert response.status_code == code, response.text
    assert phrase in str(response.json()["detail"])
    assert api.snapshot() == before
    assert _labels(api, dataset)["demo_2"] == "okay"
    assert api.client.post("/api/v1/datasets/999/label-batches", json={"demos": ["demo_2"], "label": "good"},
                           headers=api.labeler).status_code == 404


def test_undo_takes_back_the_last_act_whole_and_then_the_one_before(api: Api, dataset) -> None:
    _put(api, dataset, "demo_1", "okay", api.labeler)
    _put(api, dataset, "demo_2", "good", api.admin)  # another labeler's label before the batch
    assert _batch(api, dataset, ["demo_1", "demo_2", "demo_5"], "bad", api.labeler).status_code == 200
    undone = _undo(api, dataset, api.labeler)
    assert undone.status_code == 200, undone.text
    body = undone.json()
    assert body["undid_kind"] == "batch"
    # demo_2 has the admin's good again, which lena, labeling blind, is not shown: hers is none
    assert {r["demo"]: r["label"] for r in body["restored"]} == {"demo_1": "okay", "demo_2": None, "demo_5": None}
    assert body["kept"] == []
    labels = _labels(api, dataset)
    assert (labels["demo_1"], labels["demo_2"], labels["demo_5"]) == ("okay", "good", None)
    # Nothing lost: the history has the batch and its undo.
    history = api.client.get(f"/api/v1/datasets/{dataset['id']}/demos/demo_1/labels", headers=api.labeler).json()
    assert [(e["label"], e["origin"]) for e in history] == [("okay", "api"), ("bad", "api"), ("okay", "undo")]
    # Again: the single label before it.
    again = _undo(api, dataset, api.labeler).json()
    assert again["undid_kind"] == "label" and again["restored"] == [{"demo": "demo_1", "label": None}]
    assert _labels(api, dataset)["demo_1"] is None
    # Then nothing of lena's is left; the admin's label stands.
    nothing = _undo(api, dataset, api.labeler)
    assert nothing.status_code == 409 and "nothing to undo" in nothing.json()["detail"]
    assert _labels(api, dataset)["demo_2"] == "good"


def test_undo_keeps_a_label_someone_else_gave_since(api: Api, dataset) -> None:
    assert _batch(api, dataset, ["demo_4", "demo_6"], "good", api.labeler).status_code == 200
    _put(api, dataset, "demo_6", "bad", api.admin)
    body = _undo(api, dataset, api.labeler).json()
    assert body["restored"] == [{"demo": "demo_4", "label": None}]
    assert body["kept"] == [{"demo": "demo_6", "labeler": "root"}]
    assert _labels(api, dataset)["demo_6"] == "bad"


def test_an_import_is_undone_whole(api: Api, dataset) -> None:
    _put(api, dataset, "demo_0", "bad", api.admin)
    assert api.client.post(f"/api/v1/datasets/{dataset['id']}/label-imports", json={},
                           headers=api.admin).status_code == 200
    body = _undo(api, dataset, api.admin).json()
    assert body["undid_kind"] == "import" and len(body["restored"]) == 12
    labels = _labels(api, dataset)
    assert labels["demo_0"] == "bad" and [n for n, v in labels.items() if v] == ["demo_0"]


def _agreement(api: Api, dataset: dict) -> dict:
    response = api.client.get(f"/api/v1/datasets/{dataset['id']}/label-agreement", headers=api.labeler)
    assert response.status_code == 200, response.text
    return response.json()


def test_each_labeler_keeps_a_label_and_their_agreement_is_measured(api: Api, dataset) -> None:
    alice, bob, cara = api.token("alice", "labeler"), api.token("bob", "labeler"), api.token("cara", "labeler")
    a = ["good", "good", "okay", "bad", "bad", "okay", "good", "bad"]
    b = ["good", "okay", "okay", "bad", "good", "okay", "good", "bad"]
    c = ["good", "good", "okay", "bad", "bad", "bad", "okay", "bad"]
    demos = [f"demo_{i}" for i in range(8)]
    for headers, labels in ((alice, a), (bob, b), (cara, c)):
        for demo, label in zip(demos, labels, strict=True):
            _put(api, dataset, demo, label, headers)
    _put(api, dataset, "demo_9", "okay", alice)  # alice alone: in no pair's count
    _put(api, dataset, "demo_10", "good", bob)
    _put(api, dataset, "demo_10", None, bob)  # bob took his label back: he has none for demo_10

    found = _agreement(api, dataset)
    assert found["labelers"] == [{"name": "alice", "labeled": 9}, {"name": "bob", "labeled": 8},
                                 {"name": "cara", "labeled": 8}]
    pairs = {tuple(p["labelers"]): p for p in found["pairs"]}
    assert pairs[("alice", "bob")]["demos"] == 8
    assert pairs[("alice", "bob")]["agreement"] == pytest.approx(6 / 8)
    assert pairs[("alice", "bob")]["cohen_kappa"] == pytest.approx(cohen_kappa_score(a, b), abs=1e-6)
    assert pairs[("bob", "cara")]["cohen_kappa"] == pytest.approx(cohen_kappa_score(b, c), abs=1e-6)
    group = found["all_labelers"]
    assert group["labelers"] == ["alice", "bob", "cara"] and group["demos"] == 8
    assert group["fleiss_kappa"] == pytest.approx(fleiss_kappa([list(t) for t in zip(a, b, c, strict=True)]))
    disagreeing = {d["demo"]: d for d in found["disagreements"]}
    assert sorted(disagreeing, key=lambda n: int(n.split("_")[1])) == ["demo_1", "demo_4", "demo_5", "demo_6"]
    assert disagreeing["demo_5"]["labels"] == {"alice": "okay", "bob": "okay", "cara": "bad"}
    assert disagreeing["demo_5"]["consensus"] == "bad"  # latest: cara labeled last
    assert found["disagreements_total"] == 4 and found["label_consensus"] == "latest"


def test_fleiss_kappa_by_hand() -> None:
    """The formula on tables small enough to work out by hand."""
    assert fleiss_kappa([["good", "good"], ["bad", "bad"], ["okay", "okay"]]) == pytest.approx(1.0)
    # 3 raters, 4 demos: label shares 5/12 good, 2/12 okay, 5/12 bad, so chance agreement Pe = 54/144; each
    # demo's agreement 1, 1/3, 1/3, 1, so P = 2/3; kappa = (P - Pe) / (1 - Pe) = 42/90.
    rows = [["good"] * 3, ["good", "okay", "okay"], ["bad", "bad", "good"], ["bad"] * 3]
    assert fleiss_kappa(rows) == pytest.approx(42 / 90, abs=1e-6)
    assert fleiss_kappa([["good", "good"], ["good", "good"]]) is None  # chance agreement total: undefined


@pytest.mark.parametrize("rule, expected", [
    ("latest", {"demo_0": "good", "demo_1": "bad", "demo_2": "okay", "demo_3": "bad"}),
    ("majority", {"demo_0": "good", "demo_1": "good", "demo_3": "bad"}),
    ("unanimous", {"demo_0": "good", "demo_3": "bad"}),
])
def test_a_train_job_reads_the_labels_by_the_datasets_consensus_rule(api: Api, dataset, rule, expected) -> None:
    alice, bob = api.token("alice", "labeler"), api.token("bob", "labeler")
    for headers, labels in ((alice, {"demo_0": "good", "demo_1": "good", "demo_2": "good", "demo_3": "bad"}),
                            (bob, {"demo_0": "good", "demo_1": "good", "demo_2": "bad"}),
                            (api.labeler, {"demo_1": "bad", "demo_2": "okay"})):
        for demo, label in labels.items():
            _put(api, dataset, demo, label, headers)
    settings = api.client.put(f"/api/v1/datasets/{dataset['id']}/labeling-settings", json={"label_consensus": rule},
                              headers=api.admin)
    assert settings.status_code == 200, settings.text
    assert settings.json()["label_consensus"] == rule
    assert _agreement(api, dataset)["training_demos"] == len(expected)
    job = api.client.post("/api/v1/jobs", json={"dataset_id": dataset["id"], "method": "sparc", "agreement_folds": 0},
                          headers=api.admin)
    assert job.status_code == 201, job.text
    with api.database.transaction(write=False) as session:
        assert session.get(Job, job.json()["id"]).parameters["labels"] == expected


def test_a_bad_consensus_rule_is_refused(api: Api, dataset) -> None:
    url = f"/api/v1/datasets/{dataset['id']}/labeling-settings"
    response = api.client.put(url, json={"label_consensus": "loudest"}, headers=api.admin)
    assert response.status_code == 422 and "latest" in response.text
    assert api.client.get(url, headers=api.labeler).json()["label_consensus"] == "latest"
