"""Jobs, rankings, timelines and exports over HTTP, on SQLite and PostgreSQL, with the real SQLite queue run in
the test process (queue.run_pending), and the job row's life: atomic claims, stale reclaims, cancel, shutdown."""

from __future__ import annotations

import json
import multiprocessing
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path

import numpy as np
import pytest
import sqlalchemy as sa

from server.jobs import store
from server.jobs.consumer import Sweeper
from server.jobs.queue import JobQueue
from server.jobs.runner import JobRunner, output_prefix
from server.models import Dataset, Job, JobKind, RankedDemo, RankedSegment, utcnow
from tests.api.conftest import Api, make_settings, start_api
from tests.api.jobtools import (
    SMALL_FILE_KEYS,
    TINY,
    Background,
    ScoreRow,
    TimelineRow,
    check_mask_export,
    check_subset_export,
    check_verdicts,
    wait_for,
)
from worker.demofile import DemoWriter

SMALL = {**TINY, "obs_keys": SMALL_FILE_KEYS}
# Long enough to be caught running; small batches make each step quick, so it stops soon after a cancel.
LONG = {**SMALL, "contrastive_steps": 5000, "batch_size": 8, "ensemble_size": 2, "ensemble_processes": 2}


@dataclass
class Jobs:
    api: Api
    queue: JobQueue
    runner: JobRunner

    def get(self, path: str, headers: dict[str, str] | None = None, **kwargs):  # type: ignore[no-untyped-def]
        return self.api.client.get(f"/api/v1{path}", headers={**self.api.labeler, **(headers or {})}, **kwargs)

    def post(self, path: str, body: dict | None = None, **kwargs):  # type: ignore[no-untyped-def]
        return self.api.client.post(f"/api/v1{path}", json=body, headers=self.api.admin, **kwargs)

    def job(self, job_id: int) -> dict:
        response = self.get(f"/jobs/{job_id}")
        assert response.status_code == 200, response.text
        return response.json()

    def submit(self, body: dict) -> dict:
        response = self.post("/jobs", body)
        assert response.status_code == 201, response.text
        return response.json()

    def export(self, body: dict) -> dict:
        response = self.post("/exports", body)
        assert response.status_code == 201, response.text
        return response.json()

    def blob_keys(self, prefix: str = "jobs/") -> list[str]:
        return self.api.app.state.blobs.keys(prefix)


@pytest.fixture
def jobs(tmp_path: Path, database_url: str) -> Iterator[Jobs]:
    # Recordings of rankings are tested in test_recordings.py; here they would only add jobs to count.
    api = start_api(make_settings(tmp_path, database_url, job_heartbeat_seconds=0.1, record_rankings=False))
    queue = api.app.state.queue
    runner = JobRunner(api.database, api.app.state.blobs, api.settings, enqueue=queue.enqueue)
    queue.bind(runner)
    yield Jobs(api, queue, runner)
    api.client.close()
    api.database.dispose()


def _labeled(jobs: Jobs, path: Path, filter_key: str = "familiar_known") -> dict:
    dataset = jobs.api.upload(path)
    response = jobs.post(f"/datasets/{dataset['id']}/label-imports", {"filter_key": filter_key})
    assert response.status_code == 200, response.text
    return dataset


def _events(text: str) -> list[tuple[str, dict]]:
    found = []
    for block in text.split("\n\n"):
        lines = dict(line.split(": ", 1) for line in block.splitlines() if ": " in line and not line.startswith(":"))
        if "event" in lines:
            found.append((lines["event"], json.loads(lines["data"])))
    return found


def _download(jobs: Jobs, export: dict, tmp_path: Path) -> Path:
    response = jobs.get(f"/exports/{export['id']}/download")
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "application/x-hdf5"
    assert int(response.headers["content-length"]) == len(response.content) == jobs.get(
        f"/exports/{export['id']}").json()["size_bytes"]
    path = tmp_path / f"export{export['id']}.hdf5"
    path.write_bytes(response.content)
    return path


def test_a_jobs_status_and_the_job_list_read_its_summary_not_its_parameters(jobs: Jobs, demo_file: Path) -> None:
    """A ranking of 10,000 demos holds 140 KB of parameters (its label snapshot, the demos it ranks); the job's
    status, which a page polls, and the job list show them counted, from the summary stored with them."""
    dataset = _labeled(jobs, demo_file)
    job = jobs.submit({"dataset_id": dataset["id"], "hyperparameters": SMALL})
    statements: list[str] = []

    def keep(conn, cursor, statement, parameters, context, executemany) -> None:  # type: ignore[no-untyped-def]
        statements.append(statement)

    sa.event.listen(jobs.api.database.engine, "before_cursor_execute", keep)
    try:
        shown = jobs.job(job["id"])
        [listed] = jobs.get("/jobs").json()["items"]
    finally:
        sa.event.remove(jobs.api.database.engine, "before_cursor_execute", keep)
    assert shown == listed == job
    assert (shown["label_counts"], shown["demos_to_rank"], shown["scope"]) == (
        {"bad": 2, "good": 2, "okay": 2}, 6, "unlabeled")
    assert shown["config"]["critic_steps"] == TINY["critic_steps"] and shown["hyperparameters"] == SMALL
    reads = [s for s in statements if "FROM jobs" in s]
    assert reads and not any("jobs.parameters" in s for s in reads), reads


