"""`discern worker`: a Huey consumer that runs jobs, plus the sweep that recovers jobs whose worker died.

At start, and then every `sweep_seconds`, a worker (1) queues again, or fails after too many tries, the running
jobs whose heartbeat went stale (their worker was killed or lost its machine), removing what the dead claim
left behind; (2) enqueues queued jobs whose message may be lost (all of them at start; later only those older
than the stale limit while the queue is empty). Extra messages are harmless, since running a job needs its claim.
On SIGINT or SIGTERM the worker stops its jobs at their next step and gives them back to the queue.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType

from huey.consumer import ConsumerStopped

from server.blobstore import BlobStore, blob_store_from_settings
from server.db import Database
from server.jobs import store
from server.jobs.queue import JobQueue, make_queue
from server.jobs.runner import JobRunner, remove_claim_leftovers
from server.settings import Settings

log = logging.getLogger("discern.worker")


class Sweeper:
    """Reclaims stale jobs and re-enqueues lost messages, in a thread of the worker process."""

    def __init__(self, database: Database, blobs: BlobStore, queue: JobQueue, settings: Settings) -> None:
        self.database = database
        self.blobs = blobs
        self.queue = queue
        self.settings = settings
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="sweeper", daemon=True)

    def sweep(self, *, starting: bool = False) -> None:
        s = self.settings
        for found in store.reclaim_stale(self.database, s.job_stale_seconds, s.job_max_attempts):
            remove_claim_leftovers(self.blobs, s, found.job_id, found.stale_token)
            if found.requeued:
                log.warning("job %s: its worker stopped responding; queued again", found.job_id)
                self.queue.enqueue(found.job_id)
            else:
                log.warning("job %s: its workers stopped responding %s times; failed", found.job_id,
                            s.job_max_attempts)
        if starting:
            lost = store.queued_job_ids(self.database)
        elif self.queue.pending() == 0:
            lost = store.queued_job_ids(self.database, older_than_seconds=s.job_stale_seconds)
        else:
            lost = []
        for job_id in lost:
            self.queue.enqueue(job_id)
        if s.worker_alive_file is not None:
            s.worker_alive_file.parent.mkdir(parents=True, exist_ok=True)
            s.worker_alive_file.touch()

    def _loop(self) -> None:
        while not self._stop.wait(self.settings.sweep_seconds):
            try:
                self.sweep()
            except Exception:  # the database or queue may be back next time
                log.exception("sweep failed")

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=10)


def run_worker(settings: Settings, database: Database, *, workers: int = 1, parent_pid: int | None = None) -> None:
    """Run a consumer with `workers` threads until SIGINT / SIGTERM (or until process parent_pid is gone,
    for the worker `discern serve` starts); blocks."""
    blobs = blob_store_from_settings(settings)
    queue = make_queue(settings)
    runner = JobRunner(database, blobs, settings, enqueue=queue.enqueue)
    queue.bind(runner)
    sweeper = Sweeper(database, blobs, queue, settings)
    sweeper.sweep(starting=True)
    sweeper.start()
    consumer = queue.consumer(workers)
    log.info("worker %s: %s, %d thread(s)", runner.worker, queue, workers)
    consumer.start()

    def stop_jobs(previous: object) -> Callable[[int, FrameType | None], None]:
        def handler(signum: int, frame: FrameType | None) -> None:
            runner.shutting_down.set()  # running jobs stop at their next step and go back to the queue
            if callable(previous):
                previous(signum, frame)
        return handler

    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, stop_jobs(signal.getsignal(signum)))
    try:
        health = time.monotonic()
        while True:
            try:
                health = consumer.loop(health)
            except ConsumerStopped:
                break
            if parent_pid is not None and os.getppid() != parent_pid:
                log.warning("the server that started this worker is gone; stopping")
                runner.shutting_down.set()
                consumer.stop(graceful=True)
                break
    finally:
        runner.shutting_down.set()
        sweeper.stop()
        for claim in store.held_claims(database, runner.worker):  # jobs whose threads did not get to stop
            if store.release(database, claim, f"queued again: worker {runner.worker} shut down"):
                queue.enqueue(claim.job_id)
                log.info("job %s given back to the queue", claim.job_id)
        queue.close()
        log.info("worker %s stopped", runner.worker)


class EmbeddedWorker:
    """The worker process `discern serve` runs beside the API (the embedded default), restarted if it dies.

    A process of its own, not threads of the server: training holds a core (and the GIL between torch ops),
    and the API must stay responsive while it runs. The child stops by itself when the server is gone, even
    after a SIGKILL, so no orphaned worker keeps running.
    """

    def __init__(self, env: dict[str, str] | None = None, restart_delay: float = 2.0) -> None:
        self.env = env
        self.restart_delay = restart_delay
        self.process: subprocess.Popen[bytes] | None = None
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._supervise, name="embedded-worker", daemon=True)

    def _spawn(self) -> subprocess.Popen[bytes]:
        return subprocess.Popen([sys.executable, "-m", "server.cli", "worker", "--parent-pid", str(os.getpid())],
                                env=self.env)

    def start(self) -> None:
        self.process = self._spawn()
        self._thread.start()

    def _supervise(self) -> None:
        while not self._stopping.is_set():
            assert self.process is not None
            code = self.process.wait()
            if self._stopping.is_set():
                return
            log.error("the worker process exited with code %s; starting it again in %.0f s", code,
                      self.restart_delay)
            if self._stopping.wait(self.restart_delay):
                return
            self.process = self._spawn()

    def stop(self, timeout: float = 30.0) -> None:
        self._stopping.set()
        process = self.process
        if process is None or process.poll() is not None:
            return
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def alive_file_fresh(path: Path, max_age: float) -> bool:
    """For a container health check: the worker touched its alive file within max_age seconds."""
    try:
        return time.time() - path.stat().st_mtime <= max_age
    except FileNotFoundError:
        return False
