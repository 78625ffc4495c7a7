"""What a job kind's body gets from the runner: its claim, the heartbeat, a scratch folder, the state it reads
and writes, and the one way to store a job's single output file.

The runner (`runner.py`: claim, heartbeat, failure, clean-up) builds a `JobContext` and hands it to the kind's
body (`kinds/`). The kinds import this module, never the runner, so the API can load their submit rules
without loading the runner.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from server.blobstore import BlobStore
from server.db import Database
from server.jobs import store
from server.jobs.store import Claim
from server.settings import Settings


def output_prefix(job_id: int, token: str) -> str:
    """Blob keys of one claim's outputs, so a dead claim's leftovers can be found and removed exactly."""
    return f"jobs/{job_id}/{token}/"


class Beat(Protocol):
    """The heartbeat as a body sees it: `report` and `check` raise once the job must stop (cancelled,
    reclaimed, the worker shutting down), so a body stops at its next report."""

    def report(self, fraction: float, message: str) -> None: ...

    def check(self) -> None: ...

    def scaled(self, low: float, high: float) -> Callable[[float, str], None]: ...


@dataclass(frozen=True)
class JobContext:
    """One claimed job while its body runs."""

    claim: Claim
    beat: Beat
    work: Path  # this claim's scratch folder; the runner removes it afterwards
    database: Database
    blobs: BlobStore
    settings: Settings
    enqueue: Callable[[int], None] | None  # puts a follow-up job on the queue, where the runner has one

    @property
    def parameters(self) -> dict[str, Any]:
        return self.claim.parameters

    def inputs(self) -> dict[str, Any]:
        """The blob keys and names of the datasets the job reads (`dataset`, `ranked`)."""
        return store.load_claimed_inputs(self.database, self.claim)

    def dataset_path(self, blob_key: str) -> Path:
        return self.blobs.local_path(blob_key)

    def output_key(self, filename: str) -> str:
        return output_prefix(self.claim.job_id, self.claim.token) + filename

    def store_output(self, path: Path, filename: str, metrics: dict[str, Any]) -> None:
        """Put the job's one file into the blob store and mark the job succeeded; the blob goes again if the job
        cannot be marked (cancelled meanwhile, claim lost)."""
        key = self.output_key(filename)
        size = path.stat().st_size
        self.blobs.put_file(key, path)  # a move, where the blob store is a local directory
        try:
            store.finish_output(self.database, self.claim, output_key=key, output_bytes=size,
                                metrics=metrics, undo=lambda: self.blobs.delete(key))
        except BaseException:
            self.blobs.delete(key)
            raise
