"""A ranking you can check, over HTTP on SQLite and PostgreSQL: the ranking's JSON carries one segment scale for
all its demos (the GMM's boundaries in it), the default cut, a sentence on what the score is, and its agreement
with the user's labels (cross-validated with the job) and with the file's quality masks."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.api.conftest import Api, write_demo_file
from tests.api.jobtools import SMALL_FILE_KEYS, TINY
from worker.l2d.agreement import cut_of

SMALL = {**TINY, "obs_keys": SMALL_FILE_KEYS}


@pytest.fixture(scope="module")
def eighteen_demos(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """better demo_0..5, okay demo_6..11, worse demo_12..17; familiar_known the even ones (3 of each)."""
    return write_demo_file(tmp_path_factory.mktemp("files") / "mh18.hdf5", n_demos=18)


def _run(api: Api, body: dict) -> tuple[dict, dict]:
    response = api.client.post("/api/v1/jobs", json=body, headers=api.admin)
    assert response.status_code == 201, response.text
    api.app.state.queue.run_pending()
    job = api.client.get(f"/api/v1/jobs/{response.json()['id']}", headers=api.labeler).json()
    assert job["status"] == "succeeded", job["error"]
    ranking = api.client.get(f"/api/v1/jobs/{job['id']}/ranking", params={"limit": 1000}, headers=api.labeler)
    assert ranking.status_code == 200, ranking.text
    return job, ranking.json()


def _check_figures(figures: dict, demos: int, groups: int) -> None:
    assert (figures["demos"], figures["groups"], len(figures["k"])) == (demos, groups, groups)
    for name in ("roc_auc", "precision_at_k"):
        figure = figures[name]
        assert 0.0 <= figure["low"] <= figure["value"] <= figure["high"] <= 1.0, (name, figure)
    assert figures["interval"] == 0.95


def test_a_ranking_carries_its_scale_cut_meaning_and_agreement(api_running_jobs: Api, eighteen_demos: Path) -> None:
    api = api_running_jobs
    dataset = api.upload(eighteen_demos)
    assert api.client.post(f"/api/v1/datasets/{dataset['id']}/label-imports", json={"filter_key": "familiar_known"},
                           headers=api.admin).status_code == 200
    job, ranking = _run(api, {"dataset_id": dataset["id"], "hyperparameters": SMALL})
    assert job["metrics"]["train_demos"] == 9 and ranking["total"] == 8  # the odd ones; demo_1 has a NaN

    # One scale for every demo's segment plot: it holds every segment score of the ranking and the boundaries.
    scale = ranking["scale"]
    assert [(b["below"], b["above"]) for b in scale["boundaries"]] == [("bad", "okay"), ("okay", "good")]
    assert [b["at"] for b in scale["boundaries"]] == sorted(b["at"] for b in scale["boundaries"])
    assert scale["assignment"] == "monotone" and "standard deviations" in scale["units"]
    critic = []
    for item in ranking["items"]:
        timeline = api.client.get(f"/api/v1/jobs/{job['id']}/demos/{item['demo']}/segments",
                                  headers=api.labeler).json()
        assert timeline["scale"] == scale
        critic += [s["critic"] for s in timeline["segments"]]
    assert scale["low"] == pytest.approx(min(critic + [b["at"] for b in scale["boundaries"]]))
    assert scale["high"] == pytest.approx(max(critic + [b["at"] for b in scale["boundaries"]]))

    # The cut a top-K box starts at: the demos the GMM predicts good, or else the labels' share of them.
    predicted_good = sum(i["predicted_label"] == "good" for i in ranking["items"])
    assert ranking["default_top_k"] == (predicted_good or 3)  # a third of the labels are good: 8 / 3 -> 3
    # The default scoring moves scores off the critic's units (task cues, propagation), and says so.
    assert "mean critic score" in ranking["score_meaning"] and "not in the units" in ranking["score_meaning"]
    assert ranking["score_in_critic_units"] is False

    # Agreement with the labels: 3 folds of the 9 labelled demos (3 of each level, one of each held out per fold).
    checks = ranking["checks"]
    assert checks["labels_folds"] == 3 and checks["labels_note"] == "" and checks["seconds"] > 0
    _check_figures(checks["labels"], demos=9, groups=3)
    cut = ranking["default_top_k"] / ranking["total"]
    assert checks["labels"]["good"] == 3 and checks["labels"]["k"] == [cut_of(3, cut)] * 3
    # ... and with the file's quality masks, over the ranked demos the model did not see (all 8 here).
    _check_figures(checks["masks"], demos=8, groups=1)
    assert checks["masks"]["good"] == 2  # demo_3 and demo_5 (demo_1 is left out: its NaN)
    assert job["metrics"]["checks"] == checks  # the same figures in the job's metrics


def test_the_check_follows_what_the_job_asks(api_running_jobs: Api, eighteen_demos: Path) -> None:
    api = api_running_jobs
    dataset = api.upload(eighteen_demos)
    ds = dataset["id"]
    assert api.client.post(f"/api/v1/datasets/{ds}/label-imports", json={}, headers=api.admin).status_code == 200

    # Off: no folds are fitted, and the ranking says so.
    job, ranking = _run(api, {"dataset_id": ds, "hyperparameters": SMALL, "scope": "all", "agreement_folds": 0})
    assert ranking["checks"]["labels"] is None and "agreement_folds 0" in ranking["checks"]["labels_note"]
    # Every ranked demo was trained on, so none is left to judge against the masks.
    assert ranking["checks"]["masks"] is None and "0 ranked demo(s) not trained on" in ranking["checks"]["masks_note"]

    # A score job with that model on the same file leaves out the demos the model was fitted on as well.
    scored = api.client.post("/api/v1/jobs", json={"kind": "score", "model_job_id": job["id"], "dataset_id": ds},
                             headers=api.admin)
    assert scored.status_code == 201, scored.text
    api.app.state.queue.run_pending()
    checks = api.client.get(f"/api/v1/jobs/{scored.json()['id']}/ranking", headers=api.labeler).json()["checks"]
    assert checks["masks"] is None and "0 ranked demo(s) not trained on" in checks["masks_note"]
    assert f"reuses job {job['id']}'s model" in checks["labels_note"]

    # A label-free method fits nothing: the labelled demos are ranked directly, one group.
    plain = {**SMALL, "task_cues": False, "propagation": 0.0}
    _, ranking = _run(api, {"dataset_id": ds, "hyperparameters": plain, "scope": "all", "agreement_folds": 0})
    assert ranking["score_in_critic_units"] is True
    assert ranking["score_meaning"] == "The score is the mean critic score of the demo's segments (higher is better)."
    _, ranking = _run(api, {"dataset_id": ds, "method": "length", "scope": "all"})
    assert ranking["checks"]["labels_folds"] == 0
    _check_figures(ranking["checks"]["labels"], demos=18, groups=1)  # length reads no obs: demo_1 too
    assert ranking["scale"] is None and "length" in ranking["score_meaning"]

    # Bad requests: one fold is no cross-validation; the bounds; nothing is stored.
    before = api.snapshot()
    for folds, phrase in ((1, "agreement_folds: cross-validation needs at least 2 folds"),
                          (11, "less than or equal to 10"), (-1, "greater than or equal to 0")):
        response = api.client.post("/api/v1/jobs", json={"dataset_id": ds, "agreement_folds": folds,
                                                         "hyperparameters": SMALL},
                                   headers=api.admin)
        assert response.status_code == 422 and phrase in response.text, response.text
    assert api.snapshot() == before


def test_a_job_that_does_not_say_runs_the_folds_of_its_workers_setting(api: Api, eighteen_demos: Path) -> None:
    from server.settings import Settings

    assert api.settings.agreement_folds == 0  # the API tests' setting
    api.run_jobs_here()
    ds = api.upload(eighteen_demos)["id"]
    assert api.client.post(f"/api/v1/datasets/{ds}/label-imports", json={"filter_key": "familiar_known"},
                           headers=api.admin).status_code == 200
    _, ranking = _run(api, {"dataset_id": ds, "hyperparameters": SMALL})
    assert ranking["checks"]["labels"] is None and "agreement_folds 0" in ranking["checks"]["labels_note"]
    with pytest.raises(ValueError, match="at least 2 folds"):
        Settings(_env_file=None, agreement_folds=1)

