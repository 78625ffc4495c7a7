"""The job queue (Huey). It carries only job ids: a job's row in SQL says what to do and is the truth about it.

A SQLite file in the data directory by default (one machine, no server to run); Redis when
`DISCERN_REDIS_URL` is set, so workers on many machines share one queue. A message may be delivered twice
(a worker start re-enqueues every queued job) without harm: a worker runs a job only after claiming its row.

Huey stores each message with its task's name, `<module of the function>.<name>`, and a worker finds the task by
that string in its own registry (it imports nothing by it). The name stays `worker.queue.run_job`, where this
module lived until issue 17 moved it here, so messages queued before the move still run after it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from huey import Huey, RedisHuey, SqliteHuey

if TYPE_CHECKING:
    from huey.consumer import Consumer

    from server.settings import Settings

Runner = Callable[[int], None]

# The one task's name in every stored message (see above): never change it, or queued messages go unrun.
TASK_MODULE, TASK_NAME = "worker.queue", "run_job"


class JobQueue:
    """A Huey instance with Discern's one task, `run_job(job_id)`; the API enqueues, a worker binds a runner."""

    def __init__(self, huey: Huey) -> None:
        self.huey = huey
        self._runner: Runner | None = None

        def run_job(job_id: int) -> None:
            self._run_job(job_id)

        run_job.__module__ = TASK_MODULE  # Huey names the task after the function's module
        self._task = huey.task(name=TASK_NAME)(run_job)

    def __repr__(self) -> str:
        return f"JobQueue({type(self.huey).__name__}({self.huey.name!r}))"

    def _run_job(self, job_id: int) -> None:
        if self._runner is None:
            raise RuntimeError("no job runner is bound to this queue: only `discern worker` runs jobs")
        self._runner(job_id)

    def bind(self, runner: Runner) -> None:
        """Make this process a worker: dequeued job ids go to runner."""
        self._runner = runner

    def enqueue(self, job_id: int) -> None:
        self._task(job_id)

    def pending(self) -> int:
        """Messages waiting in the queue."""
        return self.huey.pending_count()

    def run_pending(self, limit: int | None = None) -> int:
        """Run waiting messages in this thread until the queue is empty (or `limit` ran); returns how many ran.

        For tests and benchmarks that want a job done without a consumer process.
        """
        done = 0
        while limit is None or done < limit:
            stopping = getattr(self._runner, "shutting_down", None)
            if stopping is not None and stopping.is_set():  # its messages would only go back to the queue
                break
            task = self.huey.dequeue()
            if task is None:
                break
            self.huey.execute(task)
            ack = getattr(self.huey, "ack", None)  # huey 3 acknowledges reserved messages; huey 2 has no ack
            if ack is not None:
                ack(task)
            done += 1
        return done

    def consumer(self, workers: int = 1) -> Consumer:
        """A Huey consumer with `workers` threads. On the SQLite queue an idle worker polls at most 0.25 s apart
        (a cheap indexed read), so a job starts within about that; Redis wakes it at once (a blocking pop)."""
        return self.huey.create_consumer(workers=workers, worker_type="thread", periodic=False,
                                         initial_delay=0.05, backoff=1.5, max_delay=0.25)

    def close(self) -> None:
        close = getattr(self.huey.storage, "close", None)
        if close is not None:
            close()


def make_queue(settings: Settings) -> JobQueue:
    """The queue the settings name: Redis at `redis_url`, else SQLite at `data_dir/queue.db`."""
    if settings.redis_url:
        # blocking: a waiting worker picks a job up as soon as it is enqueued (BRPOP), not at its next poll.
        huey: Huey = RedisHuey(settings.queue_name, url=settings.redis_url, results=False, blocking=True,
                               read_timeout=1)
    else:
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        huey = SqliteHuey(settings.queue_name, filename=str(settings.queue_path), results=False)
    return JobQueue(huey)
