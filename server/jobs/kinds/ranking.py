"""Ranking jobs, `train` and `score`: a method fitted on a dataset's labels (or an earlier job's model) ranks
demos, and the ranking, each demo's segment timeline and the model are stored.

Submit reads the labels then (later label edits do not change the job) and fixes the demos to rank. A train
job of a label-free method fits nothing, keeps no model and ranks the demos it was given. A succeeded ranking
queues the recording of its whole ranking (`DISCERN_RECORD_RANKINGS`).
"""

from __future__ import annotations

import functools
import logging
import tarfile
import time
from collections import Counter
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.auth.service import Principal
from server.errors import Conflict, Unprocessable
from server.jobs import store
from server.jobs.context import JobContext
from server.jobs.hyperparameters import build_config
from server.jobs.kinds.recording import queue_ranking_recording
from server.jobs.queue import JobQueue
from server.jobs.schemas import JobCreate
from server.jobs.service import a_kind, enqueue_after_commit
from server.models import Dataset, IndexedDemo, Job, JobKind, JobStatus
from worker.demofile import demo_sort_key
from worker.l2d.config import L2DConfig
from worker.l2d.data import Demo, NotEnoughLabels, Ranking, RankingMethod, Scored, check_labels, load_demos
from worker.methods import LABEL_FREE, SAVABLE, make_method, obs_keys_of, savable_class, score_each

if TYPE_CHECKING:  # torch: loaded by the bodies, in a worker
    from worker.l2d.pipeline import L2D

log = logging.getLogger("discern.worker")

TRAINABLE = SAVABLE + LABEL_FREE  # what a train job may use; the label-free ones save no model


# ------------------------------------------------------------------ submit


def _referenced_dataset(session: Session, dataset_id: int, field: str) -> Dataset:
    dataset = session.get(Dataset, dataset_id)
    if dataset is None:
        raise Unprocessable(f"{field}: no dataset with id {dataset_id}")
    return dataset


def _check_obs_keys(dataset: Dataset, keys: tuple[str, ...] | list[str], why: str) -> None:
    missing = [k for k in keys if k not in dataset.obs_keys]
    if missing:
        raise Unprocessable(
            f"dataset {dataset.id} ({dataset.name!r}) lacks the obs keys {why}: {', '.join(missing)}; "
            f"it has: {', '.join(sorted(dataset.obs_keys)) or 'none'}"
        )


def _demos_to_rank(session: Session, dataset: Dataset, scope: str) -> list[str]:
    query = select(IndexedDemo.name).where(IndexedDemo.dataset_id == dataset.id).order_by(IndexedDemo.number)
    if scope == "unlabeled":
        query = query.where(IndexedDemo.label.is_(None))
    names = list(session.scalars(query))
    if not names:
        raise Unprocessable(f"dataset {dataset.id} ({dataset.name!r}) has no unlabeled demos to rank; "
                            "ask for scope 'all' to rank every demo")
    return names


def _label_snapshot(session: Session, dataset: Dataset) -> dict[str, str]:
    rows = session.execute(select(IndexedDemo.name, IndexedDemo.label).where(IndexedDemo.dataset_id == dataset.id,
                                                                              IndexedDemo.label.is_not(None)))
    return {name: label.value for name, label in sorted(rows, key=lambda r: demo_sort_key(r[0]))
            if label is not None}  # none is: the WHERE; said again for the type


def _check_labels(snapshot: dict[str, str], config: L2DConfig, dataset: Dataset) -> None:
    """The library's own rule (fewer than two quality levels, or too few demos per level), as a 422."""
    try:
        check_labels(snapshot, config.min_demos_per_level)
    except NotEnoughLabels as exc:
        raise Unprocessable(f"dataset {dataset.id} ({dataset.name!r}) cannot train a model: {exc}") from None


def submit(session: Session, queue: JobQueue, body: JobCreate, principal: Principal) -> Job:
    """POST /jobs: a train job (the default) or a score job; exports and recordings have endpoints of their own."""
    if body.kind == JobKind.export:
        raise Unprocessable("kind: exports are made with POST /api/v1/exports")
    if body.kind == JobKind.recording:
        raise Unprocessable("kind: recordings are made with POST /api/v1/recordings")
    if body.kind == JobKind.train:
        return _submit_train(session, queue, body, principal)
    return _submit_score(session, queue, body, principal)


