"""What the two ranking kinds, `train` (`train.py`) and `score` (`score.py`), share: the submit checks of the
datasets they read and the demos they rank, and the step that ranks those demos and stores the ranking, each
demo's segment timeline and (a train job's) model, then queues the recording of the whole ranking
(`DISCERN_RECORD_RANKINGS`). Not a kind itself: `BODIES` has no entry for it.
"""

from __future__ import annotations

import functools
import logging
import math
import tarfile
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from sqlalchemy import select
from sqlalchemy.orm import Session

from server.errors import Unprocessable
from server.jobs import store
from server.jobs.context import JobContext
from server.jobs.kinds.recording import queue_ranking_recording
from server.models import Dataset, IndexedDemo
from worker.demofile import DemoFile, DemoFileError
from worker.l2d.agreement import agreement
from worker.l2d.data import (
    Demo,
    DemoScore,
    Ranking,
    RankingMethod,
    Scored,
    SegmentScores,
    labels_from_masks,
    load_demos,
)
from worker.l2d.gmm import QualityGMM
from worker.methods import LABEL_FREE, obs_keys_of, score_each

if TYPE_CHECKING:  # torch: loaded by the bodies, in a worker
    from worker.l2d.pipeline import L2D

log = logging.getLogger("discern.worker")


# ------------------------------------------------------------------ submit


def referenced_dataset(session: Session, dataset_id: int, field: str) -> Dataset:
    dataset = session.get(Dataset, dataset_id)
    if dataset is None:
        raise Unprocessable(f"{field}: no dataset with id {dataset_id}")
    return dataset


def check_obs_keys(dataset: Dataset, keys: tuple[str, ...] | list[str], why: str) -> None:
    missing = [k for k in keys if k not in dataset.obs_keys]
    if missing:
        raise Unprocessable(
            f"dataset {dataset.id} ({dataset.name!r}) lacks the obs keys {why}: {', '.join(missing)}; "
            f"it has: {', '.join(sorted(dataset.obs_keys)) or 'none'}"
        )


def demos_to_rank(session: Session, dataset: Dataset, scope: str) -> list[str]:
    query = select(IndexedDemo.name).where(IndexedDemo.dataset_id == dataset.id).order_by(IndexedDemo.number)
    if scope == "unlabeled":
        query = query.where(IndexedDemo.label.is_(None))
    names = list(session.scalars(query))
    if not names:
        raise Unprocessable(f"dataset {dataset.id} ({dataset.name!r}) has no unlabeled demos to rank; "
                            "ask for scope 'all' to rank every demo")
    return names


# ------------------------------------------------------------------ bodies and output


def finite(demos: list[Demo], skipped: dict[str, str]) -> list[Demo]:
    """The demos whose chosen observations are all finite; the others go into `skipped` with the reason.

    A NaN from a gap in a recording would make every score NaN (and the GMM refuse them); one bad demo
    should not stop the other thousand from being ranked, so it is left out and reported in the metrics.
    """
    kept = []
    for demo in demos:
        bad = demo.non_finite_keys()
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


def unpack(archive: Path, directory: Path) -> Path:
    """A model archive a train job stored (`_pack`), back into the folder it was made from."""
    with tarfile.open(archive) as tar:
        tar.extractall(directory, filter="data")
    return directory


@dataclass
class LabelCheck:
    """What a ranking body measured of its method against the user's labels, before ranking: the held-out
    scores of each fold (or of the labelled demos, for a label-free method), or why there are none."""

    groups: list[tuple[list[DemoScore], dict[str, str]]] = field(default_factory=list)
    note: str = ""
    folds: int = 0
    seconds: float | None = None
    labels: dict[str, str] = field(default_factory=dict)  # every label the job was given, for the cut