def test_train_rank_timelines_score_and_export(jobs: Jobs, demo_file: Path, other_demo_file: Path,
                                               tmp_path: Path) -> None:
    # familiar_known: two demos of each level; the odd demos unlabeled, and demo_1 has a NaN in its positions.
    dataset = _labeled(jobs, demo_file)
    other = jobs.api.upload(other_demo_file)
    job = jobs.submit({"dataset_id": dataset["id"], "hyperparameters": SMALL})
    assert (job["status"], job["scope"], job["label_counts"], job["demos_to_rank"]) == (
        "queued", "unlabeled", {"bad": 2, "good": 2, "okay": 2}, 6)
    assert job["config"]["critic_steps"] == TINY["critic_steps"] and job["config"]["seed"] == 0
    assert jobs.queue.pending() == 1  # enqueued once the request committed

    # The labels were read at submit time: a label set now changes neither what trains nor what is ranked.
    assert jobs.api.client.put(f"/api/v1/datasets/{dataset['id']}/demos/demo_3/label", json={"label": "good"},
                               headers=jobs.api.labeler).status_code == 200
    queued = jobs.get(f"/jobs/{job['id']}/ranking")
    assert queued.status_code == 409 and "queued" in queued.json()["detail"]
    refused = jobs.api.client.delete(f"/api/v1/datasets/{dataset['id']}", headers=jobs.api.admin)
    assert refused.status_code == 409 and f"job {job['id']} (train, queued)" in refused.json()["detail"]

    # Run it while a client follows its progress events.
    worker = Background(jobs.queue.run_pending)
    with jobs.api.client.stream("GET", f"/api/v1/jobs/{job['id']}/events", headers=jobs.api.labeler) as stream:
        assert stream.headers["content-type"].startswith("text/event-stream")
        events = _events("".join(stream.iter_text()))
    worker.join()
    assert events[-1][0] == "end" and events[-1][1]["status"] == "succeeded", events[-1][1].get("error")
    assert all(name == "progress" for name, _ in events[:-1])
    progress = [data["progress"] for _, data in events]
    assert progress == sorted(progress) and progress[-1] == 1.0

    done = jobs.job(job["id"])
    assert (done["status"], done["progress"], done["attempts"], done["error"]) == ("succeeded", 1.0, 1, None)
    assert done["label_counts"] == {"bad": 2, "good": 2, "okay": 2}
    metrics = done["metrics"]
    assert (metrics["train_demos"], metrics["ranked_demos"]) == (6, 5)
    assert metrics["skipped_demos"] == {"demo_1": "non-finite values in obs/robot0_eef_pos"}
    assert done["output_bytes"] == metrics["model_bytes"] > 0
    [model_key] = jobs.blob_keys(f"jobs/{job['id']}/")
    assert model_key.endswith("/model.tar")

    ranking = jobs.get(f"/jobs/{job['id']}/ranking").json()
    items = ranking["items"]
    assert ranking["total"] == 5 and ranking["method"] == "l2d"
    assert sorted(i["demo"] for i in items) == sorted(f"demo_{n}" for n in (3, 5, 7, 9, 11))
    assert [i["rank"] for i in items] == list(range(1, 6))
    assert [i["score"] for i in items] == sorted((i["score"] for i in items), reverse=True)
    assert all(0 <= i["fraction_good"] <= 1 and i["predicted_label"] in ("good", "okay", "bad") for i in items)
    assert {i["demo"]: i["label"] for i in items}["demo_3"] == "good"  # the current human label, shown
    page = jobs.get(f"/jobs/{job['id']}/ranking", params={"offset": 2, "limit": 2}).json()
    assert [i["rank"] for i in page["items"]] == [3, 4] and page["total"] == 5
    assert [i["rank"] for i in jobs.get(f"/jobs/{job['id']}/ranking", params={"sort": "-rank"}).json()["items"]] \
        == [5, 4, 3, 2, 1]
    for sort, offset, limit, ranks in (("-rank", 1, 2, [4, 3]), ("-rank", 3, 5, [2, 1]), ("rank", 4, 5, [5]),
                                       ("rank", 5, 2, []), ("-rank", 7, 2, [])):  # pages in rank order are ranges
        page = jobs.get(f"/jobs/{job['id']}/ranking", params={"sort": sort, "offset": offset, "limit": limit}).json()
        assert ([i["rank"] for i in page["items"]], page["total"]) == (ranks, 5), (sort, offset, limit)
    by_name = jobs.get(f"/jobs/{job['id']}/ranking", params={"sort": "name"}).json()["items"]
    assert [i["demo"] for i in by_name] == [f"demo_{n}" for n in (3, 5, 7, 9, 11)]
    # A page past the first, sorted by a ranking column and by a demo's own: the page's ranks, then their rows.
    page = jobs.get(f"/jobs/{job['id']}/ranking", params={"sort": "-name", "offset": 1, "limit": 2}).json()
    assert [i["demo"] for i in page["items"]] == ["demo_9", "demo_7"] and page["total"] == 5
    page = jobs.get(f"/jobs/{job['id']}/ranking", params={"sort": "score", "offset": 1, "limit": 3}).json()
    assert [i["rank"] for i in page["items"]] == [4, 3, 2]
    assert jobs.get(f"/jobs/{job['id']}/ranking", params={"sort": "label"}).status_code == 422

    # Per-segment scores of every ranked demo: the timeline issue 6 builds recordings from.
    total_segments = 0
    for item in items:
        timeline = jobs.get(f"/jobs/{job['id']}/demos/{item['demo']}/segments").json()
        segments = timeline["segments"]
        assert (timeline["rank"], timeline["score"]) == (item["rank"], item["score"])
        assert segments and [s["index"] for s in segments] == list(range(len(segments)))
        assert all(0 <= s["start"] < s["end"] <= timeline["length"] for s in segments)
        assert all(s["component"] in ("good", "okay", "bad") for s in segments)
        good = sum(s["component"] == "good" for s in segments) / len(segments)
        assert abs(good - item["fraction_good"]) < 1e-9
        total_segments += len(segments)
    assert total_segments == metrics["segments"]
    for demo, phrase in (("demo_0", "not in job"), ("demo_1", "not in job"), ("demo_99", "not in job")):
        missing = jobs.get(f"/jobs/{job['id']}/demos/{demo}/segments")
        assert missing.status_code == 404 and phrase in missing.json()["detail"]

    # The trained model scores another dataset without training again.
    scored = jobs.submit({"kind": "score", "model_job_id": job["id"], "dataset_id": other["id"]})
    assert (scored["scope"], scored["demos_to_rank"], scored["method"]) == ("all", 6, "l2d")
    jobs.queue.run_pending()
    scored = jobs.job(scored["id"])
    assert scored["status"] == "succeeded", scored["error"]
    assert scored["output_bytes"] is None and scored["metrics"]["ranked_demos"] == 5
    assert list(scored["metrics"]["skipped_demos"]) == ["demo_1"]
    assert jobs.get(f"/jobs/{scored['id']}/ranking").json()["total"] == 5
    assert jobs.get(f"/jobs/{scored['id']}/demos/demo_0/segments").json()["segments"]

    # Exports: the top 3 as a subset, a list as a mask, everything from a minimum score.
    best = [i["demo"] for i in items]
    top = jobs.export({"job_id": job["id"], "top_k": 3})
    assert (top["status"], top["demos"], top["mode"], top["download_url"]) == ("queued", best[:3], "subset", None)
    early = jobs.get(f"/exports/{top['id']}/download")
    assert early.status_code == 409 and "queued" in early.json()["detail"]
    listed = jobs.export({"job_id": job["id"], "demos": ["demo_4", "demo_1"], "mode": "mask"})
    threshold = items[1]["score"]
    above = jobs.export({"job_id": job["id"], "min_score": threshold})
    assert above["demos"] == [i["demo"] for i in items if i["score"] >= threshold]
    jobs.queue.run_pending()
    for export in (top, listed, above):
        export.update(jobs.get(f"/exports/{export['id']}").json())
        assert export["status"] == "succeeded", export["error"]
        assert export["download_url"] == f"/api/v1/exports/{export['id']}/download"
    check_subset_export(_download(jobs, top, tmp_path), demo_file, best[:3])
    check_mask_export(_download(jobs, listed, tmp_path), demo_file, ["demo_4", "demo_1"])
    check_subset_export(_download(jobs, above, tmp_path), demo_file, above["demos"])
    # Each file says what chose its demos: every chosen demo its rank, score and predicted label, the file the
    # ranking job, the dataset's hash, the method and its config.
    record = check_verdicts(tmp_path / f"export{top['id']}.hdf5", items, best[:3])
    assert {k: record[k] for k in ("written_by", "export_job", "ranking_job", "ranking_kind", "model_job",
                                   "method", "config", "dataset")} == {
        "written_by": "export job", "export_job": top["id"], "ranking_job": job["id"], "ranking_kind": "train",
        "model_job": job["id"], "method": "l2d", "config": done["config"],
        "dataset": {"id": dataset["id"], "name": dataset["name"], "sha256": dataset["sha256"]}}
    assert record["selection"] == {"rule": {"top_k": 3}, "mode": "subset", "filter_key": "discern_selected",
                                   "demos": 3}
    assert record["discern_version"] and record["written_at"]
    # demo_4 trained (scope "unlabeled" ranks the others) and demo_1 was skipped: neither has a place to record
    mask_record = check_verdicts(tmp_path / f"export{listed['id']}.hdf5", items, ["demo_4", "demo_1"])
    assert mask_record["selection"]["rule"] == {"demos": 2} and mask_record["selection"]["mode"] == "mask"
    assert check_verdicts(tmp_path / f"export{above['id']}.hdf5", items, above["demos"])["selection"]["rule"] == {
        "min_score": threshold}
    # A score job's ranking names the train job whose model it used.
    from_score = jobs.export({"job_id": scored["id"], "top_k": 2})
    jobs.queue.run_pending()
    from_score.update(jobs.get(f"/exports/{from_score['id']}").json())
    scored_items = jobs.get(f"/jobs/{scored['id']}/ranking").json()["items"]
    record = check_verdicts(_download(jobs, from_score, tmp_path), scored_items, from_score["demos"])
    assert (record["ranking_job"], record["ranking_kind"], record["model_job"], record["dataset"]["sha256"]) == (
        scored["id"], "score", job["id"], other["sha256"])
    assert {e["id"] for e in jobs.get("/exports", params={"job_id": job["id"]}).json()["items"]} == {
        top["id"], listed["id"], above["id"]}

    # Byte ranges, for resumable downloads.
    url = f"/exports/{top['id']}/download"
    whole = jobs.get(url).content
    size = len(whole)
    for header, span in (("bytes=0-99", (0, 100)), ("bytes=-50", (size - 50, size)), ("bytes=100-", (100, size)),
                         (f"bytes={size - 10}-{size + 500}", (size - 10, size))):
        part = jobs.get(url, headers={"Range": header})
        assert part.status_code == 206, header
        assert part.content == whole[span[0]:span[1]]
        assert part.headers["content-range"] == f"bytes {span[0]}-{span[1] - 1}/{size}"
        assert int(part.headers["content-length"]) == span[1] - span[0]
    for ignored in ("bytes=0-1,5-6", "items=0-5", "bytes=9-3"):
        assert jobs.get(url, headers={"Range": ignored}).content == whole
    assert jobs.get(url, headers={"Range": "bytes=0-9", "If-Range": '"stale"'}).status_code == 200
    beyond = jobs.get(url, headers={"Range": f"bytes={size}-"})
    assert beyond.status_code == 416 and beyond.headers["content-range"] == f"bytes */{size}"
    head = jobs.api.client.head(f"/api/v1{url}", headers=jobs.api.labeler)
    assert head.status_code == 200 and int(head.headers["content-length"]) == size and head.content == b""

    # Bad export requests that need a finished ranking.
    before = jobs.api.snapshot()
    for body, phrase in (
        ({"job_id": job["id"], "demos": ["demo_1", "demo_77", "demo_78"]}, "has no demos demo_77, demo_78"),
        ({"job_id": job["id"], "demos": ["demo_1", "demo_1"]}, "listed more than once: demo_1"),
        ({"job_id": job["id"], "min_score": 2.0}, "no demo of job"),
        ({"job_id": top["id"], "top_k": 1}, "is an export job"),
    ):
        response = jobs.post("/exports", body)
        assert response.status_code == 422 and phrase in response.json()["detail"], (body, response.text)
    assert jobs.api.snapshot() == before and jobs.queue.pending() == 0

    # Deleting the dataset takes its jobs along, with their models and files; the score job of the other
    # dataset stays (without its model job).
    assert jobs.api.client.delete(f"/api/v1/datasets/{dataset['id']}", headers=jobs.api.admin).status_code == 204
    for gone in (job, top, listed, above):
        assert jobs.get(f"/jobs/{gone['id']}").status_code == 404
    assert [key for key in jobs.blob_keys() if not key.startswith(f"jobs/{from_score['id']}/")] == []
    assert jobs.job(scored["id"])["parent_job_id"] is None
    assert jobs.get(f"/jobs/{scored['id']}/ranking").json()["total"] == 5


