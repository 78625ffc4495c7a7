"""Policy checks: does a selection make a better robot? BC-RNN trained on the demos an export (or a ranking's top
K) chose, rolled out in robosuite, judged by its success rate with a 95% interval.

The demos are fixed at submit time, with the budget (episodes, seed, BCRNNConfig fields) and, with `compare`, the
same check's two references: every demo of the dataset, and a random subset of the selection's size drawn from
them by the seed. What a check needs of the file is checked at submit from the dataset's row (robosuite
`env_args`, an env name, a horizon, the obs keys the policy reads): a file that cannot be simulated is a 422 naming
what it lacks, and nothing is queued. The body runs `worker/policy/check.py` once per run (the selection, then
the references) and stores, only when every run is done: one JSON file (each run's success rate, interval,
training curve, rollout lengths, stage times, config) as the job's output, its numbers as the job's metrics, and
the rollout videos asked for beside it in the claim's folder (`jobs/<id>/<token>/rollout_<episode>.mp4`). A
cancelled or reclaimed check stops at its next epoch or episode and stores nothing.
"""

from __future__ import annotations

import json
import os
import random
from pathlib import Path, PurePosixPath
from typing import Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.auth.service import Principal
from server.errors import Unprocessable
from server.jobs import store
from server.jobs.context import JobContext
from server.jobs.queue import JobQueue
from server.jobs.service import enqueue_after_commit, ranked_dataset_id, ranking_job
from server.models import Dataset, IndexedDemo, Job, JobKind, RankedDemo
from worker.policy.check import MAX_VIDEOS, NotSimulatable, simulation_of
from worker.policy.config import BCRNNConfig

FILENAME = "policy.json"
RUNS = ("selection", "all", "random")  # the selection first; the references only with `compare`
MAX_EPISODES = 10_000
VIDEO_TYPE = "video/mp4"


def video_name(episode: int) -> str:
    return f"rollout_{episode}.mp4"


def video_key(job: Job, episode: int) -> str:
    """Where a succeeded check's video of `episode` is: beside its output, in the claim's folder."""
    assert job.output_key is not None
    return str(PurePosixPath(job.output_key).parent / video_name(episode))


# ------------------------------------------------------------------ submit


def _from_export(session: Session, export_id: int) -> tuple[Job, Dataset, list[str], dict[str, Any]]:
    export = session.get(Job, export_id)
    if export is None or export.kind != JobKind.export:
        raise Unprocessable(f"export_id: no export with id {export_id}")
    dataset = session.get(Dataset, export.dataset_id) if export.dataset_id is not None else None
    assert dataset is not None  # an export goes with the dataset it copies
    return export, dataset, list(export.parameters["demos"]), {"export_id": export.id}


def _from_ranking(session: Session, job_id: int, top_k: int) -> tuple[Job, Dataset, list[str], dict[str, Any]]:
    ranking = ranking_job(session, job_id, error=Unprocessable, field="job_id: ",
                          wrong_kind="; a policy check trains on a ranking's top K (or an export_id's demos)",
                          then="check its top K", show_progress=False)
    dataset = session.get(Dataset, ranked_dataset_id(ranking))
    assert dataset is not None
    names = list(session.scalars(select(IndexedDemo.name).join(RankedDemo, RankedDemo.demo_id == IndexedDemo.id)
                                 .where(RankedDemo.job_id == ranking.id).order_by(RankedDemo.rank)))
    if not 1 <= top_k <= len(names):
        raise Unprocessable(f"top_k: job {job_id} ranked {len(names)} demos; ask for 1 to {len(names)}, got {top_k}")
    return ranking, dataset, names[:top_k], {"job_id": ranking.id, "top_k": top_k}


def _config(hyperparameters: dict[str, Any], seed: int) -> BCRNNConfig:
    values = {"seed": seed, **hyperparameters}
    try:
        return BCRNNConfig.from_json(values)
    except (TypeError, ValueError) as exc:
        raise Unprocessable(f"hyperparameters: {exc}") from exc


