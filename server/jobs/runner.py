"""What a worker does with a job id: claim the job's row, run its kind's body with a heartbeat, and settle it.

Tasks are idempotent: a message for a job that is not queued (already claimed by another worker, finished,
cancelled) does nothing, and results are written in one transaction together with `succeeded`, only while the
claim holds. This is the job runner's side of the house (issue 17's cut): it reads and writes the state (SQL
rows, blobs, settings) and calls `worker/` for the computing, which knows nothing of jobs, SQL or settings.
What each kind does is in `server/jobs/kinds/` (`BODIES`); what is shared stays here (claim, heartbeat, stop,
failure, clean-up), in `context.py` (what a body gets, storing one output) and in `store.py` (the row's life).
"""

from __future__ import annotations

import logging
import os
import shutil
import socket
import threading
import time
from collections.abc import Callable
from typing import Self

from server.blobstore import BlobNotFound, BlobStore
from server.db import Database
from server.jobs import store
from server.jobs.context import JobContext, output_prefix
from server.jobs.kinds import BODIES
from server.jobs.store import Claim, ClaimLost
from server.settings import Settings
from worker.demofile import DemoFileError

log = logging.getLogger("discern.worker")


class ShuttingDown(Exception):
    """This worker is stopping: give the job back to the queue."""


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}:{os.urandom(3).hex()}"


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
                body = BODIES.get(claim.kind)
                if body is None:
                    raise ValueError(f"this worker cannot run {claim.kind.value} jobs")
                body(JobContext(claim, beat, work, self.database, self.blobs, self.settings, self.enqueue))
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


def remove_claim_leftovers(blobs: BlobStore, settings: Settings, job_id: int, token: str) -> None:
    """Delete what a dead claim may have left: blobs under its prefix, its scratch folder on this machine."""
    if not token:
        return
    for key in blobs.keys(output_prefix(job_id, token)):
        blobs.delete(key)
    shutil.rmtree(settings.work_dir / f"{job_id}-{token}", ignore_errors=True)