def test_a_ranking_job_puts_each_ranked_segment_through_the_critic_once(jobs: Jobs, demo_file: Path,
                                                                        monkeypatch: pytest.MonkeyPatch) -> None:
    """Its scores and its stored timelines come from one pass: counting the segments the trained (or loaded)
    critic scores while the job ranks, a second pass for the timelines would double them."""
    from worker.l2d.pipeline import L2D

    scored: list[int] = []

    def count(model: L2D) -> L2D:
        for member in model.members:
            member.critic.register_forward_hook(lambda module, inputs, output: scored.append(len(output)))
        return model

    fit, load = L2D.fit, L2D.load.__func__  # type: ignore[attr-defined]
    monkeypatch.setattr(L2D, "fit", lambda self, *args, **kwargs: count(fit(self, *args, **kwargs)))
    monkeypatch.setattr(L2D, "load", classmethod(lambda cls, *args, **kwargs: count(load(cls, *args, **kwargs))))

    def run(body: dict) -> dict:
        scored.clear()
        job = jobs.submit(body)
        jobs.queue.run_pending()
        done = jobs.job(job["id"])
        assert done["status"] == "succeeded", done["error"]
        assert done["metrics"]["segments"] > 0 and sum(scored) == done["metrics"]["segments"]
        return done

    dataset = _labeled(jobs, demo_file)
    trained = run({"dataset_id": dataset["id"], "hyperparameters": SMALL})
    run({"kind": "score", "model_job_id": trained["id"], "dataset_id": dataset["id"]})  # with the saved model