def submit(session: Session, queue: JobQueue, principal: Principal, *, export_id: int | None = None,
           job_id: int | None = None, top_k: int | None = None, episodes: int = 50, seed: int = 0,
           hyperparameters: dict[str, Any] | None = None, compare: bool = False, videos: int = 0,
           horizon: int | None = None) -> Job:
    """Queue a policy check of an export's demos, or of the top K of a ranking (exactly one of them)."""
    if (export_id is None) == (job_id is None):
        raise Unprocessable("give export_id, or job_id with top_k")
    if not 1 <= episodes <= MAX_EPISODES:
        raise Unprocessable(f"episodes: from 1 to {MAX_EPISODES}, got {episodes}")
    if not 0 <= videos <= min(MAX_VIDEOS, episodes):
        raise Unprocessable(f"videos: from 0 to {min(MAX_VIDEOS, episodes)} (at most the episodes), got {videos}")
    if export_id is not None:
        if top_k is not None:
            raise Unprocessable("top_k: an export's demos are chosen already; give top_k with a job_id")
        parent, dataset, demos, source = _from_export(session, export_id)
    else:
        if top_k is None:
            raise Unprocessable("top_k: how many of the ranking's best demos to train on")
        assert job_id is not None
        parent, dataset, demos, source = _from_ranking(session, job_id, top_k)
    config = _config(hyperparameters or {}, seed)
    try:
        simulation = simulation_of(dataset.env_args, config.obs_keys, horizon=horizon, have_obs=list(dataset.obs_keys))
    except NotSimulatable as exc:
        raise Unprocessable(f"dataset {dataset.id} ({dataset.name}) cannot be simulated: {exc}") from exc
    runs: dict[str, list[str]] = {"selection": demos}
    if compare:
        every = list(session.scalars(select(IndexedDemo.name).where(IndexedDemo.dataset_id == dataset.id)
                                     .order_by(IndexedDemo.number)))
        runs["all"] = every
        drawn = set(random.Random(seed).sample(every, len(demos)))
        runs["random"] = [name for name in every if name in drawn]  # in the file's order
    job = store.new_job(session, kind=JobKind.policy, dataset_id=dataset.id, parent_job_id=parent.id,
                        method="bc_rnn", created_by=principal.name, parameters={
                            "source": source, "runs": runs, "episodes": episodes, "seed": seed,
                            "hyperparameters": dict(hyperparameters or {}), "config": config.to_json(),
                            "horizon": simulation.horizon, "horizon_from": simulation.horizon_from,
                            "compare": compare, "videos": videos})
    enqueue_after_commit(session, queue, job.id)
    return job


# ------------------------------------------------------------------ body and output


def _summary(run: dict[str, Any]) -> dict[str, Any]:
    """A run's numbers for the job's metrics: everything but the per-episode seeds and the config."""
    return {k: v for k, v in run.items() if k not in ("per_episode", "config", "videos")}


def run(job: JobContext) -> None:
    from worker.policy.check import Simulation, run_policy_check

    params = job.parameters
    inputs = job.inputs()["dataset"]
    path = job.dataset_path(inputs["blob_key"])
    with job.database.transaction(write=False) as session:
        dataset = session.get(Dataset, job.claim.read_dataset_id)
        if dataset is None:
            raise store.InputsGone(f"dataset {job.claim.read_dataset_id} is gone")
        env_args = dict(dataset.env_args or {})
    simulation = Simulation(env_args, params["horizon"], params["horizon_from"])
    config = BCRNNConfig.from_json(params["config"])
    runs: dict[str, list[str]] = params["runs"]
    workers = job.settings.policy_workers
    if workers is None:
        workers = max(1, min(os.cpu_count() or 1, params["episodes"]))
    results: dict[str, dict[str, Any]] = {}
    videos: list[Path] = []
    share = 1.0 / len(runs)
    for i, (name, demos) in enumerate(runs.items()):

        def progress(fraction: float, message: str, i: int = i, name: str = name) -> None:
            job.beat.report(min(0.99, (i + fraction) * share), f"{name} ({len(runs[name])} demos): {message}")

        check = run_policy_check(path, demos, config, simulation=simulation, episodes=params["episodes"],
                                 seed=params["seed"], workers=workers,
                                 videos=params["videos"] if name == "selection" else 0,
                                 video_size=job.settings.video_size, video_stride=job.settings.video_stride,
                                 work_dir=job.work / name, progress=progress)
        results[name] = check.to_json()
        videos += [v.path for v in check.videos]
    job.beat.check()
    document = {"source": params["source"], "episodes": params["episodes"], "seed": params["seed"],
                "horizon": params["horizon"], "horizon_from": params["horizon_from"], "runs": results}
    out = job.work / FILENAME
    out.write_text(json.dumps(document, indent=1))
    stored: list[str] = []
    try:
        for file in videos:
            key = job.output_key(file.name)
            job.blobs.put_file(key, file)
            stored.append(key)
        job.store_output(out, FILENAME, {
            "source": params["source"], "episodes": params["episodes"], "seed": params["seed"],
            "horizon": params["horizon"], "runs": {name: _summary(r) for name, r in results.items()},
            "videos": results["selection"]["videos"]})
    except BaseException:
        for key in stored:
            job.blobs.delete(key)
        raise
