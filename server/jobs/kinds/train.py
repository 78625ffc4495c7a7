"""Train jobs: a method fitted on a dataset's labels ranks demos (that dataset's or another's), and the
ranking, each demo's segment timeline and the model are stored (`ranking_common.rank_and_store`).

Submit reads the labels then (later label edits do not change the job) and fixes the demos to rank. A train
job of a label-free method fits nothing, keeps no model and ranks the demos it was given.
"""

from __future__ import annotations

import time
from collections import Counter
from typing import Any

from sqlalchemy.orm import Session

from server.auth.service import Principal
from server.errors import Unprocessable
from server.jobs import store
from server.jobs.context import JobContext
from server.jobs.hyperparameters import build_config
from server.jobs.kinds.ranking_common import (
    LabelCheck,
    check_obs_keys,
    demos_to_rank,
    finite,
    rank_and_store,
    referenced_dataset,
)
from server.jobs.queue import JobQueue
from server.jobs.schemas import JobCreate
from server.jobs.service import enqueue_after_commit
from server.labeler_labels import training_labels
from server.models import Dataset, Job, JobKind
from worker.demofile import demo_sort_key
from worker.l2d.agreement import cross_validate
from worker.l2d.config import L2DConfig
from worker.l2d.data import Demo, NotEnoughLabels, ProgressFn, check_labels, load_demos
from worker.l2d.processes import processes_at_once
from worker.methods import LABEL_FREE, SAVABLE, FitThenScore, make_method, obs_keys_of, savable_class, score_each

TRAINABLE = SAVABLE + LABEL_FREE  # what a train job may use; the label-free ones save no model
# The label check (agreement with the user's labels): folds of the labeled demos (Settings.agreement_folds
# unless the job says), each fitted with one model and this share of the job's contrastive and critic steps,
# so the check adds folds x FOLD_BUDGET members' training (3 folds, half the steps: a member and a half), the
# folds side by side on a CPU as the members are (docs/agreement.md measured 37 % more when the members still
# trained in rounds of two and the folds one after another).
FOLD_BUDGET = 0.5


# ------------------------------------------------------------------ submit


def _label_snapshot(session: Session, dataset: Dataset) -> dict[str, str]:
    """The labels to fit on, by the dataset's consensus rule over its labelers' labels (`latest` by default)."""
    return training_labels(session, dataset)


def _check_labels(snapshot: dict[str, str], config: L2DConfig, dataset: Dataset) -> None:
    """The library's own rule (fewer than two quality levels, or too few demos per level), as a 422."""
    try:
        check_labels(snapshot, config.min_demos_per_level)
    except NotEnoughLabels as exc:
        raise Unprocessable(f"dataset {dataset.id} ({dataset.name!r}) cannot train a model: {exc}") from None


def submit(session: Session, queue: JobQueue, body: JobCreate, principal: Principal) -> Job:
    if body.model_job_id is not None:
        raise Unprocessable("model_job_id: only score jobs use another job's model")
    method = body.method or "l2d"
    if method not in TRAINABLE:
        raise Unprocessable(f"method: unknown or unsupported method {method!r}; jobs train one of: "
                            f"{', '.join(TRAINABLE)}")
    label_free = method in LABEL_FREE
    folds = body.agreement_folds  # None: the worker's setting (Settings.agreement_folds) when the job runs
    if folds == 1:
        raise Unprocessable("agreement_folds: cross-validation needs at least 2 folds; 0 turns the check off")
    if label_free and body.hyperparameters:
        raise Unprocessable(f"hyperparameters: {method} needs no labels and has no hyperparameters; send none")
    config = build_config(body.hyperparameters)
    # What the method reads: L2DConfig's obs keys for a learned one, its own (maybe none) for a label-free one.
    keys = obs_keys_of(make_method(method)) if label_free else config.obs_keys
    dataset = referenced_dataset(session, body.dataset_id, "dataset_id")
    check_obs_keys(dataset, keys, "to train on" if not label_free else f"{method} reads")
    ranked = dataset
    if body.target_dataset_id is not None and body.target_dataset_id != dataset.id:
        ranked = referenced_dataset(session, body.target_dataset_id, "target_dataset_id")
        check_obs_keys(ranked, keys, "the model is trained on" if not label_free else f"{method} reads")
    snapshot = _label_snapshot(session, dataset)
    if not label_free:  # a label-free method ranks a dataset no one has labeled; the snapshot is only a record
        _check_labels(snapshot, config, dataset)
    scope = body.scope or ("unlabeled" if ranked is dataset else "all")
    job = store.new_job(
        session, kind=JobKind.train, dataset_id=dataset.id,
        target_dataset_id=None if ranked is dataset else ranked.id, method=method, created_by=principal.name,
        parameters={"config": None if label_free else config.to_json(), "hyperparameters": body.hyperparameters,
                    "labels": snapshot, "scope": scope, "rank_demos": demos_to_rank(session, ranked, scope),
                    "agreement_folds": folds},
    )
    enqueue_after_commit(session, queue, job.id)
    return job