def _submit_train(session: Session, queue: JobQueue, body: JobCreate, principal: Principal) -> Job:
    if body.model_job_id is not None:
        raise Unprocessable("model_job_id: only score jobs use another job's model")
    method = body.method or "l2d"
    if method not in TRAINABLE:
        raise Unprocessable(f"method: unknown or unsupported method {method!r}; jobs train one of: "
                            f"{', '.join(TRAINABLE)}")
    label_free = method in LABEL_FREE
    if label_free and body.hyperparameters:
        raise Unprocessable(f"hyperparameters: {method} needs no labels and has no hyperparameters; send none")
    config = build_config(body.hyperparameters)
    # What the method reads: L2DConfig's obs keys for a learned one, its own (maybe none) for a label-free one.
    keys = obs_keys_of(make_method(method)) if label_free else config.obs_keys
    dataset = _referenced_dataset(session, body.dataset_id, "dataset_id")
    _check_obs_keys(dataset, keys, "to train on" if not label_free else f"{method} reads")
    ranked = dataset
    if body.target_dataset_id is not None and body.target_dataset_id != dataset.id:
        ranked = _referenced_dataset(session, body.target_dataset_id, "target_dataset_id")
        _check_obs_keys(ranked, keys, "the model is trained on" if not label_free else f"{method} reads")
    snapshot = _label_snapshot(session, dataset)
    if not label_free:  # a label-free method ranks a dataset no one has labeled; the snapshot is only a record
        _check_labels(snapshot, config, dataset)
    scope = body.scope or ("unlabeled" if ranked is dataset else "all")
    job = store.new_job(
        session, kind=JobKind.train, dataset_id=dataset.id,
        target_dataset_id=None if ranked is dataset else ranked.id, method=method, created_by=principal.name,
        parameters={"config": None if label_free else config.to_json(), "hyperparameters": body.hyperparameters,
                    "labels": snapshot, "scope": scope, "rank_demos": _demos_to_rank(session, ranked, scope)},
    )
    enqueue_after_commit(session, queue, job.id)
    return job


def _submit_score(session: Session, queue: JobQueue, body: JobCreate, principal: Principal) -> Job:
    for field, value in (("target_dataset_id", body.target_dataset_id), ("method", body.method)):
        if value is not None:
            raise Unprocessable(f"{field}: not used by score jobs (the model job decides the method)")
    if body.hyperparameters:
        raise Unprocessable("hyperparameters: a score job uses its model's; only train jobs take them")
    if body.model_job_id is None:
        raise Unprocessable("model_job_id: a score job needs the train job whose model it uses")
    parent = session.get(Job, body.model_job_id)
    if parent is None:
        raise Unprocessable(f"model_job_id: no job with id {body.model_job_id}")
    if parent.kind != JobKind.train:
        raise Unprocessable(f"model_job_id: job {parent.id} is {a_kind(parent.kind.value)} job; only train jobs "
                            "have a model")
    if parent.method in LABEL_FREE:
        raise Unprocessable(f"model_job_id: job {parent.id} ranked with {parent.method}, which needs no labels and "
                            f"keeps no model; to rank dataset {body.dataset_id} with it, submit a train job with "
                            f"method {parent.method!r} (or read GET /api/v1/datasets/{body.dataset_id}/suggested-order)")
    if parent.status != JobStatus.succeeded or not parent.output_key:
        raise Conflict(f"job {parent.id} is {parent.status.value}: its model is there once it has succeeded")
    dataset = _referenced_dataset(session, body.dataset_id, "dataset_id")
    config = parent.parameters["config"]
    _check_obs_keys(dataset, config["obs_keys"], f"job {parent.id}'s model was trained on")
    scope = body.scope or "all"
    job = store.new_job(
        session, kind=JobKind.score, dataset_id=dataset.id, parent_job_id=parent.id, method=parent.method,
        created_by=principal.name,
        parameters={"config": config, "model_key": parent.output_key, "scope": scope,
                    "rank_demos": _demos_to_rank(session, dataset, scope)},
    )
    enqueue_after_commit(session, queue, job.id)
    return job


# ------------------------------------------------------------------ bodies


def _finite(demos: list[Demo], skipped: dict[str, str]) -> list[Demo]:
    """The demos whose chosen observations are all finite; the others go into `skipped` with the reason.

    A NaN from a gap in a recording would make every score NaN (and the GMM refuse them); one bad demo
    should not stop the other thousand from being ranked, so it is left out and reported in the metrics.
    """
    kept = []
    for demo in demos:
        bad = [key for key, values in demo.obs.items()
               if values.dtype.kind in "fc" and not np.isfinite(values).all()]
        if bad:
            skipped[demo.name] = f"non-finite values in {', '.join(f'obs/{k}' for k in bad)}"
        else:
            kept.append(demo)
    return kept


def _pack(directory: Path, archive: Path) -> Path:
    with tarfile.open(archive, "w") as tar:
        for path in sorted(directory.iterdir()):
            tar.add(path, arcname=path.name)
    return archive


def _unpack(archive: Path, directory: Path) -> Path:
    with tarfile.open(archive) as tar:
        tar.extractall(directory, filter="data")
    return directory


