"""The whole flow with real processes: `discern serve` (SQLite, SqliteHuey, its own worker) over HTTP, and
PostgreSQL + Redis with `discern worker` consumers: one killed with SIGKILL mid-training, two on one queue given
every message twice."""

from __future__ import annotations

import json
import os
import re
import secrets
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import sqlalchemy as sa
from typer.testing import CliRunner

from server.db import make_engine
from server.models import Base, Job, RankedSegment
from tests.api.conftest import make_settings, start_api
from tests.api.jobtools import (
    TINY,
    Background,
    WorkerProcess,
    check_mask_export,
    check_subset_export,
    finished,
    wait_for,
)
from tests.api.test_api_server import Server
from worker.demofile import DemoFile

REDIS_URL = "redis://127.0.0.1:6379/0"
FAST_BEATS = {"DISCERN_JOB_HEARTBEAT_SECONDS": "0.2"}
# Long enough to watch it train (and to kill it half way). The critic trains on the frozen encoder's embeddings
# at well under 1 ms a step, so 120 steps lasted 0.12 s, under the 0.2 s heartbeat that publishes progress,
# and the stream often showed no critic step at all; 2000 last about a second.
SECONDS = {**TINY, "contrastive_steps": 15, "critic_steps": 2000, "num_segments": 1000}


def _import_unseen_known(client: httpx.Client | object, dataset_id: int, headers: dict[str, str]) -> None:
    response = client.post(f"/api/v1/datasets/{dataset_id}/label-imports",  # type: ignore[attr-defined]
                           json={"filter_key": "unseen_known"}, headers=headers)
    assert response.status_code == 200, response.text
    assert response.json()["counts"] == {"good": 6, "okay": 6, "bad": 6, "unlabeled": 18, "total": 36}


def _events(lines: Iterator[str], sink: list[tuple[str, dict]]) -> None:
    event = None
    for line in lines:
        if line.startswith("event: "):
            event = line[len("event: "):]
        elif line.startswith("data: ") and event:
            sink.append((event, json.loads(line[len("data: "):])))


def _children(pid: int) -> list[int]:
    """The processes `pid` started (Linux: /proc/PID/task/*/children)."""
    return [int(child) for task in Path(f"/proc/{pid}/task").iterdir()
            for child in (task / "children").read_text().split()]


@pytest.fixture
def pg_url(_pg_migrated: str) -> str:
    engine = make_engine(_pg_migrated)
    tables = ", ".join(f'"{t.name}"' for t in Base.metadata.sorted_tables)
    with engine.begin() as connection:
        connection.execute(sa.text(f"TRUNCATE {tables} RESTART IDENTITY CASCADE"))
    engine.dispose()
    return _pg_migrated