def rank_and_store(job: JobContext, method: RankingMethod, ranked_key: str, metrics: dict[str, Any], *,
                   model: L2D | None = None, label_check: LabelCheck | None = None,
                   trained_on: frozenset[str] = frozenset()) -> None:
    """Score the demos to rank (the critic once), then store the ranking, the timelines and `model` (the method
    just fitted, to keep) in one transaction with `succeeded`; queue the ranking's recording after. The metrics
    also keep what makes the ranking checkable (`ranking_checks`): the segment plots' one scale, the default
    cut, what the score is, and its agreement with `label_check`'s labels and with the file's quality masks
    (over the ranked demos not in `trained_on`)."""
    claim, beat = job.claim, job.beat
    names: list[str] = claim.parameters["rank_demos"]
    beat.report(0.9, f"scoring {len(names)} demos")
    ranked = finite(load_demos(job.dataset_path(ranked_key), demos=names, obs_keys=obs_keys_of(method)),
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
    beat.report(0.95, "checking the ranking")
    metrics.update(ranking_checks(method, ranking, scored.timelines, job.dataset_path(ranked_key),
                                  label_check or LabelCheck(note="not measured"), trained_on))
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


# ------------------------------------------------------------------ what makes a ranking checkable


CRITIC_UNITS = "standard deviations of the labeled demos' segment scores (mean 0), averaged over the ensemble"


def segment_scale(method: RankingMethod, timelines: list[SegmentScores]) -> dict[str, Any] | None:
    """One y scale for every segment plot of the ranking (its lowest and highest segment score, widened to the
    GMM's boundaries) and those boundaries; None for a method that scores no segments."""
    values = [float(v) for line in timelines for v in line.critic]
    if not values:
        return None
    gmm = getattr(method, "gmm", None)
    boundaries: list[dict[str, Any]] = []
    assignment = None
    if isinstance(gmm, QualityGMM) and gmm.mixture.means_.shape[1] == 1:
        order, edges = gmm.boundaries()
        boundaries = [{"at": float(at), "below": gmm.component_labels[order[i]],
                       "above": gmm.component_labels[order[i + 1]]} for i, at in enumerate(edges)]
        assignment = "monotone" if gmm.monotone else "most_probable"
    marks = values + [b["at"] for b in boundaries]
    return {"low": min(marks), "high": max(marks), "boundaries": boundaries, "assignment": assignment,
            "units": CRITIC_UNITS}


def in_critic_units(method: RankingMethod, scores: list[DemoScore]) -> bool:
    """Whether each demo's score is its mean segment critic score, so the segment scale's GMM boundaries can be
    drawn on a histogram of the scores: scoring mean_critic with no departure that changed a score."""
    config = getattr(method, "config", None)
    return (method.name not in LABEL_FREE and config is not None and config.scoring == "mean_critic"
            and all(s.mean_critic is not None and math.isclose(s.score, s.mean_critic, abs_tol=1e-9)
                    for s in scores))


def score_meaning(method: RankingMethod, scores: list[DemoScore]) -> str:
    """One sentence on what the score that ranks is, for the scoring this job used."""
    config = getattr(method, "config", None)
    if method.name in LABEL_FREE or config is None:
        return (f"The score is {method.name}'s own measure of each whole demo (higher is better); it learns "
                "nothing from labels.")
    if config.scoring == "fraction_good":
        return ("The score is the share of the demo's segments the GMM puts in the good component, the mean "
                "critic score breaking ties.")
    if config.scoring == "rank_gmm":
        return ("The score is the probability, under a GMM of the demos' mean and variance of segment ranks, "
                "that the demo is good.")
    if in_critic_units(method, scores):
        return "The score is the mean critic score of the demo's segments (higher is better)."
    parts = []
    if config.task_cues:
        parts.append("joined by the task cues the labels weight (where they beat shuffled labels)")
    if config.propagation > 0:
        parts.append("spread over the demos whose motion is most alike")
    return ("The score starts from the mean critic score of the demo's segments, standardised over the demos "
            f"ranked, {' and '.join(parts) or 'combined with the labels evidence'}; higher is better, and it is "
            "not in the units of the segment plot.")


def default_top_k(ranking: Ranking, labels: dict[str, str]) -> int:
    """Where a top-K selection starts: the demos the GMM predicts good; without a GMM (or none predicted good),
    the labels' share of good demos of the ranking; at least one."""
    n = len(ranking.scores)
    predicted = sum(1 for s in ranking.scores if s.label == "good")
    if predicted:
        return predicted
    share = sum(1 for v in labels.values() if v == "good") / len(labels) if labels else 0.5
    return max(1, min(n, round(share * n)))


def _mask_labels(path: Path) -> tuple[dict[str, str], str]:
    try:
        with DemoFile(path) as f:
            return labels_from_masks(f.masks), ""
    except DemoFileError as exc:
        return {}, f"the file's quality masks cannot be read: {exc}"


def ranking_checks(method: RankingMethod, ranking: Ranking, timelines: list[SegmentScores], ranked_path: Path,
                   label_check: LabelCheck, trained_on: frozenset[str]) -> dict[str, Any]:
    """The metrics that make a ranking checkable; the agreement figures at the default cut's share."""
    k = default_top_k(ranking, label_check.labels)
    cut = k / len(ranking.scores)
    checks: dict[str, Any] = {"labels": None, "labels_note": label_check.note, "labels_folds": label_check.folds,
                              "masks": None, "masks_note": "", "seconds": label_check.seconds}
    if label_check.groups:
        checks["labels"] = agreement(label_check.groups, cut, seed=0).to_json()
    masks, checks["masks_note"] = _mask_labels(ranked_path)
    if masks and not checks["masks_note"]:
        held_out = [s for s in ranking.scores if s.demo in masks and s.demo not in trained_on]
        if len(held_out) < 2:
            checks["masks_note"] = (f"{len(held_out)} ranked demo(s) not trained on are in the quality masks; "
                                    "at least 2 are needed")
        else:
            checks["masks"] = agreement([(held_out, masks)], cut, seed=0).to_json()
    elif not checks["masks_note"]:
        checks["masks_note"] = "the file has no quality masks (better / okay / worse)"
    out: dict[str, Any] = {"default_top_k": k, "score_meaning": score_meaning(method, ranking.scores),
                           "score_in_critic_units": in_critic_units(method, ranking.scores), "checks": checks}
    scale = segment_scale(method, timelines)
    if scale is not None:
        out["segment_scale"] = scale
    return out