def train(job: JobContext) -> None:
    """Fit the method on the job's label snapshot, then rank and keep the model; a label-free one only ranks."""
    claim, params = job.claim, job.parameters
    if claim.method in LABEL_FREE:
        _rank_label_free(job)
        return
    config = L2DConfig.from_json(params["config"])
    inputs = job.inputs()
    labels: dict[str, str] = params["labels"]
    job.beat.report(0.0, f"loading {len(labels)} labeled demos")
    skipped: dict[str, str] = {}
    labeled = _finite(load_demos(job.dataset_path(inputs["dataset"]["blob_key"]),
                                 demos=sorted(labels, key=demo_sort_key), obs_keys=config.obs_keys,
                                 labels=labels), skipped)
    job.beat.check()
    method = savable_class(claim.method or "l2d")(config)  # what is not label-free keeps its model
    fit_started = time.monotonic()
    method.fit(labeled, progress=job.beat.scaled(0.05, 0.9))
    fit_seconds = time.monotonic() - fit_started
    metrics: dict[str, Any] = {
        "train_demos": len(labeled),
        "label_counts": dict(sorted(Counter(d.label for d in labeled).items())),
        "fit_seconds": round(fit_seconds, 3),
        "skipped_demos": skipped,
    }
    metrics.update({f"final_{name}_loss": round(float(losses[-1]), 6)
                    for name, losses in getattr(method, "history", {}).items() if losses})
    _rank_and_store(job, method, inputs["ranked"]["blob_key"], metrics, model=method)


def _rank_label_free(job: JobContext) -> None:
    """A train job of a label-free method: nothing to fit, no model to keep; it ranks the demos it was given."""
    from worker.baselines.smoothness import file_control_rate
    from worker.demofile import DemoFile

    assert job.claim.method is not None
    ranked_key = job.inputs()["ranked"]["blob_key"]
    with DemoFile(job.dataset_path(ranked_key)) as f:
        rate = file_control_rate(f.env_args)
    method = make_method(job.claim.method, control_rate_hz=rate)
    job.beat.report(0.05, f"{job.claim.method} needs no labels: nothing to train")
    metrics: dict[str, Any] = {"train_demos": 0, "label_counts": {}, "fit_seconds": 0.0, "skipped_demos": {}}
    _rank_and_store(job, method, ranked_key, metrics)


def score(job: JobContext) -> None:
    """Rank with the model an earlier train job saved."""
    from worker.methods import load_saved_model

    inputs = job.inputs()
    job.beat.report(0.0, "loading the model")
    model_dir = _unpack(job.blobs.local_path(job.parameters["model_key"]), job.work / "model")
    method = load_saved_model(model_dir, device="auto")  # this worker's device, whatever trained the model
    _rank_and_store(job, method, inputs["ranked"]["blob_key"], {"skipped_demos": {}})


def _rank_and_store(job: JobContext, method: RankingMethod, ranked_key: str, metrics: dict[str, Any], *,
                    model: L2D | None = None) -> None:
    """Score the demos to rank (the critic once), then store the ranking, the timelines and `model` (the method
    just fitted, to keep) in one transaction with `succeeded`; queue the ranking's recording after."""
    claim, beat = job.claim, job.beat
    names: list[str] = claim.parameters["rank_demos"]
    beat.report(0.9, f"scoring {len(names)} demos")
    ranked = _finite(load_demos(job.dataset_path(ranked_key), demos=names, obs_keys=obs_keys_of(method)),
                     metrics["skipped_demos"])
    score_started = time.monotonic()
    if method.name in LABEL_FREE:  # each demo alone: one too short to score is skipped, not fatal
        scored = Scored(score_each(method, ranked, metrics["skipped_demos"]))
    else:  # scores and timelines from one pass of the critic
        scored = method.rank(ranked)
    if not scored.scores:
        raise ValueError(f"none of the {len(names)} demos to rank can be scored: "
                         + "; ".join(f"{k}: {v}" for k, v in list(metrics["skipped_demos"].items())[:5]))
    ranking = Ranking.from_scores(method.name, scored.scores)
    beat.check()
    metrics.update({
        "ranked_demos": len(ranking.scores),
        "segments": int(sum(len(line.starts) for line in scored.timelines)),
        "score_seconds": round(time.monotonic() - score_started, 3),
        "predicted": dict(sorted(Counter(s.label for s in ranking.scores if s.label).items())),
    })
    key = size = None
    undo = None
    if model is not None:
        beat.report(0.97, "saving the model")
        archive = _pack(model.save(job.work / "model"), job.work / "model.tar")
        key, size = job.output_key("model.tar"), archive.stat().st_size
        job.blobs.put_file(key, archive)
        undo = functools.partial(job.blobs.delete, key)
        metrics["model_bytes"] = size
    try:
        store.finish_ranking(job.database, claim, ranking.scores, scored.timelines, output_key=key,
                             output_bytes=size, metrics=metrics, undo=undo)
    except BaseException:
        if undo is not None:
            undo()  # idempotent; covers a failure before the transaction even began
        raise
    if job.settings.record_rankings:
        _queue_recording(job)


def _queue_recording(job: JobContext) -> None:
    """The ranking is stored whatever happens here: a recording that cannot be queued is only logged."""
    try:
        recording_id = queue_ranking_recording(job.database, job.claim.job_id)
        if recording_id is not None and job.enqueue is not None:
            job.enqueue(recording_id)
    except Exception:
        log.exception("could not queue the recording of job %s", job.claim.job_id)
