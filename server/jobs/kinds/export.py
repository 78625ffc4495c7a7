"""Export jobs: the demos chosen from a ranking by one rule, written into a new HDF5 file.

The selection is made at submit time and stored in the job's parameters, so the file holds exactly the demos
the response listed, whatever happens to the ranking afterwards. The body writes a subset file (only those
demos) or a copy of the whole file through `worker.demofile.write_export`, as `discern rank --out` does: the
`discern_selected` filter key either way, each chosen demo's rank, score and predicted label as attributes of
its group, and the ranking job, the dataset's hash, the method and its config as the file's provenance.
"""

from __future__ import annotations

import re
import time
from collections import Counter
from pathlib import PurePath
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server.auth.service import Principal
from server.errors import Unprocessable
from server.jobs import store
from server.jobs.context import JobContext
from server.jobs.queue import JobQueue
from server.jobs.service import enqueue_after_commit, ranked_dataset_id, ranking_job
from server.models import Dataset, IndexedDemo, Job, JobKind, RankedDemo
from worker.demofile import SELECTED_KEY, Verdict, abbreviated, write_export

_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


# ------------------------------------------------------------------ submit


def _source_job(session: Session, job_id: int) -> Job:
    return ranking_job(session, job_id, error=Unprocessable, field="job_id: ",
                       wrong_kind="; exports select from the ranking of a train or score job",
                       then="export from its ranking", show_progress=False)


def _select(session: Session, job: Job, dataset: Dataset, *, top_k: int | None, min_score: float | None,
            demos: list[str] | None) -> tuple[list[str], dict[str, Any]]:
    """The chosen demo names, in the order they are written, and the rule as stored (exactly one is given)."""
    ranked = (select(IndexedDemo.name).join(RankedDemo, RankedDemo.demo_id == IndexedDemo.id)
              .where(RankedDemo.job_id == job.id).order_by(RankedDemo.rank))
    if top_k is not None:
        return list(session.scalars(ranked.limit(top_k))), {"top_k": top_k}
    if min_score is not None:
        names = list(session.scalars(ranked.where(RankedDemo.score >= min_score)))
        if not names:
            best = session.scalar(select(func.max(RankedDemo.score)).where(RankedDemo.job_id == job.id))
            raise Unprocessable(f"min_score: no demo of job {job.id}'s ranking scores at least {min_score:g}"
                                f" (the best scores {best:.4g})")
        return names, {"min_score": min_score}
    assert demos is not None
    duplicates = sorted((d for d, n in Counter(demos).items() if n > 1), key=str)
    if duplicates:
        raise Unprocessable(f"demos: listed more than once: {abbreviated(duplicates)}")
    known = set(session.scalars(select(IndexedDemo.name).where(IndexedDemo.dataset_id == dataset.id)))
    unknown = [d for d in demos if d not in known]
    if unknown:
        raise Unprocessable(f"demos: dataset {dataset.id} ({dataset.name!r}) has no demos {abbreviated(unknown)}")
    return list(demos), {"demos": len(demos)}


def _filename(dataset: Dataset, mode: str, export_id: int) -> str:
    stem = _UNSAFE.sub("_", PurePath(dataset.name).stem).strip("._") or "dataset"
    return f"{stem[:100]}-{mode}-export{export_id}.hdf5"


def submit(session: Session, queue: JobQueue, principal: Principal, *, job_id: int, mode: str,
           top_k: int | None = None, min_score: float | None = None, demos: list[str] | None = None) -> Job:
    """Queue the export of job `job_id`'s demos chosen by one rule (`top_k`, `min_score` or `demos`)."""
    source = _source_job(session, job_id)
    dataset = session.get(Dataset, ranked_dataset_id(source))
    assert dataset is not None  # a job goes with the datasets it reads
    names, rule = _select(session, source, dataset, top_k=top_k, min_score=min_score, demos=demos)
    job = store.new_job(session, kind=JobKind.export, dataset_id=dataset.id, parent_job_id=source.id,
                        created_by=principal.name, parameters={})
    job.parameters = {"mode": mode, "rule": rule, "demos": names, "filter_key": SELECTED_KEY,
                      "filename": _filename(dataset, mode, job.id)}
    session.flush()
    enqueue_after_commit(session, queue, job.id)
    return job


# ------------------------------------------------------------------ body and output


def _provenance(job: JobContext, demos: list[str]) -> tuple[dict[str, Any], dict[str, Verdict]]:
    """What chose the demos, for the file to carry: the ranking job, the dataset's hash, the method and its
    config, the rule; and each chosen demo's rank, score and predicted label. Read when the body runs, from rows
    fixed once the ranking job succeeded (a demo the rule named but the ranking skipped gets no verdict)."""
    claim = job.claim
    with job.database.transaction(write=False) as session:
        source = session.get(Job, claim.parent_job_id) if claim.parent_job_id is not None else None
        dataset = session.get(Dataset, claim.read_dataset_id)
        if source is None or dataset is None:
            raise store.InputsGone("the ranking this export selects from was deleted")
        chosen = set(demos)
        rows = session.execute(  # the whole ranking (at most a dataset's demos), not an IN of up to a million
            select(IndexedDemo.name, RankedDemo.rank, RankedDemo.score, RankedDemo.label)
            .join(RankedDemo, RankedDemo.demo_id == IndexedDemo.id).where(RankedDemo.job_id == source.id)).all()
        verdicts = {r.name: Verdict(r.rank, r.score, r.label.value if r.label is not None else None)
                    for r in rows if r.name in chosen}
        record = {
            "written_by": "export job", "export_job": claim.job_id, "ranking_job": source.id,
            "ranking_kind": source.kind.value, "method": source.method,
            "config": source.parameters.get("config"),
            # the train job whose model ranked (none for a label-free method, which keeps none)
            "model_job": (source.parent_job_id if source.kind == JobKind.score
                          else source.id if source.output_key else None),
            "dataset": {"id": dataset.id, "name": dataset.name, "sha256": dataset.sha256},
            "selection": {"rule": job.parameters["rule"], "mode": job.parameters["mode"],
                          "filter_key": SELECTED_KEY, "demos": len(demos)},
        }
    return record, verdicts


def run(job: JobContext) -> None:
    params = job.parameters
    source = job.dataset_path(job.inputs()["dataset"]["blob_key"])
    demos: list[str] = params["demos"]
    mode = params["mode"]
    target = job.work / "export.hdf5"
    started = time.monotonic()
    job.beat.report(0.0, f"writing {len(demos)} demos ({mode})")
    provenance, verdicts = _provenance(job, demos)
    write_export(source, target, demos, mode=mode, provenance=provenance, verdicts=verdicts,
                 validated=True)  # checked at upload, immutable since
    job.beat.check()
    seconds = time.monotonic() - started
    size = target.stat().st_size
    job.store_output(target, params["filename"], {
        "mode": mode, "demos": len(demos), "bytes": size, "seconds": round(seconds, 3),
        "filter_key": SELECTED_KEY})
