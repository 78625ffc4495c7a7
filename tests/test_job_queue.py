"""The queue's one task keeps the name its stored messages carry, whichever module defines it (issue 17)."""

from __future__ import annotations

import uuid
from pathlib import Path

from huey import SqliteHuey
from huey.registry import Message

from server.jobs.queue import JobQueue

STORED_NAME = "worker.queue.run_job"  # Huey's `<module>.<name>` of the task before server/jobs/queue.py


def _queue(tmp_path: Path) -> JobQueue:
    return JobQueue(SqliteHuey("discern", filename=str(tmp_path / "queue.db"), results=False))


def test_a_message_names_the_task_as_before_the_move(tmp_path: Path) -> None:
    queue = _queue(tmp_path)
    queue.enqueue(5)
    huey = queue.huey
    message = huey.serializer.deserialize(huey.storage.dequeue())
    assert message.name == STORED_NAME
    assert message.args == (5,)
    queue.close()


def test_a_message_queued_by_the_old_module_runs(tmp_path: Path) -> None:
    queue = _queue(tmp_path)
    ran: list[int] = []
    queue.bind(ran.append)
    old = Message(id=str(uuid.uuid4()), name=STORED_NAME, eta=None, retries=0, retry_delay=0, priority=None,
                  args=(7,), kwargs={}, on_complete=None, on_error=None, expires=None, expires_resolved=None)
    queue.huey.storage.enqueue(queue.huey.serializer.serialize(old))
    assert queue.run_pending() == 1
    assert ran == [7]
    queue.close()
