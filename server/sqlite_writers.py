"""SQLite's one writer at a time, as a queue the writers of this machine wait in.

SQLite lets one connection write at a time; the others wait in its busy handler, which sleeps in steps that
grow to 100 ms. Under a burst of label PUTs those sleeps added up to seconds, though each write takes about a
millisecond. `WriterTurn` queues the writers instead: the threads of a process on a lock that wakes the next
one the moment the turn is given back, and the processes sharing the database file (several API processes, the
worker) on an advisory lock beside it, polled in steps of at most 2 ms. A writer that waits past the timeout
goes on without its turn, and SQLite's own busy_timeout then answers as it would without the queue.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

try:
    import fcntl
except ImportError:  # not POSIX: the threads of one process still queue; processes fall back on SQLite's wait
    fcntl = None  # type: ignore[assignment]

LONGEST_POLL_SECONDS = 0.002


class WriterTurn:
    """The turn to write to one SQLite file. `path` is the file beside the database that the processes lock
    (None: only this process's threads queue, e.g. for an in-memory database)."""

    def __init__(self, path: Path | None) -> None:
        self.path = path if fcntl is not None else None
        self._threads = threading.Lock()
        self._fd: int | None = None
        self._fd_pid = 0  # a forked child opens its own: a lock held through an inherited descriptor is shared

    def acquire(self, timeout: float) -> bool:
        """Wait for the turn, at most `timeout` seconds; False when it did not come."""
        deadline = time.monotonic() + timeout
        if not self._threads.acquire(timeout=timeout):
            return False
        if self.path is None:
            return True
        try:
            fd = self._descriptor()
            delay = 0.0001
            while True:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                    return True
                except BlockingIOError:
                    if time.monotonic() >= deadline:
                        break
                    time.sleep(delay)
                    delay = min(2 * delay, LONGEST_POLL_SECONDS)
        except OSError:  # the folder went away, or no locks there: SQLite's own wait still holds
            pass
        self._threads.release()
        return False

    def release(self) -> None:
        if self._fd is not None and self._fd_pid == os.getpid():
            try:
                fcntl.flock(self._fd, fcntl.LOCK_UN)
            except OSError:
                pass
        self._threads.release()

    def _descriptor(self) -> int:
        if self._fd is None or self._fd_pid != os.getpid():
            assert self.path is not None
            self._fd = os.open(self.path, os.O_CREAT | os.O_RDWR, 0o600)
            self._fd_pid = os.getpid()
        return self._fd
