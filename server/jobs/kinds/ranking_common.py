"""What the two ranking kinds, `train` (`train.py`) and `score` (`score.py`), share: the submit checks of the
datasets they read and the demos they rank, and the step that ranks those demos and stores the ranking, each
demo's segment timeline and (a train job's) model, then queues the recording of the whole ranking
(`DISCERN_RECORD_RANKINGS`). Not a kind itself: `BODIES` has no entry for it.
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

from server.errors import Unprocessable
from server.jobs import store
from server.jobs.context import JobContext
from server.jobs.kinds.recording import queue_ranking_recording
from server.models import Dataset, IndexedDemo
from worker.l2d.data import Demo, Ranking, RankingMethod, Scored, load_demos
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


def unpack(archive: Path, directory: Path) -> Path:
    """A model archive a train job stored (`_pack`), back into the folder it was made from."""
    with tarfile.open(archive) as tar:
        tar.extractall(directory, filter="data")
    return directory


def rank_and_store(job: JobContext, method: RankingMethod, ranked_key: str, metrics: dict[str, Any], *,
                   model: L2D | None = None) -> None:
    """Score the demos to rank (the critic once), then store the ranking, the timelines and `model` (the method
    just fitted, to keep) in one transaction with `succeeded`; queue the ranking's recording after."""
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
