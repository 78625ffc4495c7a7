"""What a worker does with a job id: claim the job's row, run it with a heartbeat, store the results.

Tasks are idempotent: a message for a job that is not queued (already claimed by another worker, finished,
cancelled) does nothing, and results are written in one transaction together with `succeeded`, only while the
claim holds. This is the job runner's side of the house (issue 17's cut): it reads and writes the state (SQL
rows, blobs, settings) and calls `worker/` for the computing, which knows nothing of jobs, SQL or settings.
"""

from __future__ import annotations

import functools
import logging
import os
import shutil
import socket
import tarfile
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal, Self

import numpy as np

from server.blobstore import BlobNotFound, BlobStore
from server.db import Database
from server.jobs import store
from server.jobs.store import SELECTED_KEY, Claim, ClaimLost
from server.models import JobKind
from server.settings import Settings
from worker.demofile import DemoFileError, add_masks, demo_sort_key, write_subset

log = logging.getLogger("discern.worker")


class ShuttingDown(Exception):
    """This worker is stopping: give the job back to the queue."""


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}:{os.urandom(3).hex()}"


def output_prefix(job_id: int, token: str) -> str:
    """Blob keys of one claim's outputs, so a dead claim's leftovers can be found and removed exactly."""
    return f"jobs/{job_id}/{token}/"


class Heartbeat:
    """Writes the job's progress and heartbeat from a thread of its own, every `interval` seconds.

    Training reports progress only every few steps, and loading or scoring report none, so the heartbeat does
    not wait for them. The training's progress callback calls `report`, which raises once the claim is lost
    (cancelled, reclaimed) or the worker shuts down: that stops training at its next step.
    """

    def __init__(self, database: Database, claim: Claim, interval: float, shutting_down: threading.Event) -> None:
        self.database = database
        self.claim = claim
        self.interval = interval
        self.shutting_down = shutting_down
        self._progress = 0.0
        self._message = "started"
        self._lost = threading.Event()
        self._done = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"heartbeat-job-{claim.job_id}", daemon=True)

    def __enter__(self) -> Self:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._done.set()
        self._thread.join()

    def _run(self) -> None:
        while not self._done.wait(self.interval):
            try:
                if not store.beat(self.database, self.claim, self._progress, self._message):
                    self._lost.set()
                    return
            except Exception:  # the database may be back at the next beat; the reclaimer judges staleness
                log.exception("heartbeat of job %s failed", self.claim.job_id)

    def check(self) -> None:
        if self._lost.is_set():
            raise ClaimLost(f"job {self.claim.job_id} was cancelled or reclaimed")
        if self.shutting_down.is_set():
            raise ShuttingDown(f"worker {self.claim.worker} is shutting down")

    def report(self, fraction: float, message: str) -> None:
        self._progress, self._message = fraction, message
        self.check()

    def scaled(self, low: float, high: float) -> Callable[[float, str], None]:
        """A progress callback for one phase that covers [low, high] of the whole job."""
        return lambda fraction, message: self.report(low + (high - low) * fraction, message)


def _finite(demos: list[Any], skipped: dict[str, str]) -> list[Any]:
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