def test_train_on_one_dataset_rank_another_with_the_preference_baseline(jobs: Jobs, demo_file: Path,
                                                                        other_demo_file: Path) -> None:
    dataset = _labeled(jobs, demo_file)
    other = jobs.api.upload(other_demo_file)
    job = jobs.submit({"dataset_id": dataset["id"], "target_dataset_id": other["id"], "method": "preference",
                       "hyperparameters": SMALL})
    assert (job["scope"], job["demos_to_rank"], job["target_dataset_id"]) == ("all", 6, other["id"])
    jobs.queue.run_pending()
    done = jobs.job(job["id"])
    assert (done["status"], done["method"]) == ("succeeded", "preference"), done["error"]
    ranking = jobs.get(f"/jobs/{job['id']}/ranking").json()
    assert ranking["dataset_id"] == other["id"] and ranking["method"] == "preference"
    assert sorted(i["demo"] for i in ranking["items"]) == [f"demo_{n}" for n in (0, 2, 3, 4, 5)]  # demo_1: NaN
    # Its saved model (a preference model, loaded by the method it records) scores the training dataset.
    scored = jobs.submit({"kind": "score", "model_job_id": job["id"], "dataset_id": dataset["id"],
                          "scope": "unlabeled"})
    jobs.queue.run_pending()
    assert jobs.job(scored["id"])["status"] == "succeeded"
    assert jobs.get(f"/jobs/{scored['id']}/ranking").json()["total"] == 5
    deleted = jobs.api.client.delete(f"/api/v1/datasets/{other['id']}", headers=jobs.api.admin)
    assert deleted.status_code == 204  # nothing runs any more; the train job that ranked it goes with it
    assert jobs.get(f"/jobs/{job['id']}").status_code == 404
    assert jobs.job(scored["id"])["parent_job_id"] is None


