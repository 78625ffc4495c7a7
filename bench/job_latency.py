"""Time from submitting a job to a worker running it, on both queues.

    python bench/job_latency.py [--jobs 20] [--idle 2.0] [--pg-url postgresql+psycopg://postgres@127.0.0.1:5432/test]
                                [--redis-url redis://127.0.0.1:6379/0]

Each setup runs `discern serve --no-worker` and one `discern worker` as processes: SQLite with the SQLite queue
(the embedded default), and PostgreSQL with Redis (the production shape; a fresh schema, dropped afterwards).
After one small training job, --jobs export jobs (top-1, cheap, so they end quickly) are submitted one at a time
over HTTP, each after the worker has been idle for --idle seconds, as when a person presses a button. The
latency is the job row's `started_at - created_at`: from the committed submit to the worker's claim, which
covers enqueueing after the commit, the worker noticing the message (SQLite: polling, at most 0.25 s apart when
idle; Redis: a blocking pop) and the atomic claim. Writes bench/results/job_latency.md.
"""

from __future__ import annotations

import argparse
import os
import secrets
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

import httpx
import numpy as np
import sqlalchemy as sa
from upload_service import Service

from worker.demofile import DemoWriter

RESULTS = Path(__file__).parent / "results"
TINY = {"contrastive_steps": 5, "critic_steps": 10, "num_segments": 200, "device": "cpu"}


def small_dataset(path: Path) -> Path:
    """30 demos with L2D's default obs keys and quality filter keys; `known` labels every other one."""
    rng = np.random.default_rng(0)
    with DemoWriter(path, {"env_name": "Bench", "type": 1, "env_kwargs": {}}) as writer:
        for _ in range(30):
            steps = int(rng.integers(60, 120))
            writer.add_demo({"robot0_eef_pos": rng.normal(size=(steps, 3)),
                             "robot0_eef_quat": rng.normal(size=(steps, 4)),
                             "robot0_gripper_qpos": rng.normal(size=(steps, 2)),
                             "object": rng.normal(size=(steps, 10))}, rng.uniform(-1, 1, size=(steps, 7)))
        names = writer.demo_names
        for i, level in enumerate(("better", "okay", "worse")):
            writer.set_mask(level, names[10 * i:10 * (i + 1)])
        writer.set_mask("known", names[::2])
    return path


def _time(value: str) -> datetime:
    return datetime.fromisoformat(value)


def _wait(client: httpx.Client, path: str, timeout: float = 300) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        state = client.get(path).json()
        if state["status"] in ("succeeded", "failed", "cancelled"):
            if state["status"] != "succeeded":
                raise SystemExit(f"{path}: {state['status']}: {state.get('error')}")
            return state
        if time.monotonic() > deadline:
            raise SystemExit(f"{path} did not finish: {state}")
        time.sleep(0.05)


def measure(name: str, data_dir: Path, env: dict[str, str], dataset: Path, jobs: int, idle: float) -> dict:
    service = Service(data_dir, env)
    worker = subprocess.Popen([sys.executable, "-m", "server.cli", "worker"], env=service.env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    client = httpx.Client(base_url=service.url, headers={"Authorization": f"Bearer {service.token}"}, timeout=60)
    try:
        with open(dataset, "rb") as f:
            uploaded = client.post("/api/v1/datasets", params={"name": dataset.name}, content=f,
                                   headers={"Content-Type": "application/x-hdf5"}).json()
        client.post(f"/api/v1/datasets/{uploaded['id']}/label-imports", json={"filter_key": "known"})
        time.sleep(idle)
        train = client.post("/api/v1/jobs", json={"dataset_id": uploaded["id"], "hyperparameters": TINY}).json()
        train = _wait(client, f"/api/v1/jobs/{train['id']}")
        latencies = []
        for _ in range(jobs):
            time.sleep(idle)
            created = client.post("/api/v1/exports", json={"job_id": train["id"], "top_k": 1}).json()
            done = _wait(client, f"/api/v1/exports/{created['id']}")
            latencies.append((_time(done["started_at"]) - _time(done["created_at"])).total_seconds())
        first = (_time(train["started_at"]) - _time(train["created_at"])).total_seconds()
    finally:
        client.close()
        worker.terminate()
        worker.wait(timeout=60)
        service.stop()
    ms = sorted(x * 1000 for x in latencies)
    return {"name": name, "n": len(ms), "median": statistics.median(ms), "p90": ms[int(0.9 * (len(ms) - 1))],
            "max": ms[-1], "first": first * 1000}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--jobs", type=int, default=20)
    parser.add_argument("--idle", type=float, default=2.0, help="Seconds the worker idles before each submit.")
    parser.add_argument("--pg-url", default=os.environ.get("DISCERN_TEST_POSTGRES_URL",
                                                           "postgresql+psycopg://postgres@127.0.0.1:5432/test"))
    parser.add_argument("--redis-url", default="redis://127.0.0.1:6379/0")
    args = parser.parse_args()

    rows = []
    with tempfile.TemporaryDirectory(prefix="discern-latency-") as tmp:
        root = Path(tmp)
        dataset = small_dataset(root / "bench_small.hdf5")
        rows.append(measure("SQLite + SQLite queue (embedded default)", root / "sqlite", {}, dataset, args.jobs,
                            args.idle))
        schema = f"discern_bench_{secrets.token_hex(4)}"
        admin = sa.create_engine(args.pg_url)
        with admin.begin() as connection:
            connection.execute(sa.text(f'CREATE SCHEMA "{schema}"'))
        try:
            url = sa.make_url(args.pg_url).update_query_dict({"options": f"-csearch_path={schema}"})
            env = {"DISCERN_DATABASE_URL": url.render_as_string(hide_password=False), "DISCERN_AUTO_MIGRATE": "true",
                   "DISCERN_REDIS_URL": args.redis_url, "DISCERN_QUEUE_NAME": schema}
            rows.append(measure("PostgreSQL + Redis queue", root / "pg", env, dataset, args.jobs, args.idle))
        finally:
            with admin.begin() as connection:
                connection.execute(sa.text(f'DROP SCHEMA "{schema}" CASCADE'))
            admin.dispose()

    lines = [
        f"# Time from submit to running ({args.jobs} export jobs each, worker idle {args.idle:g} s before each)",
        "",
        "`started_at - created_at` of each job row: the committed submit to the worker's atomic claim.",
        "",
        "| setup | jobs | median ms | p90 ms | max ms | first (train) job ms |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    lines += [f"| {r['name']} | {r['n']} | {r['median']:.0f} | {r['p90']:.0f} | {r['max']:.0f} | {r['first']:.0f} |"
              for r in rows]
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "job_latency.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
