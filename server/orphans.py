"""The startup sweep of the blob store: blobs that a killed process stored for rows that never committed.

Datasets and job outputs put their blob first and commit the row that names it after (so no transaction is held
while a big file travels). A process killed in between leaves a blob no row names, which nothing else would
ever remove. A young unnamed blob may be another live process's, a moment from its commit, so only those older
than `DISCERN_ORPHAN_BLOB_GRACE_SECONDS` go, and only under the key layouts the service itself writes:

- `datasets/<32 hex>.hdf5`, named by `datasets.blob_key`;
- `jobs/<job id>/<claim token>/<file>` (models, exports, recordings; server/jobs/runner.py `output_prefix`), named by
  `jobs.output_key`; the other files of a claim whose output is named go with it (a policy check's rollout videos
  lie beside its output, server/jobs/kinds/policy.py). Blobs of a claim that is still running are left to the
  job's own recovery (a stale claim's leftovers are removed when it is reclaimed), since its worker may yet name
  them.
"""

from __future__ import annotations

import logging
import re
import time

from sqlalchemy import select

from server.blobstore import BlobEntry, BlobStore
from server.db import Database
from server.models import Dataset, Job, JobStatus

log = logging.getLogger(__name__)

DATASET_KEY = re.compile(r"datasets/[0-9a-f]{32}\.hdf5")
JOB_KEY = re.compile(r"jobs/(\d+)/([0-9a-f]+)/[^/]+")


def _claim_folder(key: str) -> str:
    return key.rsplit("/", 1)[0]


def _unnamed(entry: BlobEntry, named: set[str], named_folders: set[str], running: set[tuple[int, str]]) -> bool:
    if entry.key in named:
        return False
    if DATASET_KEY.fullmatch(entry.key):
        return True
    job = JOB_KEY.fullmatch(entry.key)
    return job is not None and (int(job[1]), job[2]) not in running and _claim_folder(entry.key) not in named_folders


def remove_orphan_blobs(database: Database, blobs: BlobStore, grace_s: float) -> tuple[int, int]:
    """Delete the dataset and job blobs no row names that are older than grace_s; returns (blobs, bytes)."""
    # Listed before the rows are read: a blob stored and named in between is seen named (or is young).
    entries = blobs.entries("datasets/") + blobs.entries("jobs/")
    cutoff = time.time() - grace_s
    old = [e for e in entries if e.stored_at < cutoff]
    if not old:
        return 0, 0
    with database.transaction(write=False) as session:
        named = set(session.scalars(select(Dataset.blob_key)))
        named |= {k for k in session.scalars(select(Job.output_key).where(Job.output_key.is_not(None))) if k}
        running = {(job_id, token) for job_id, token in session.execute(
            select(Job.id, Job.claim_token).where(Job.status == JobStatus.running, Job.claim_token.is_not(None)))
            if token}
    named_folders = {_claim_folder(k) for k in named if JOB_KEY.fullmatch(k)}
    removed = removed_bytes = 0
    for entry in old:
        if _unnamed(entry, named, named_folders, running):
            blobs.delete(entry.key)
            removed += 1
            removed_bytes += entry.size
    if removed:
        log.warning("removed %d orphaned blob(s), %d bytes, that no row names (left by a process killed between "
                    "storing a file and committing its row)", removed, removed_bytes)
    return removed, removed_bytes