def test_a_train_job_with_a_label_free_method_ranks_a_dataset_no_one_has_labeled(
        jobs: Jobs, demo_file: Path, other_demo_file: Path, tmp_path: Path) -> None:
    dataset = jobs.api.upload(demo_file)  # no labels at all
    other = jobs.api.upload(other_demo_file)
    job = jobs.submit({"dataset_id": dataset["id"], "method": "sparc"})
    assert (job["method"], job["scope"], job["label_counts"], job["demos_to_rank"], job["config"]) == (
        "sparc", "unlabeled", {}, 12, None)
    jobs.queue.run_pending()
    done = jobs.job(job["id"])
    assert done["status"] == "succeeded", done["error"]
    assert done["output_bytes"] is None and jobs.blob_keys(f"jobs/{job['id']}/") == []  # no model is kept
    metrics = done["metrics"]
    assert (metrics["train_demos"], metrics["ranked_demos"], metrics["segments"]) == (0, 11, 0)
    assert list(metrics["skipped_demos"]) == ["demo_1"]  # the NaN in its positions

    # The same order as the dataset's suggested order by the same method.
    ranking = jobs.get(f"/jobs/{job['id']}/ranking", params={"limit": 1000}).json()
    suggested = jobs.get(f"/datasets/{dataset['id']}/suggested-order", params={"method": "sparc"}).json()
    assert ranking["method"] == "sparc"
    assert [(i["demo"], i["score"]) for i in ranking["items"]] == [
        (i["name"], i["score"]) for i in suggested["items"] if i["score"] is not None]
    assert all(i["fraction_good"] is None and i["predicted_label"] is None for i in ranking["items"])

    # It ranks another dataset too, and its ranking exports like any other.
    cross = jobs.submit({"dataset_id": dataset["id"], "target_dataset_id": other["id"], "method": "psd"})
    assert (cross["scope"], cross["demos_to_rank"]) == ("all", 6)
    jobs.queue.run_pending()
    assert jobs.job(cross["id"])["status"] == "succeeded"
    assert jobs.get(f"/jobs/{cross['id']}/ranking").json()["dataset_id"] == other["id"]
    top = jobs.export({"job_id": job["id"], "top_k": 3})
    jobs.queue.run_pending()
    best = [i["demo"] for i in ranking["items"][:3]]
    exported = _download(jobs, {**top, **jobs.get(f"/exports/{top['id']}").json()}, tmp_path)
    check_subset_export(exported, demo_file, best)
    record = check_verdicts(exported, ranking["items"], best)  # rank and score; sparc predicts no label
    assert (record["method"], record["config"], record["model_job"]) == ("sparc", None, None)

    # What a label-free train job does not take, and what it does not give: a model for a score job.
    before = jobs.api.snapshot()
    for body, phrase in (
        ({"kind": "score", "dataset_id": other["id"], "model_job_id": job["id"]},
         f"job {job['id']} ranked with sparc, which needs no labels and keeps no model"),
        ({"dataset_id": dataset["id"], "method": "jerk", "hyperparameters": {"seed": 1}},
         "hyperparameters: jerk needs no labels and has no hyperparameters"),
        ({"dataset_id": dataset["id"], "method": "smoothness"}, "jobs train one of: l2d, preference, sparc, jerk"),
    ):
        response = jobs.post("/jobs", body)
        assert response.status_code == 422 and phrase in response.json()["detail"], response.text
    assert jobs.api.snapshot() == before


def test_a_label_free_train_job_needs_the_key_its_method_reads(jobs: Jobs, tmp_path: Path) -> None:
    path = tmp_path / "no_eef.hdf5"
    with DemoWriter(path, {"env_name": "Lift", "type": 1, "env_kwargs": {}}) as writer:
        for steps in (10, 12):
            writer.add_demo({"object": np.zeros((steps, 4))}, np.zeros((steps, 7)))
    dataset = jobs.api.upload(path)
    refused = jobs.post("/jobs", {"dataset_id": dataset["id"], "method": "sparc"})
    assert refused.status_code == 422
    assert "lacks the obs keys sparc reads: robot0_eef_pos; it has: object" in refused.json()["detail"]
    by_length = jobs.submit({"dataset_id": dataset["id"], "method": "length", "scope": "all"})  # reads no obs
    jobs.queue.run_pending()
    assert jobs.job(by_length["id"])["status"] == "succeeded"
    assert [i["demo"] for i in jobs.get(f"/jobs/{by_length['id']}/ranking").json()["items"]] == ["demo_0", "demo_1"]


