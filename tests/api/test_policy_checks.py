"""Policy checks over the API: a tiny BC-RNN trained on an export's demos (and, to compare, on all demos and a random
subset of the same size), rolled out a few steps in robosuite and filmed, run in this process on SQLite; a
cancelled check stores nothing; bad inputs are 4xx naming what is wrong, on SQLite and PostgreSQL."""

from __future__ import annotations

import io
import json
import shutil
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import av
import h5py
import pytest

from server import orphans
from server.jobs.queue import JobQueue
from tests.api.conftest import Api, make_settings, start_api
from tests.api.jobtools import SMALL_FILE_KEYS, wait_for
from tests.renderable_file import write_renderable_file
from worker.demofile import add_masks

# About a second of training; robomimic's other values as they are.
TINY = {"rnn_hidden_dim": 16, "rnn_num_layers": 1, "rnn_horizon": 4, "gmm_num_modes": 2, "batch_size": 16,
        "steps_per_epoch": 5, "epochs": 2, "device": "cpu"}


@dataclass
class Env:
    api: Api
    queue: JobQueue

    def post(self, path: str, body: dict[str, Any], headers: dict[str, str] | None = None):  # type: ignore[no-untyped-def]
        return self.api.client.post(f"/api/v1{path}", json=body, headers=headers or self.api.admin)

    def get(self, path: str, **kwargs: Any):  # type: ignore[no-untyped-def]
        return self.api.client.get(f"/api/v1{path}", headers=kwargs.pop("headers", self.api.labeler), **kwargs)

    def ranking(self, dataset: dict[str, Any]) -> dict[str, Any]:
        """A succeeded label-free ranking (sparc: no labels, no training) of every demo of the dataset."""
        response = self.post("/jobs", {"dataset_id": dataset["id"], "method": "sparc", "scope": "all"})
        assert response.status_code == 201, response.text
        self.queue.run_pending()
        job = self.get(f"/jobs/{response.json()['id']}").json()
        assert job["status"] == "succeeded", job["error"]
        return job

    def export(self, job: dict[str, Any], top_k: int) -> dict[str, Any]:
        response = self.post("/exports", {"job_id": job["id"], "top_k": top_k})
        assert response.status_code == 201, response.text
        return response.json()


def _env(tmp_path: Path, database_url: str, **settings: Any) -> Iterator[Env]:
    api = start_api(make_settings(tmp_path, database_url, job_heartbeat_seconds=0.1, record_rankings=False,
                                  policy_workers=0, video_size=32, **settings))
    queue = api.run_jobs_here()
    yield Env(api, queue)
    api.client.close()
    api.database.dispose()


@pytest.fixture
def env(tmp_path: Path, database_url: str) -> Iterator[Env]:
    yield from _env(tmp_path, database_url)