def test_the_whole_flow_over_http_with_discern_serve(tmp_path: Path, lift_file: Path) -> None:
    """SQLite, the SQLite queue and the worker `discern serve` starts: upload, label, train while watching
    progress, read the ranking, export the top 50, download, open the file."""
    server = Server(tmp_path / "data", FAST_BEATS)
    try:
        server.wait_ready()
        token = next(re.search(r"#token=(\S+)", line)[1] for line in server.stdout_lines()  # type: ignore[index]
                     if line.startswith("Sign in: "))
        client = httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {token}"}, timeout=60)
        with open(lift_file, "rb") as f:
            dataset = client.post("/api/v1/datasets", params={"name": "lift_mh.hdf5"}, content=f,
                                  headers={"Content-Type": "application/x-hdf5"}).json()
        _import_unseen_known(client, dataset["id"], {})
        job = client.post("/api/v1/jobs", json={"dataset_id": dataset["id"], "hyperparameters": SECONDS}).json()
        assert job["status"] == "queued" and job["demos_to_rank"] == 18, job

        events: list[tuple[str, dict]] = []

        def follow() -> None:
            with client.stream("GET", f"/api/v1/jobs/{job['id']}/events") as stream:
                assert stream.headers["content-type"].startswith("text/event-stream")
                _events(stream.iter_lines(), events)

        watcher = Background(follow)
        # The API stays responsive while the worker process trains.
        latencies = []
        state = wait_for(lambda: client.get(f"/api/v1/jobs/{job['id']}").json(),
                         lambda s: s["status"] != "queued", what="a worker to take the job")
        # The worker trains at a lower CPU priority than the API (DISCERN_WORKER_NICE, 10 by default).
        api_priority = os.getpriority(os.PRIO_PROCESS, server.process.pid)
        assert [os.getpriority(os.PRIO_PROCESS, pid) - api_priority for pid in _children(server.process.pid)] == [10]
        while not finished(state):
            started = time.monotonic()
            assert client.get("/api/v1/health").status_code == 200
            state = client.get(f"/api/v1/jobs/{job['id']}").json()
            latencies.append(time.monotonic() - started)
            time.sleep(0.2)
        watcher.join()
        assert state["status"] == "succeeded", state["error"]
        assert len(latencies) >= 5 and max(latencies) < 1.5, latencies

        progress = [data for name, data in events if name == "progress" and data["status"] == "running"]
        assert len(progress) >= 3, events
        assert any("contrastive step" in p["message"] for p in progress)
        assert any("critic step" in p["message"] for p in progress)
        values = [p["progress"] for p in progress]
        assert values == sorted(values) and 0 < values[-1] < 1
        assert events[-1][0] == "end" and events[-1][1]["status"] == "succeeded"

        ranking = client.get(f"/api/v1/jobs/{job['id']}/ranking", params={"limit": 1000}).json()
        with DemoFile(lift_file) as f:
            unknown = f.mask("unseen_unknown")
        assert sorted(i["demo"] for i in ranking["items"]) == sorted(unknown)
        assert [i["rank"] for i in ranking["items"]] == list(range(1, 19))

        export = client.post("/api/v1/exports", json={"job_id": job["id"], "top_k": 50}).json()
        assert export["demos"] == [i["demo"] for i in ranking["items"]]  # top 50 of 18: all, best first
        export = wait_for(lambda: client.get(f"/api/v1/exports/{export['id']}").json(), finished,
                          what="the export")
        assert export["status"] == "succeeded", export["error"]
        target = tmp_path / "top50.hdf5"
        with client.stream("GET", export["download_url"]) as download, open(target, "wb") as out:
            assert download.status_code == 200
            length = int(download.headers["content-length"])
            out.writelines(download.iter_bytes())
        assert target.stat().st_size == length == export["size_bytes"]
        check_subset_export(target, lift_file, export["demos"])
        client.close()
    finally:
        server.stop()
    assert server.process.returncode is not None