def test_bad_job_requests_change_nothing(jobs: Jobs, demo_file: Path) -> None:
    dataset = _labeled(jobs, demo_file)
    queued = jobs.submit({"dataset_id": dataset["id"], "hyperparameters": SMALL})
    jobs.queue.huey.flush()  # keep it queued in SQL only, so nothing runs below
    ds = dataset["id"]
    before = jobs.api.snapshot()
    cases = [
        ({"dataset_id": 999}, 422, "dataset_id: no dataset with id 999"),
        ({"dataset_id": ds, "hyperparameters": {**SMALL, "critic_step": 5}}, 422, "unknown hyperparameters: critic_step"),
        ({"dataset_id": ds, "hyperparameters": {**SMALL, "critic_steps": "many"}}, 422, "critic_steps: expected an integer"),
        ({"dataset_id": ds, "hyperparameters": {**SMALL, "batch_size": 0}}, 422, "batch_size: must be at least 1"),
        ({"dataset_id": ds, "hyperparameters": {**SMALL, "obs_keys": ["object"], "tremor_pairs": 0.5}}, 422,
         "tremor_key 'robot0_eef_pos' must be one of obs_keys (object) while tremor_pairs is above 0"),
        ({"dataset_id": ds, "hyperparameters": {**SMALL, "tremor_scale": [2, 1]}}, 422,
         "tremor_scale: must be two numbers, low and high, with 0 < low <= high"),
        ({"dataset_id": ds, "hyperparameters": {**SMALL, "tremor_correlation": 1}}, 422,
         "tremor_correlation: must be between 0 and 0.99"),
        ({"dataset_id": ds, "hyperparameters": {**SMALL, "ensemble_size": 0}}, 422, "ensemble_size: must be at least 1"),
        ({"dataset_id": ds, "hyperparameters": {**SMALL, "propagation": 1.0}}, 422,
         "propagation: must be between 0 and 0.999"),
        ({"dataset_id": ds, "hyperparameters": {**SMALL, "neighbours": 0}}, 422, "neighbours: must be at least 1"),
        ({"dataset_id": ds, "hyperparameters": {**SMALL, "device": "gpu", "seed": -1}}, 422,
         "device: must be one of 'auto', 'cpu', 'cuda', got 'gpu'; seed: must not be negative, got -1"),
        ({"dataset_id": ds, "hyperparameters": {**SMALL, "hidden_size": 10, "attention_heads": 3}}, 422,
         "hidden_size (10) must be a multiple of attention_heads (3)"),
        ({"dataset_id": ds, "hyperparameters": TINY}, 422, "lacks the obs keys to train on: robot0_eef_quat"),
        ({"dataset_id": ds, "method": "oracle", "hyperparameters": SMALL}, 422, "method: unknown or unsupported"),
        ({"dataset_id": ds, "hyperparameters": {**SMALL, "min_demos_per_level": 3}}, 422,
         "need at least 3 demos per labeled level; have 2 good, 2 okay, 2 bad"),
        ({"dataset_id": ds, "target_dataset_id": 12345, "hyperparameters": SMALL}, 422, "target_dataset_id: no dataset"),
        ({"dataset_id": ds, "model_job_id": queued["id"], "hyperparameters": SMALL}, 422, "only score jobs"),
        ({"dataset_id": ds, "scope": "some"}, 422, "scope"),
        ({"dataset_id": ds, "priority": 3}, 422, "priority"),
        ({"kind": "export", "dataset_id": ds}, 422, "POST /api/v1/exports"),
        ({"kind": "recording", "dataset_id": ds}, 422, "recordings are made with POST /api/v1/recordings"),
        ({"kind": "score", "dataset_id": ds}, 422, "model_job_id: a score job needs"),
        ({"kind": "score", "dataset_id": ds, "model_job_id": 999}, 422, "no job with id 999"),
        ({"kind": "score", "dataset_id": ds, "model_job_id": queued["id"]}, 409, "is queued"),
        ({"kind": "score", "dataset_id": ds, "model_job_id": queued["id"], "hyperparameters": {"seed": 1}}, 422,
         "only train jobs take them"),
        ({"job_id": queued["id"], "top_k": 5}, 409, "export from its ranking once it has succeeded"),
        ({"job_id": 999, "top_k": 5}, 422, "job_id: no job with id 999"),
        ({"job_id": queued["id"]}, 422, "give exactly one rule"),
        ({"job_id": queued["id"], "top_k": 5, "min_score": 0.5}, 422, "got top_k, min_score"),
        ({"job_id": queued["id"], "top_k": 0}, 422, "top_k"),
        ({"job_id": queued["id"], "demos": []}, 422, "demos"),
        ({"job_id": queued["id"], "top_k": 3, "mode": "zip"}, 422, "mode"),
    ]
    for body, code, phrase in cases:
        path = "/exports" if "job_id" in body else "/jobs"
        response = jobs.post(path, body)
        assert response.status_code == code, (body, response.text)
        assert phrase in response.json()["detail"], (body, response.json()["detail"])
    # Labels too few: one quality level only (demos 0-3 good), then none at all.
    for only, phrase in ((None, "at least two quality levels; have 4 good"),
                         ("okay", "at least two quality levels; have none")):
        response = jobs.post(f"/datasets/{ds}/label-imports", {"mapping": {"better": "good"}, "filter_key": only,
                                                              "clear_others": True})
        assert response.status_code == 200, response.text
        refused = jobs.post("/jobs", {"dataset_id": ds, "hyperparameters": SMALL})
        assert refused.status_code == 422 and phrase in refused.json()["detail"], refused.text
    after = jobs.api.snapshot()
    assert after["rows"]["jobs"] == before["rows"]["jobs"] and after["blobs"] == before["blobs"]
    assert jobs.queue.pending() == 0
    for path in ("/jobs/999", "/jobs/999/ranking", "/exports/999", "/exports/999/download"):
        assert jobs.get(path).status_code == 404, path
    assert jobs.get(f"/exports/{queued['id']}").status_code == 404  # a train job is not an export
    assert jobs.api.client.post(f"/api/v1/jobs/{queued['id']}/cancel", headers=jobs.api.labeler).status_code == 403
    assert jobs.api.client.post("/api/v1/jobs", json={"dataset_id": ds}, headers=jobs.api.labeler).status_code == 403
    listed = jobs.get("/jobs", params={"dataset_id": ds, "status": "queued", "kind": "train"}).json()
    assert [j["id"] for j in listed["items"]] == [queued["id"]] and listed["total"] == 1
    assert jobs.get("/jobs", params={"status": "running"}).json()["total"] == 0