class JobRunner:
    """Runs one job by id; bound to the queue of a worker process (`discern worker`) or of a test."""

    def __init__(self, database: Database, blobs: BlobStore, settings: Settings, *,
                 enqueue: Callable[[int], None] | None = None, worker: str | None = None) -> None:
        self.database = database
        self.blobs = blobs
        self.settings = settings
        self.enqueue = enqueue
        self.worker = worker or worker_name()
        self.shutting_down = threading.Event()

    def __call__(self, job_id: int) -> None:
        self.run(job_id)

    def run(self, job_id: int) -> None:
        if self.shutting_down.is_set():  # leave the message's job queued for another worker
            if self.enqueue is not None:
                self.enqueue(job_id)
            return
        claim = store.claim(self.database, job_id, self.worker)
        if claim is None:
            log.info("job %s skipped: not queued (claimed elsewhere, finished or cancelled)", job_id)
            return
        log.info("job %s (%s) claimed by %s, attempt %s", job_id, claim.kind.value, self.worker, claim.attempts)
        work = self.settings.work_dir / f"{job_id}-{claim.token}"
        started = time.monotonic()
        try:
            work.mkdir(parents=True, exist_ok=True)
            with Heartbeat(self.database, claim, self.settings.job_heartbeat_seconds, self.shutting_down) as beat:
                bodies = {JobKind.train: self._train, JobKind.score: self._score, JobKind.export: self._export,
                          JobKind.recording: self._record}
                body = bodies.get(claim.kind)
                if body is None:
                    raise ValueError(f"this worker cannot run {claim.kind.value} jobs")
                body(claim, beat, work)
            log.info("job %s succeeded in %.1f s", job_id, time.monotonic() - started)
        except ClaimLost as exc:
            log.info("job %s stopped: %s", job_id, exc)
        except ShuttingDown:
            if store.release(self.database, claim, f"queued again: worker {self.worker} shut down"):
                log.info("job %s given back to the queue", job_id)
                if self.enqueue is not None:
                    self.enqueue(job_id)
        except BlobNotFound as exc:
            log.info("job %s failed: blob %s is missing", job_id, exc)
            store.fail(self.database, claim, f"the stored file {exc.args[0]!r} is missing from the blob store")
        except (DemoFileError, ValueError, store.InputsGone) as exc:  # NotEnoughLabels is a ValueError
            log.info("job %s failed: %s", job_id, exc)
            store.fail(self.database, claim, str(exc))
        except Exception as exc:
            log.exception("job %s failed", job_id)
            store.fail(self.database, claim, f"{type(exc).__name__}: {exc}")
        finally:
            shutil.rmtree(work, ignore_errors=True)

    # ------------------------------------------------------------------ bodies

    def _dataset_path(self, blob_key: str) -> Path:
        return self.blobs.local_path(blob_key)

    def _train(self, claim: Claim, beat: Heartbeat, work: Path) -> None:
        from worker.l2d.config import L2DConfig
        from worker.l2d.data import load_demos
        from worker.methods import LABEL_FREE, make_method

        if claim.method in LABEL_FREE:
            self._rank_label_free(claim, beat, work)
            return
        params = claim.parameters
        config = L2DConfig.from_json(params["config"])
        inputs = store.load_claimed_inputs(self.database, claim)
        labels: dict[str, str] = params["labels"]
        beat.report(0.0, f"loading {len(labels)} labeled demos")
        skipped: dict[str, str] = {}
        train = _finite(load_demos(self._dataset_path(inputs["dataset"]["blob_key"]),
                                   demos=sorted(labels, key=demo_sort_key), obs_keys=config.obs_keys,
                                   labels=labels), skipped)
        beat.check()
        method = make_method(claim.method or "l2d", config)
        fit_started = time.monotonic()
        method.fit(train, progress=beat.scaled(0.05, 0.9))
        fit_seconds = time.monotonic() - fit_started
        metrics: dict[str, Any] = {
            "train_demos": len(train),
            "label_counts": dict(sorted(Counter(d.label for d in train).items())),
            "fit_seconds": round(fit_seconds, 3),
            "skipped_demos": skipped,
        }
        metrics.update({f"final_{name}_loss": round(float(losses[-1]), 6)
                        for name, losses in getattr(method, "history", {}).items() if losses})
        self._rank_and_store(claim, beat, work, method, inputs["ranked"]["blob_key"], metrics, save_model=True)

    def _rank_label_free(self, claim: Claim, beat: Heartbeat, work: Path) -> None:
        """A train job of a label-free method: nothing to fit, no model to keep; it ranks the demos it was given."""
        from worker.baselines.smoothness import file_control_rate
        from worker.demofile import DemoFile
        from worker.methods import make_method

        assert claim.method is not None
        inputs = store.load_claimed_inputs(self.database, claim)
        ranked_key = inputs["ranked"]["blob_key"]
        with DemoFile(self._dataset_path(ranked_key)) as f:
            rate = file_control_rate(f.env_args)
        method = make_method(claim.method, control_rate_hz=rate)
        beat.report(0.05, f"{claim.method} needs no labels: nothing to train")
        metrics: dict[str, Any] = {"train_demos": 0, "label_counts": {}, "fit_seconds": 0.0, "skipped_demos": {}}
        self._rank_and_store(claim, beat, work, method, ranked_key, metrics, save_model=False)

    def _score(self, claim: Claim, beat: Heartbeat, work: Path) -> None:
        from worker.methods import load_saved_model

        params = claim.parameters
        inputs = store.load_claimed_inputs(self.database, claim)
        beat.report(0.0, "loading the model")
        model_dir = _unpack(self.blobs.local_path(params["model_key"]), work / "model")
        method = load_saved_model(model_dir, device="auto")  # this worker's device, whatever trained the model
        self._rank_and_store(claim, beat, work, method, inputs["ranked"]["blob_key"], {"skipped_demos": {}},
                             save_model=False)

    def _rank_and_store(self, claim: Claim, beat: Heartbeat, work: Path, method: Any, ranked_key: str,
                        metrics: dict[str, Any], *, save_model: bool) -> None:
        from worker.l2d.data import Ranking, Scored, load_demos
        from worker.methods import LABEL_FREE, obs_keys_of, score_each

        names: list[str] = claim.parameters["rank_demos"]
        beat.report(0.9, f"scoring {len(names)} demos")
        ranked = _finite(load_demos(self._dataset_path(ranked_key), demos=names, obs_keys=obs_keys_of(method)),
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
        timelines = scored.timelines
        beat.check()
        metrics.update({
            "ranked_demos": len(ranking.scores),
            "segments": int(sum(len(line.starts) for line in timelines)),
            "score_seconds": round(time.monotonic() - score_started, 3),
            "predicted": dict(sorted(Counter(s.label for s in ranking.scores if s.label).items())),
        })
        key = size = None
        undo = None
        if save_model:
            beat.report(0.97, "saving the model")
            archive = _pack(method.save(work / "model"), work / "model.tar")
            key, size = output_prefix(claim.job_id, claim.token) + "model.tar", archive.stat().st_size
            self.blobs.put_file(key, archive)
            undo = functools.partial(self.blobs.delete, key)
            metrics["model_bytes"] = size
        try:
            store.finish_ranking(self.database, claim, ranking.scores, timelines, output_key=key,
                                 output_bytes=size, metrics=metrics, undo=undo)
        except BaseException:
            if undo is not None:
                undo()  # idempotent; covers a failure before the transaction even began
            raise
        if self.settings.record_rankings:
            self._queue_recording(claim.job_id)

    def _queue_recording(self, job_id: int) -> None:
        """The ranking is stored whatever happens here: a recording that cannot be queued is only logged."""
        from server.recordings.service import queue_ranking_recording

        try:
            recording_id = queue_ranking_recording(self.database, job_id)
            if recording_id is not None and self.enqueue is not None:
                self.enqueue(recording_id)
        except Exception:
            log.exception("could not queue the recording of job %s", job_id)

    def _export(self, claim: Claim, beat: Heartbeat, work: Path) -> None:
        params = claim.parameters
        inputs = store.load_claimed_inputs(self.database, claim)
        source = self._dataset_path(inputs["dataset"]["blob_key"])
        demos: list[str] = params["demos"]
        mode = params["mode"]
        target = work / "export.hdf5"
        started = time.monotonic()
        beat.report(0.0, f"writing {len(demos)} demos ({mode})")
        if mode == "subset":
            write_subset(source, target, demos, validated=True)  # checked at upload, immutable since
        else:
            shutil.copyfile(source, target)
        beat.check()
        add_masks(target, {SELECTED_KEY: demos})
        seconds = time.monotonic() - started
        size = target.stat().st_size
        self._store_output(claim, target, params["filename"], {
            "mode": mode, "demos": len(demos), "bytes": size, "seconds": round(seconds, 3),
            "filter_key": SELECTED_KEY})

    def _store_output(self, claim: Claim, path: Path, filename: str, metrics: dict[str, Any]) -> None:
        """Put a job's one file into the blob store and mark the job succeeded; the blob goes again if the job
        cannot be marked (cancelled meanwhile, claim lost)."""
        key = output_prefix(claim.job_id, claim.token) + filename
        size = path.stat().st_size
        self.blobs.put_file(key, path)  # a move, where the blob store is a local directory
        try:
            store.finish_output(self.database, claim, output_key=key, output_bytes=size,
                                metrics=metrics, undo=lambda: self.blobs.delete(key))
        except BaseException:
            self.blobs.delete(key)
            raise

    def _record(self, claim: Claim, beat: Heartbeat, work: Path) -> None:
        from server.recordings.service import FILENAME, load_records
        from worker.recording import DemoRecord, RenderUnavailable, write_recording

        params = claim.parameters
        inputs = store.load_claimed_inputs(self.database, claim)
        assert claim.parent_job_id is not None  # a recording is made of a ranking job
        beat.report(0.0, "reading the segment scores")
        records = [DemoRecord(r["name"], np.asarray(r["starts"]), np.asarray(r["ends"]), np.asarray(r["critic"]),
                              r["labels"], r["score"], r["fraction_good"], r["label"], r["rank"])
                   for r in load_records(self.database, claim.parent_job_id, params["demos"])]
        beat.check()
        target = work / FILENAME
        render: bool | Literal["auto"] = "auto" if params.get("render") is None else params["render"]
        try:
            report = write_recording(
                target, self._dataset_path(inputs["dataset"]["blob_key"]), records, render=render,
                image_size=params["image_size"], frame_stride=params["frame_stride"],
                max_frames=params.get("max_frames"),
                recording_id=f"discern-job{claim.parent_job_id}-recording{claim.job_id}",
                name=f"{inputs['dataset']['name']}: job {claim.parent_job_id}", progress=beat.scaled(0.02, 0.97))
        except RenderUnavailable as exc:  # asked to render on a file or machine that cannot: the user's to fix
            raise ValueError(str(exc)) from exc
        beat.check()
        self._store_output(claim, target, FILENAME, {
            "demos": len(report.demos), "frames": sum(report.frames.values()),
            "frame_sources": dict(sorted(Counter(report.frame_source.values()).items())),
            "notes": report.notes, "bytes": target.stat().st_size, "seconds": round(report.seconds, 3)})


def remove_claim_leftovers(blobs: BlobStore, settings: Settings, job_id: int, token: str) -> None:
    """Delete what a dead claim may have left: blobs under its prefix, its scratch folder on this machine."""
    if not token:
        return
    for key in blobs.keys(output_prefix(job_id, token)):
        blobs.delete(key)
    shutil.rmtree(settings.work_dir / f"{job_id}-{token}", ignore_errors=True)