# ------------------------------------------------------------------ body and output


def run(job: JobContext) -> None:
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
    labeled = finite(load_demos(job.dataset_path(inputs["dataset"]["blob_key"]),
                                demos=sorted(labels, key=demo_sort_key), obs_keys=config.obs_keys,
                                labels=labels), skipped)
    job.beat.check()
    folds = _folds(job)
    method = savable_class(claim.method or "l2d")(config)  # what is not label-free keeps its model
    fit_started = time.monotonic()
    method.fit(labeled, progress=job.beat.scaled(0.05, 0.7 if folds else 0.9))
    fit_seconds = time.monotonic() - fit_started
    check = _label_check(claim.method or "l2d", config, labeled, folds, job.beat.scaled(0.7, 0.9))
    check.labels = labels
    metrics: dict[str, Any] = {
        "train_demos": len(labeled),
        "label_counts": dict(sorted(Counter(d.label for d in labeled).items())),
        "fit_seconds": round(fit_seconds, 3),
        "skipped_demos": skipped,
    }
    metrics.update({f"final_{name}_loss": round(float(losses[-1]), 6)
                    for name, losses in getattr(method, "history", {}).items() if losses})
    trained_on = frozenset(labels) if inputs["ranked"]["id"] == inputs["dataset"]["id"] else frozenset()
    rank_and_store(job, method, inputs["ranked"]["blob_key"], metrics, model=method, label_check=check,
                   trained_on=trained_on)


def _folds(job: JobContext) -> int:
    """The job's folds of the label check: as it asked, else the worker's setting; jobs queued before the
    check existed have no entry, and run none."""
    folds = job.parameters.get("agreement_folds", 0)
    return job.settings.agreement_folds if folds is None else folds


def fold_config(config: L2DConfig) -> L2DConfig:
    """The reduced budget each fold of the label check is fitted with: one model, FOLD_BUDGET of the steps."""
    return config.replace(ensemble_size=1, contrastive_steps=max(1, round(config.contrastive_steps * FOLD_BUDGET)),
                          critic_steps=max(1, round(config.critic_steps * FOLD_BUDGET)))


def _label_check(method_name: str, config: L2DConfig, labeled: list[Demo], folds: int,
                 progress: ProgressFn) -> LabelCheck:
    """Cross-validate the method on the labeled demos (folds 0: not asked for), the folds side by side on a CPU
    (`processes_at_once`, the rule of the ensemble's members)."""
    if not folds:
        return LabelCheck(note="not asked for (agreement_folds 0)")
    from worker.l2d.pipeline import resolve_device

    started = time.monotonic()
    try:
        groups = cross_validate(labeled, FitThenScore(method_name, fold_config(config)), folds=folds,
                                min_per_level=config.min_demos_per_level, seed=config.seed, progress=progress,
                                processes=processes_at_once(folds, resolve_device(config.device)))
    except NotEnoughLabels as exc:
        return LabelCheck(note=f"no cross-validation: {exc}", folds=folds)
    return LabelCheck(groups, folds=folds, seconds=round(time.monotonic() - started, 3))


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
    check = LabelCheck(note="not asked for (agreement_folds 0)")
    labels: dict[str, str] = job.parameters.get("labels") or {}
    if _folds(job) and labels:
        # nothing is fitted, so the labeled demos are ranked directly: no fold is needed to hold them out
        labeled = finite(load_demos(job.dataset_path(job.inputs()["dataset"]["blob_key"]),
                                    demos=sorted(labels, key=demo_sort_key), obs_keys=obs_keys_of(method),
                                    labels=labels), {})
        check = LabelCheck([(score_each(method, labeled, {}), labels)], labels=labels)
    elif not labels:
        check.note = "no labels to compare with"
    rank_and_store(job, method, ranked_key, metrics, label_check=check)