def test_postgresql_redis_workers_survive_a_kill_and_never_share_a_job(tmp_path: Path, pg_url: str,
                                                                       lift_file: Path) -> None:
    """PostgreSQL, RedisHuey and real consumer processes. The worker training a job gets SIGKILL half way: its
    heartbeat goes stale, the job is queued again and a new worker runs it to the end, with nothing lost and
    nothing of the dead claim left. Then every export message is sent twice to two consumers: each export job
    still runs exactly once."""
    queue_name = f"discern-test-{secrets.token_hex(4)}"
    settings = make_settings(tmp_path, pg_url, redis_url=REDIS_URL, queue_name=queue_name)
    api = start_api(settings)
    env = {"DISCERN_DATABASE_URL": pg_url, "DISCERN_REDIS_URL": REDIS_URL, "DISCERN_QUEUE_NAME": queue_name,
           "DISCERN_DATA_DIR": str(settings.data_dir), "DISCERN_JOB_STALE_SECONDS": "3", **FAST_BEATS}
    workers = [WorkerProcess(env, tmp_path / f"worker{n}.log") for n in (1, 2)]
    try:
        for worker in workers:
            worker.wait_started()
        dataset = api.upload(lift_file)
        _import_unseen_known(api.client, dataset["id"], api.admin)
        response = api.client.post("/api/v1/jobs", json={"dataset_id": dataset["id"], "hyperparameters": SECONDS},
                                   headers=api.admin)
        assert response.status_code == 201, response.text
        job_id = response.json()["id"]
        events: list[tuple[str, dict]] = []

        def follow() -> None:
            with api.client.stream("GET", f"/api/v1/jobs/{job_id}/events", headers=api.labeler) as stream:
                _events(stream.iter_lines(), events)

        watcher = Background(follow)

        def read() -> dict:
            return api.client.get(f"/api/v1/jobs/{job_id}", headers=api.labeler).json()

        training = wait_for(read, lambda s: s["status"] == "running" and "contrastive step" in s["message"]
                            or finished(s), what="training to start")
        assert training["status"] == "running", training
        with api.database.transaction(write=False) as session:
            dead_token = session.scalar(sa.select(Job.claim_token).where(Job.id == job_id))
        [victim] = [w for w in workers if f":{w.process.pid}:" in training["worker"]]
        victim.kill()
        assert (settings.work_dir / f"{job_id}-{dead_token}").is_dir()  # what the dead worker left
        assert read()["status"] == "running"  # nobody knows yet
        workers.remove(victim)
        workers.append(WorkerProcess(env, tmp_path / "worker3.log"))
        workers[-1].wait_started()

        done = wait_for(read, finished, timeout=180)
        assert done["status"] == "succeeded", done["error"]
        assert done["attempts"] == 2 and done["worker"] != training["worker"]
        watcher.join()  # the progress events tell the story: training, started again from 0, done
        trained = next(i for i, (_, data) in enumerate(events) if "contrastive step" in data["message"])
        assert any(data["progress"] < events[trained][1]["progress"] for _, data in events[trained:])
        assert events[-1][0] == "end" and events[-1][1]["status"] == "succeeded"
        assert f"job {job_id}: its worker stopped responding; queued again" in "".join(w.log for w in workers)
        assert done["metrics"]["ranked_demos"] == 18
        ranking = api.client.get(f"/api/v1/jobs/{job_id}/ranking", headers=api.labeler).json()
        assert [i["rank"] for i in ranking["items"]] == list(range(1, 19))
        with api.database.transaction(write=False) as session:
            per_demo = session.execute(sa.select(RankedSegment.demo_id, sa.func.count())
                                       .where(RankedSegment.job_id == job_id)
                                       .group_by(RankedSegment.demo_id)).all()
        assert len(per_demo) == 18 and sum(n for _, n in per_demo) == done["metrics"]["segments"]
        [model] = api.app.state.blobs.keys(f"jobs/{job_id}/")
        assert dead_token not in model
        assert not (settings.work_dir / f"{job_id}-{dead_token}").exists()
        best = [i["demo"] for i in ranking["items"]]

        def export(body: dict) -> dict:
            created = api.client.post("/api/v1/exports", json={"job_id": job_id, **body}, headers=api.admin)
            assert created.status_code == 201, created.text
            return created.json()

        def download(export_id: int) -> Path:
            state = wait_for(lambda: api.client.get(f"/api/v1/exports/{export_id}", headers=api.admin).json(),
                             finished, what=f"export {export_id}")
            assert state["status"] == "succeeded", state["error"]
            path = tmp_path / f"export{export_id}.hdf5"
            path.write_bytes(api.client.get(state["download_url"], headers=api.labeler).content)
            return path

        top50, subset, mask = export({"top_k": 50}), export({"top_k": 10}), export({"top_k": 10, "mode": "mask"})
        check_subset_export(download(top50["id"]), lift_file, best)  # 18 ranked: all of them, best first
        check_subset_export(download(subset["id"]), lift_file, best[:10])
        check_mask_export(download(mask["id"]), lift_file, best[:10])

        # Every message twice, to both consumers at once: the claim lets one worker run each job.
        burst = [export({"top_k": k}) for k in range(1, 9)]
        for item in burst:
            api.app.state.queue.enqueue(item["id"])
        for item in burst:
            download(item["id"])
        logs = "".join(w.log for w in workers)
        with api.database.transaction(write=False) as session:
            attempts = dict(session.execute(sa.select(Job.id, Job.attempts)).all())
        for item in [top50, subset, mask, *burst]:
            assert attempts[item["id"]] == 1
            assert len(re.findall(rf"job {item['id']} \(export\) claimed by", logs)) == 1, item["id"]
            assert len(api.app.state.blobs.keys(f"jobs/{item['id']}/")) == 1
        # The second message of each job may still be on its way when the job is done: wait for its skip.
        deadline = time.monotonic() + 60
        while len(re.findall(r"job \d+ skipped: not queued", logs)) < len(burst) and time.monotonic() < deadline:
            time.sleep(0.2)
            logs = "".join(w.log for w in workers)
        assert len(re.findall(r"job \d+ skipped: not queued", logs)) >= len(burst)
    finally:
        for worker in workers:
            worker.stop()
        api.app.state.queue.huey.flush()
        api.client.close()
        api.database.dispose()


def test_worker_health_check(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from server.cli import app as cli
    from server.settings import get_settings

    alive = tmp_path / "alive"
    runner = CliRunner()
    monkeypatch.delenv("DISCERN_WORKER_ALIVE_FILE", raising=False)
    get_settings.cache_clear()
    try:
        unset = runner.invoke(cli, ["worker", "--check"])
        assert unset.exit_code == 2 and "DISCERN_WORKER_ALIVE_FILE is not set" in unset.output
        monkeypatch.setenv("DISCERN_WORKER_ALIVE_FILE", str(alive))
        get_settings.cache_clear()
        assert runner.invoke(cli, ["worker", "--check"]).exit_code == 1  # no file yet
        alive.touch()
        assert runner.invoke(cli, ["worker", "--check"]).exit_code == 0
        old = time.time() - 3600
        os.utime(alive, (old, old))
        assert runner.invoke(cli, ["worker", "--check"]).exit_code == 1
    finally:
        get_settings.cache_clear()

