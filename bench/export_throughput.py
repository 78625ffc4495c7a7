"""Export throughput: an export job writing the top half of a ranking, against a raw h5py copy of the same demos.

    python bench/export_throughput.py [--size-mb 512] [--repeat 3] [--compression gzip|none] [--dir bench/data/export]

A dataset of about --size-mb (84x84x3 camera frames, incompressible like real images, plus positions) is
indexed, every other demo labeled and a tiny model trained, so there is a ranking. Then export jobs run through
the real queue (SQLite) and worker code in this process: `subset` (the top half of the ranking into a new file,
attributes and compression kept, masks restricted, `discern_selected` added) and `mask` (a copy of the whole file
plus that filter key). Baselines on the same disk: for `subset`, h5py copying the same demo groups into a new
file with nothing else; for `mask`, `shutil.copyfile`. The export's seconds are the worker's own (writing the
file); "end to end" adds claiming the job, storing the file in the blob store and recording the result.
Medians of --repeat runs, alternating which goes first, each after `sync` (no dirty pages from the last), warm
page cache for the source. Writes bench/results/export_throughput.md.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import statistics
import time
from pathlib import Path

import h5py
import numpy as np
from fastapi.testclient import TestClient

from server.app import create_app
from server.auth.service import ANONYMOUS
from server.datasets.service import add_dataset
from server.datasets.upload import StagedUpload
from server.jobs.runner import JobRunner
from server.settings import Settings
from worker.demofile import DemoWriter

RESULTS = Path(__file__).parent / "results"
STEPS = 200
FRAME = 84 * 84 * 3


def make_file(path: Path, size_bytes: int, compression: str | None) -> Path:
    if path.exists() and abs(path.stat().st_size - size_bytes) < 0.05 * size_bytes:
        return path
    rng = np.random.default_rng(0)
    demos = max(12, round(size_bytes / (STEPS * FRAME)))
    with DemoWriter(path, {"env_name": "Bench", "type": 1, "env_kwargs": {}}, compression=compression) as writer:
        for _ in range(demos):
            writer.add_demo({"agentview_image": rng.integers(0, 256, size=(STEPS, 84, 84, 3), dtype=np.uint8),
                             "robot0_eef_pos": rng.normal(size=(STEPS, 3))}, rng.uniform(-1, 1, size=(STEPS, 7)))
        names = writer.demo_names
        third = len(names) // 3
        writer.set_mask("better", names[:third])
        writer.set_mask("okay", names[third:2 * third])
        writer.set_mask("worse", names[2 * third:])
        writer.set_mask("known", names[::2])
    return path


def raw_subset(source: Path, target: Path, demos: list[str]) -> float:
    start = time.perf_counter()
    with h5py.File(source, "r") as src, h5py.File(target, "w") as dst:
        data = dst.create_group("data")
        for name in demos:
            src.copy(src["data"][name], data, name=name)
    seconds = time.perf_counter() - start
    target.unlink()
    return seconds


def raw_copy(source: Path, target: Path) -> float:
    start = time.perf_counter()
    shutil.copyfile(source, target)
    seconds = time.perf_counter() - start
    target.unlink()
    return seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size-mb", type=int, default=512)
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--compression", choices=("gzip", "none"), default="gzip")
    parser.add_argument("--dir", type=Path, default=Path(__file__).parent / "data" / "export")
    args = parser.parse_args()
    args.dir.mkdir(parents=True, exist_ok=True)
    compression = None if args.compression == "none" else args.compression
    source = make_file(args.dir / f"bench_{args.size_mb}mb_{args.compression}.hdf5", args.size_mb * 2**20,
                       compression)

    service_dir = args.dir / "service"
    shutil.rmtree(service_dir, ignore_errors=True)
    settings = Settings(_env_file=None, data_dir=service_dir, auth_enabled=False)
    app = create_app(settings)
    queue, database, blobs = app.state.queue, app.state.database, app.state.blobs
    queue.bind(JobRunner(database, blobs, settings, enqueue=queue.enqueue))
    client = TestClient(app)
    try:
        staged = settings.upload_dir / "bench.part"
        staged.parent.mkdir(parents=True, exist_ok=True)
        os.link(source, staged)  # the blob store moves the staged file in: a hard link leaves the source
        with open(source, "rb") as f:
            sha = hashlib.file_digest(f, "sha256").hexdigest()
        with database.transaction() as session:
            dataset, _ = add_dataset(session, blobs, StagedUpload(staged, source.name, source.stat().st_size, sha),
                                     ANONYMOUS)
        client.post(f"/api/v1/datasets/{dataset.id}/label-imports", json={"filter_key": "known"})
        response = client.post("/api/v1/jobs", json={
            "dataset_id": dataset.id, "scope": "all",
            "hyperparameters": {"obs_keys": ["robot0_eef_pos"], "contrastive_steps": 5, "critic_steps": 10,
                                "num_segments": 200, "device": "cpu"}})
        if response.status_code != 201:
            raise SystemExit(f"training refused: {response.text}")
        job = response.json()
        queue.run_pending()
        state = client.get(f"/api/v1/jobs/{job['id']}").json()
        if state["status"] != "succeeded":
            raise SystemExit(f"training failed: {state['error']}")
        total = state["metrics"]["ranked_demos"]
        top_k = total // 2
        ranking = client.get(f"/api/v1/jobs/{job['id']}/ranking", params={"limit": 1000}).json()["items"]
        chosen = [item["demo"] for item in ranking[:top_k]]

        results: dict[str, dict[str, list[float]]] = {}
        sizes: dict[str, int] = {}
        scratch = settings.data_dir / "raw.hdf5"
        raw_subset(source, scratch, chosen)  # warm the page cache, as for the exports
        def export(mode: str, runs: dict[str, list[float]]) -> None:
            created = client.post("/api/v1/exports", json={"job_id": job["id"], "top_k": top_k, "mode": mode}).json()
            os.sync()
            start = time.perf_counter()
            queue.run_pending()
            runs["end to end"].append(time.perf_counter() - start)
            done = client.get(f"/api/v1/exports/{created['id']}").json()
            if done["status"] != "succeeded":
                raise SystemExit(f"export failed: {done['error']}")
            runs["export"].append(done["metrics"]["seconds"])
            sizes[mode] = done["size_bytes"]

        def raw(mode: str, runs: dict[str, list[float]]) -> None:
            os.sync()
            runs["raw"].append(raw_subset(source, scratch, chosen) if mode == "subset" else raw_copy(source, scratch))

        for mode in ("subset", "mask"):
            results[mode] = {"export": [], "end to end": [], "raw": []}
            for i in range(args.repeat):  # alternate which goes first, and start each with no dirty pages
                for run in (export, raw) if i % 2 == 0 else (raw, export):
                    run(mode, results[mode])
    finally:
        client.close()
        database.dispose()
        shutil.rmtree(service_dir, ignore_errors=True)

    mib = 2**20
    lines = [
        (f"# Export throughput ({source.stat().st_size / mib:.0f} MiB file, {total} demos, {args.compression}; "
        f"top {top_k}; median of {args.repeat}, same disk, warm cache)"),
        "",
        "| mode | written MiB | raw copy s | export s | export MiB/s | raw / export | end to end s |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for mode, runs in results.items():
        raw, export, e2e = (statistics.median(runs[k]) for k in ("raw", "export", "end to end"))
        size = sizes[mode] / mib
        lines.append(f"| {mode} | {size:.0f} | {raw:.2f} | {export:.2f} | {size / export:.0f} | {raw / export:.2f} | "
                     f"{e2e:.2f} |")
    lines += ["", ("raw copy: `subset` — h5py copying the same demo groups into an empty file; `mask` — "
                  "`shutil.copyfile` of the whole file.")]
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "export_throughput.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