@pytest.fixture(scope="module")
def lift(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = write_renderable_file(tmp_path_factory.mktemp("policy_api") / "lift.hdf5", lengths=(10, 8, 9, 11))
    add_masks(path, {"better": ["demo_0", "demo_2"]})
    return path


def _job_blobs(env: Env) -> list[str]:
    return env.api.app.state.blobs.keys("jobs/")


@pytest.mark.slow
def test_a_policy_check_of_an_export_runs_compares_and_films_on_sqlite(tmp_path: Path, lift: Path) -> None:
    """Robosuite in this process: once, on SQLite (the row's life is the same on both backends)."""
    for env in _env(tmp_path, f"sqlite:///{tmp_path / 'policy.db'}", auto_migrate=True):
        dataset = env.api.upload(lift)
        export = env.export(env.ranking(dataset), top_k=2)
        refused = env.post("/policy-checks", {"export_id": export["id"]}, headers=env.api.labeler)
        assert refused.status_code == 403
        response = env.post("/policy-checks", {"export_id": export["id"], "episodes": 2, "seed": 4, "compare": True,
                                               "videos": 1, "horizon": 4, "hyperparameters": TINY})
        assert response.status_code == 201, response.text
        check = response.json()
        assert check["status"] == "queued" and check["source"] == {"export_id": export["id"]}
        assert check["demos"] == export["demos"] and check["horizon"] == 4 and check["horizon_from"] == "request"
        assert check["config"]["rnn_hidden_dim"] == 16 and check["config"]["seed"] == 4 and check["results"] is None

        env.queue.run_pending()
        done = env.get(f"/policy-checks/{check['id']}").json()
        assert done["status"] == "succeeded", done["error"]
        runs = done["results"]
        assert set(runs) == {"selection", "all", "random"}
        assert (runs["selection"]["demos"], runs["all"]["demos"], runs["random"]["demos"]) == (2, 4, 2)
        for run in runs.values():
            assert run["episodes"] == 2 and run["rollout_lengths"] == [4, 4] and run["mean_length"] == 4.0
            assert run["successes"] == 0 and run["interval_95"][0] == 0.0 and run["interval_95"][1] > 0.6
            assert len(run["training_curve"]) == 2 and run["final_loss"] == run["training_curve"][-1]
            assert {"load", "train", "rollouts", "total"} <= set(run["seconds"])
        job = env.get(f"/jobs/{check['id']}").json()
        assert job["kind"] == "policy" and job["parent_job_id"] == export["id"] and job["output_bytes"] > 0
        listed = env.get("/policy-checks", params={"source_id": export["id"]}).json()
        assert [c["id"] for c in listed["items"]] == [check["id"]]

        assert done["video_urls"] == [f"/api/v1/policy-checks/{check['id']}/videos/rollout_0.mp4"]
        video = env.api.client.get(done["video_urls"][0], headers=env.api.labeler)
        assert video.status_code == 200 and video.headers["content-type"] == "video/mp4"
        with av.open(io.BytesIO(video.content)) as container:
            frames = [f.to_ndarray(format="rgb24") for f in container.decode(container.streams.video[0])]
        assert len(frames) == 5 and frames[0].shape == (32, 32, 3)  # 4 steps and where they ended
        missing = env.get(f"/policy-checks/{check['id']}/videos/rollout_1.mp4")
        assert missing.status_code == 404 and "rollout_0.mp4" in missing.json()["detail"]

        stored = _job_blobs(env)
        assert len([k for k in stored if k.startswith(f"jobs/{check['id']}/")]) == 2  # the results and the video
        leftover = tmp_path / "leftover.mp4"
        leftover.write_bytes(b"x")
        env.api.app.state.blobs.put_file("jobs/999/0123abcd/rollout_0.mp4", leftover)  # a killed claim's video
        orphans.remove_orphan_blobs(env.api.database, env.api.app.state.blobs, grace_s=-60)
        assert _job_blobs(env) == stored  # the sweep keeps a video beside a named output, and only that
        deleted = env.api.client.delete(f"/api/v1/datasets/{dataset['id']}", headers=env.api.admin)
        assert deleted.status_code == 204, deleted.text
        assert _job_blobs(env) == []  # the video went with its check


def test_a_cancelled_check_stores_nothing(env: Env, lift: Path) -> None:
    dataset = env.api.upload(lift)
    ranking = env.ranking(dataset)
    before = set(_job_blobs(env))
    body = {"job_id": ranking["id"], "top_k": 3, "episodes": 1, "horizon": 3, "videos": 1,
            "hyperparameters": {**TINY, "epochs": 100_000}}
    queued = env.post("/policy-checks", body).json()
    assert env.post(f"/policy-checks/{queued['id']}/cancel", {}).json()["status"] == "cancelled"
    env.queue.run_pending()
    assert env.get(f"/jobs/{queued['id']}").json()["attempts"] == 0  # never claimed

    running = env.post("/policy-checks", body).json()
    worker = threading.Thread(target=env.queue.run_pending)
    worker.start()
    try:
        wait_for(lambda: env.get(f"/jobs/{running['id']}").json(),
                 lambda s: s["status"] == "running" and "BC-RNN epoch" in s["message"], what="training to start")
        assert env.post(f"/policy-checks/{running['id']}/cancel", {}).json()["status"] == "cancelled"
    finally:
        worker.join(timeout=60)
    assert not worker.is_alive()  # stopped at its next epoch, long before its 100000
    final = env.get(f"/policy-checks/{running['id']}").json()
    assert (final["status"], final["results"], final["video_urls"]) == ("cancelled", None, [])
    assert set(_job_blobs(env)) == before and not any(env.api.settings.work_dir.iterdir())


def _without_env_args(source: Path, target: Path, env_args: dict[str, Any] | None) -> Path:
    shutil.copy(source, target)
    with h5py.File(target, "r+") as f:
        if env_args is None:
            del f["data"].attrs["env_args"]
        else:
            f["data"].attrs["env_args"] = json.dumps(env_args)
    return target


def test_bad_inputs_are_4xx_naming_the_problem_and_queue_nothing(env: Env, demo_file: Path, tmp_path: Path) -> None:
    dataset = env.api.upload(demo_file)  # Lift, no horizon stored; obs eef pos and object only
    ranking = env.ranking(dataset)
    export = env.export(ranking, top_k=4)
    env.queue.run_pending()
    small = {"obs_keys": SMALL_FILE_KEYS}
    bare = env.api.upload(_without_env_args(demo_file, tmp_path / "bare.hdf5", None))
    gym = env.api.upload(_without_env_args(demo_file, tmp_path / "gym.hdf5",
                                           {"env_name": "Hopper-v4", "type": 2, "env_kwargs": {}}))
    door = env.api.upload(_without_env_args(demo_file, tmp_path / "door.hdf5",
                                            {"env_name": "Door", "type": 1, "env_kwargs": {}}))
    other = {name: env.export(env.ranking(d), top_k=2)["id"] for name, d in (("bare", bare), ("gym", gym),
                                                                          ("door", door))}
    env.queue.run_pending()
    before = env.api.snapshot()
    ranked = len(env.get(f"/jobs/{ranking['id']}/ranking").json()["items"])
    for body, code, phrase in (
        ({"export_id": 999}, 422, "export_id: no export with id 999"),
        ({"export_id": ranking["id"]}, 422, f"export_id: no export with id {ranking['id']}"),
        ({"job_id": 999, "top_k": 2}, 422, "job_id: no job with id 999"),
        ({"job_id": export["id"], "top_k": 2}, 422, f"job_id: job {export['id']} is an export job"),
        ({"job_id": ranking["id"], "top_k": ranked + 1}, 422,
         f"top_k: job {ranking['id']} ranked {ranked} demos; ask for 1 to {ranked}, got {ranked + 1}"),
        ({"job_id": ranking["id"], "top_k": 0}, 422, "top_k"),
        ({"job_id": ranking["id"]}, 422, "top_k: how many of the ranking's best demos"),
        ({"export_id": export["id"], "top_k": 2}, 422, "top_k: an export's demos are chosen already"),
        ({"export_id": export["id"], "job_id": ranking["id"]}, 422, "give export_id, or job_id with top_k"),
        ({}, 422, "give export_id, or job_id with top_k"),
        ({"export_id": export["id"], "episodes": 0}, 422, "episodes"),
        ({"export_id": export["id"], "episodes": 2, "videos": 3}, 422, "videos: from 0 to 2"),
        ({"export_id": export["id"], "hyperparameters": {"epochs": 0}}, 422,
         "hyperparameters: epochs: must be from 1 to 1000000, got 0"),
        ({"export_id": export["id"], "hyperparameters": {"bogus": 1}}, 422,
         "hyperparameters: unknown BC-RNN config fields: bogus"),
        ({"export_id": export["id"]}, 422, (f"dataset {dataset['id']} (small_mh.hdf5) cannot be simulated: the demos "
                                            "lack obs robot0_eef_quat, robot0_gripper_qpos, which the policy reads")),
        ({"export_id": other["bare"], "hyperparameters": small}, 422,
         "cannot be simulated: the file has no env_args"),
        ({"export_id": other["gym"], "hyperparameters": small}, 422,
         "cannot be simulated: env_args type 2 is not a robosuite environment"),
        ({"export_id": other["door"], "hyperparameters": small}, 422,
         "cannot be simulated: env_args set no horizon and 'Door' is none of the generator's tasks"),
    ):
        response = env.post("/policy-checks", body)
        assert response.status_code == code, (body, response.text)
        assert phrase in json.dumps(response.json()["detail"]), (body, response.text)
    assert env.api.snapshot() == before and env.queue.pending() == 0
    running = env.post("/jobs", {"dataset_id": dataset["id"], "method": "sparc", "scope": "all"}).json()
    refused = env.post("/policy-checks", {"job_id": running["id"], "top_k": 2})
    assert refused.status_code == 409 and "check its top K once it has succeeded" in refused.json()["detail"]
    for path in ("/policy-checks/999", "/policy-checks/999/videos/rollout_0.mp4"):
        assert env.get(path).status_code == 404
    assert env.get(f"/policy-checks/{export['id']}").status_code == 404  # an export is no policy check
    ok = env.post("/policy-checks", {"export_id": export["id"], "hyperparameters": small})
    assert ok.status_code == 201 and ok.json()["horizon"] == 400 and ok.json()["horizon_from"] == "task"
    early = env.get(f"/policy-checks/{ok.json()['id']}/videos/rollout_0.mp4")
    assert early.status_code == 409 and "queued" in early.json()["detail"]