def test_no_unlabeled_demos_to_rank(jobs: Jobs, demo_file: Path) -> None:
    dataset = jobs.api.upload(demo_file)
    assert jobs.post(f"/datasets/{dataset['id']}/label-imports", {}).status_code == 200  # every demo labeled
    refused = jobs.post("/jobs", {"dataset_id": dataset["id"], "hyperparameters": SMALL})
    assert refused.status_code == 422 and "no unlabeled demos to rank" in refused.json()["detail"]
    accepted = jobs.submit({"dataset_id": dataset["id"], "hyperparameters": SMALL, "scope": "all"})
    assert accepted["demos_to_rank"] == 12


def test_a_job_that_fails_says_why(jobs: Jobs, demo_file: Path) -> None:
    dataset = _labeled(jobs, demo_file)
    job = jobs.submit({"dataset_id": dataset["id"], "hyperparameters": SMALL})
    with jobs.api.database.transaction(write=False) as session:
        key = session.get(Dataset, dataset["id"]).blob_key
    jobs.api.app.state.blobs.delete(key)  # the stored file is gone (a store outside Discern lost it)
    jobs.queue.run_pending()
    failed = jobs.job(job["id"])
    assert (failed["status"], failed["message"], failed["attempts"]) == ("failed", "failed", 1)
    assert f"the stored file {key!r} is missing from the blob store" in failed["error"]
    for response, phrase in ((jobs.get(f"/jobs/{job['id']}/ranking"), "is failed"),
                             (jobs.post("/exports", {"job_id": job["id"], "top_k": 1}), "is failed"),
                             (jobs.post(f"/jobs/{job['id']}/cancel"), "has already failed")):
        assert response.status_code == 409 and phrase in response.json()["detail"], response.text
    assert jobs.blob_keys() == [] and not any(jobs.api.settings.work_dir.iterdir())


def _running(jobs: Jobs, job_id: int) -> dict:
    return wait_for(lambda: jobs.job(job_id), lambda s: s["status"] == "running" and "step" in s["message"],
                    what="training to start")


def test_cancel_queued_and_running_jobs(jobs: Jobs, demo_file: Path) -> None:
    dataset = _labeled(jobs, demo_file)
    queued = jobs.submit({"dataset_id": dataset["id"], "hyperparameters": SMALL})
    cancelled = jobs.post(f"/jobs/{queued['id']}/cancel").json()
    assert (cancelled["status"], cancelled["message"]) == ("cancelled", "cancelled by root")
    jobs.queue.run_pending()
    assert jobs.job(queued["id"])["attempts"] == 0  # never claimed
    again = jobs.post(f"/jobs/{queued['id']}/cancel")
    assert again.status_code == 409 and "already cancelled" in again.json()["detail"]

    running = jobs.submit({"dataset_id": dataset["id"], "hyperparameters": LONG})
    worker = Background(jobs.queue.run_pending)
    _running(jobs, running["id"])
    assert jobs.post(f"/jobs/{running['id']}/cancel").json()["status"] == "cancelled"
    worker.join(timeout=60)  # training stopped at its next step, long before its 5000 steps
    assert not multiprocessing.active_children()  # the ensemble members' processes with it
    final = jobs.job(running["id"])
    assert (final["status"], final["attempts"], final["metrics"]) == ("cancelled", 1, None)
    with jobs.api.database.engine.connect() as connection:
        assert connection.execute(sa.select(sa.func.count()).select_from(RankedDemo)).scalar_one() == 0
    assert jobs.blob_keys() == []
    assert not any(jobs.api.settings.work_dir.iterdir())


