"""'Label next': before any ranking, the unlabeled demos spread over the label-free order (its top, bottom and
middle first); after a train job, the unlabeled demos its model is least sure of (mean segment score nearest a GMM
boundary), none of them labeled, all ranked; a blind labeler's "unlabeled" is the demos they have not labeled."""

from __future__ import annotations

from pathlib import Path

from sqlalchemy import func, select

from server.models import IndexedDemo, RankedDemo, RankedSegment
from server.suggestions.label_next import spread_over
from tests.api.conftest import Api
from tests.api.jobtools import SMALL_FILE_KEYS, TINY


def _next(api: Api, dataset_id: int, **params):  # type: ignore[no-untyped-def]
    response = api.client.get(f"/api/v1/datasets/{dataset_id}/label-next", params=params, headers=api.labeler)
    assert response.status_code == 200, response.text
    return response.json()


def test_spread_over_takes_the_top_the_bottom_the_middle_then_the_quarters() -> None:
    order = [f"d{i}" for i in range(9)]  # best first
    assert spread_over(order, set(), 9) == ["d0", "d8", "d4", "d2", "d6", "d1", "d3", "d5", "d7"]
    # Labeling the suggestions and asking again continues the sequence.
    assert spread_over(order, {"d0", "d8", "d4"}, 2) == ["d2", "d6"]
    # A demo labeled out of turn is spread round: the farthest from it (and from each pick) comes first.
    assert spread_over(order, {"d2"}, 3) == ["d8", "d5", "d0"]
    assert spread_over(order, set(order), 3) == [] and spread_over([], set(), 3) == []
    assert spread_over(order, set(), 2) == ["d0", "d8"]


def test_before_any_ranking_unlabeled_demos_spread_over_the_label_free_order(api: Api, demo_file: Path) -> None:
    dataset = api.upload(demo_file)
    order = api.client.get(f"/api/v1/datasets/{dataset['id']}/suggested-order", params={"limit": 100},
                           headers=api.labeler).json()["items"]
    names = [d["name"] for d in order if d["score"] is not None]  # best first
    assert len(names) == 11 and order[-1]["name"] == "demo_1" and order[-1]["score"] is None  # NaN: not scored
    body = _next(api, dataset["id"], limit=4)
    assert body["basis"] == "order" and body["method"] == "sparc" and body["job_id"] is None
    assert body["unlabeled"] == 12 and "spread over the sparc order" in body["note"]
    # Not best first: the top, the bottom, the middle, then a quarter, so the first labels span good to bad.
    assert [i["demo"] for i in body["items"]] == [names[0], names[10], names[5], names[2]]
    assert body["items"][1]["why"] == "sparc rank 11 of 12"
    for demo in names[0], names[10]:  # labeling the suggestions in turn goes on down the same sequence
        api.client.put(f"/api/v1/datasets/{dataset['id']}/demos/{demo}/label", json={"label": "good"},
                       headers=api.labeler)
    after = [i["demo"] for i in _next(api, dataset["id"], limit=100)["items"]]
    assert after[:2] == [names[5], names[2]] and len(after) == 10 and names[0] not in after
    assert after[-1] == "demo_1"  # the demo the order could not score comes last
    jerk = _next(api, dataset["id"], method="jerk", limit=3)
    assert jerk["method"] == "jerk" and jerk["items"][0]["why"].startswith("jerk rank")
    assert api.client.get("/api/v1/datasets/999/label-next", headers=api.labeler).status_code == 404
    assert api.client.get(f"/api/v1/datasets/{dataset['id']}/label-next", params={"limit": 0},
                          headers=api.labeler).status_code == 422


def test_after_a_job_the_demos_the_model_is_least_sure_of(api_running_jobs: Api, demo_file: Path) -> None:
    api = api_running_jobs
    dataset = api.upload(demo_file)
    assert api.client.post(f"/api/v1/datasets/{dataset['id']}/label-imports", json={"filter_key": "familiar_known"},
                           headers=api.admin).status_code == 200
    job = api.client.post("/api/v1/jobs", json={"dataset_id": dataset["id"], "agreement_folds": 0,
                                                "hyperparameters": {**TINY, "obs_keys": SMALL_FILE_KEYS}},
                          headers=api.admin)
    assert job.status_code == 201, job.text
    api.app.state.queue.run_pending()
    state = api.client.get(f"/api/v1/jobs/{job.json()['id']}", headers=api.admin).json()
    assert state["status"] == "succeeded", state
    edges = [b["at"] for b in state["metrics"]["segment_scale"]["boundaries"]]
    assert edges

    body = _next(api, dataset["id"], limit=100)
    assert body["basis"] == "ranking" and body["job_id"] == job.json()["id"]
    names = [i["demo"] for i in body["items"]]
    with api.database.transaction(write=False) as session:
        unlabeled = set(session.scalars(select(IndexedDemo.name).where(IndexedDemo.dataset_id == dataset["id"],
                                                                       IndexedDemo.label.is_(None))))
        ranked = set(session.scalars(select(IndexedDemo.name).join(RankedDemo, RankedDemo.demo_id == IndexedDemo.id)
                                     .where(RankedDemo.job_id == job.json()["id"])))
        means = dict(session.execute(select(IndexedDemo.name, func.avg(RankedSegment.critic))
                                     .join(IndexedDemo, IndexedDemo.id == RankedSegment.demo_id)
                                     .where(RankedSegment.job_id == job.json()["id"]).group_by(IndexedDemo.name)).all())
    assert set(names) <= unlabeled & ranked and names
    # Least sure first: the gap from each demo's mean segment score to the nearest boundary only grows.
    gaps = [min(abs(means[n] - at) for at in edges) for n in names]
    assert gaps == sorted(gaps)
    assert [i["uncertainty"] for i in body["items"]] == sorted((i["uncertainty"] for i in body["items"]), reverse=True)
    assert "GMM boundary" in body["note"] and "ensemble disagreement is not used" in body["note"]

    # Blind labeling covers the job's ranking too: a labeler is sent no source, the admin is.
    ranking = f"/api/v1/jobs/{job.json()['id']}/ranking"
    assert {d["source"] for d in api.client.get(ranking, headers=api.labeler).json()["items"]} == {None}
    assert None not in {d["source"] for d in api.client.get(ranking, headers=api.admin).json()["items"]}

    # Labeling the first suggestion takes it off the list.
    api.client.put(f"/api/v1/datasets/{dataset['id']}/demos/{names[0]}/label", json={"label": "okay"},
                   headers=api.labeler)
    assert names[0] not in [i["demo"] for i in _next(api, dataset["id"], limit=100)["items"]]

    # Another's label is not the blind labeler's: the admin's label of the second stays off lena's ranking and
    # leaves it among her suggestions; the admin's ranking shows it, and drops it from the admin's suggestions.
    api.client.put(f"/api/v1/datasets/{dataset['id']}/demos/{names[1]}/label", json={"label": "good"},
                   headers=api.admin)
    shown = {v: {d["demo"]: d["label"] for d in api.client.get(ranking, params={"limit": 100}, headers=h).json()["items"]}
             for v, h in (("lena", api.labeler), ("root", api.admin))}
    assert (shown["lena"][names[0]], shown["lena"][names[1]]) == ("okay", None)
    assert (shown["root"][names[0]], shown["root"][names[1]]) == ("okay", "good")
    assert names[1] in [i["demo"] for i in _next(api, dataset["id"], limit=100)["items"]]
    admins = api.client.get(f"/api/v1/datasets/{dataset['id']}/label-next", params={"limit": 100}, headers=api.admin)
    assert names[1] not in [i["demo"] for i in admins.json()["items"]]