def test_a_stopping_worker_gives_its_job_back(jobs: Jobs, demo_file: Path) -> None:
    dataset = _labeled(jobs, demo_file)
    job = jobs.submit({"dataset_id": dataset["id"], "hyperparameters": LONG})
    worker = Background(jobs.queue.run_pending)
    _running(jobs, job["id"])
    jobs.runner.shutting_down.set()  # what SIGTERM / SIGINT do in `discern worker`
    worker.join(timeout=60)
    assert not multiprocessing.active_children()
    back = jobs.job(job["id"])
    assert (back["status"], back["attempts"], back["worker"]) == ("queued", 0, None)
    assert "shut down" in back["message"]
    assert jobs.queue.pending() == 1  # enqueued again for another worker
    assert jobs.blob_keys() == []


def _job_row(jobs: Jobs, demo_file: Path) -> int:
    dataset = jobs.api.upload(demo_file)
    with jobs.api.database.transaction() as session:
        return store.new_job(session, kind=JobKind.export, dataset_id=dataset["id"], created_by="test",
                             parameters={"mode": "mask", "demos": ["demo_0"], "filename": "x.hdf5"}).id


def test_claims_are_atomic(jobs: Jobs, demo_file: Path) -> None:
    job_id = _job_row(jobs, demo_file)
    start = threading.Barrier(8)
    claims: list[store.Claim | None] = []

    def take(n: int) -> None:
        start.wait()
        claims.append(store.claim(jobs.api.database, job_id, f"worker-{n}"))

    threads = [threading.Thread(target=take, args=(n,)) for n in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    won = [c for c in claims if c is not None]
    assert len(claims) == 8 and len(won) == 1
    row = jobs.job(job_id)
    assert (row["status"], row["attempts"], row["worker"]) == ("running", 1, won[0].worker)


def test_stale_jobs_are_reclaimed_then_failed(jobs: Jobs, demo_file: Path) -> None:
    job_id = _job_row(jobs, demo_file)
    database, blobs = jobs.api.database, jobs.api.app.state.blobs
    sweeper = Sweeper(database, blobs, jobs.queue, jobs.api.settings.model_copy(update={"job_max_attempts": 2}))

    def go_stale() -> None:
        with database.transaction() as session:
            session.execute(sa.update(Job).where(Job.id == job_id)
                            .values(heartbeat_at=utcnow() - timedelta(hours=1)))

    first = store.claim(database, job_id, "dead-worker")
    assert first is not None and store.beat(database, first, 0.5, "half way")
    leftover = jobs.api.settings.work_dir / "leftover.bin"
    leftover.parent.mkdir(parents=True, exist_ok=True)
    leftover.write_bytes(b"partial")
    blobs.put_file(output_prefix(job_id, first.token) + "x.hdf5", leftover)
    sweeper.sweep()
    assert jobs.job(job_id)["status"] == "running"  # the heartbeat is fresh: left alone
    go_stale()
    sweeper.sweep()
    row = jobs.job(job_id)
    assert (row["status"], row["attempts"], row["worker"]) == ("queued", 1, None)
    assert "dead-worker stopped responding" in row["message"]
    assert jobs.queue.pending() == 1 and jobs.blob_keys() == []
    # The old worker, should it wake up, can change nothing.
    assert not store.beat(database, first, 0.9, "still here")
    with pytest.raises(store.ClaimLost):
        store.finish_output(database, first, output_key="jobs/x", output_bytes=1, metrics={})

    second = store.claim(database, job_id, "another-dead-worker")
    assert second is not None and second.attempts == 2
    go_stale()
    sweeper.sweep()
    row = jobs.job(job_id)
    assert (row["status"], row["attempts"]) == ("failed", 2)
    assert "stopped responding" in row["error"] and "2 time(s)" in row["error"]
    assert store.claim(database, job_id, "late") is None


def test_segment_rows_follow_their_job(jobs: Jobs, demo_file: Path) -> None:
    """Results are written only with `succeeded`, in one transaction: a failing write leaves none."""
    dataset = _labeled(jobs, demo_file)
    job = jobs.submit({"dataset_id": dataset["id"], "hyperparameters": SMALL})
    jobs.queue.huey.flush()
    claim = store.claim(jobs.api.database, job["id"], "w")
    assert claim is not None

    with pytest.raises(store.InputsGone, match="no longer has demos demo_404"):
        store.finish_ranking(jobs.api.database, claim, [ScoreRow("demo_1"), ScoreRow("demo_404")],
                             [TimelineRow("demo_1")], output_key=None, output_bytes=None, metrics={})
    assert jobs.job(job["id"])["status"] == "running"
    with jobs.api.database.engine.connect() as connection:
        for table in (RankedDemo, RankedSegment):
            assert connection.execute(sa.select(sa.func.count()).select_from(table)).scalar_one() == 0
    store.finish_ranking(jobs.api.database, claim, [ScoreRow("demo_3"), ScoreRow("demo_1", score=0.5)],
                         [TimelineRow("demo_3"), TimelineRow("demo_1")], output_key=None, output_bytes=None,
                         metrics={"n": 2})
    ranking = jobs.get(f"/jobs/{job['id']}/ranking").json()["items"]
    assert [(i["demo"], i["rank"]) for i in ranking] == [("demo_3", 1), ("demo_1", 2)]
    segments = jobs.get(f"/jobs/{job['id']}/demos/demo_1/segments").json()["segments"]
    assert [(s["start"], s["end"], s["component"]) for s in segments] == [(0, 4, "good"), (4, 8, "bad")]
