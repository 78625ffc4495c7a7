"""Score jobs: the model an earlier train job saved ranks a dataset's demos, and the ranking and each demo's
segment timeline are stored (`ranking_common.rank_and_store`). The method, its config and its obs keys are the
model's: submit takes none of its own.
"""

from __future__ import annotations

from sqlalchemy.orm import Session

from server.auth.service import Principal
from server.errors import Conflict, Unprocessable
from server.jobs import store
from server.jobs.context import JobContext
from server.jobs.kinds.ranking_common import (
    LabelCheck,
    check_obs_keys,
    demos_to_rank,
    rank_and_store,
    referenced_dataset,
    unpack,
)
from server.jobs.queue import JobQueue
from server.jobs.schemas import JobCreate
from server.jobs.service import a_kind, enqueue_after_commit
from server.models import Job, JobKind, JobStatus
from worker.methods import LABEL_FREE

# ------------------------------------------------------------------ submit


def submit(session: Session, queue: JobQueue, body: JobCreate, principal: Principal) -> Job:
    for field, value in (("target_dataset_id", body.target_dataset_id), ("method", body.method)):
        if value is not None:
            raise Unprocessable(f"{field}: not used by score jobs (the model job decides the method)")
    if body.hyperparameters:
        raise Unprocessable("hyperparameters: a score job uses its model's; only train jobs take them")
    if body.model_job_id is None:
        raise Unprocessable("model_job_id: a score job needs the train job whose model it uses")
    parent = session.get(Job, body.model_job_id)
    if parent is None:
        raise Unprocessable(f"model_job_id: no job with id {body.model_job_id}")
    if parent.kind != JobKind.train:
        raise Unprocessable(f"model_job_id: job {parent.id} is {a_kind(parent.kind.value)} job; only train jobs "
                            "have a model")
    if parent.method in LABEL_FREE:
        raise Unprocessable(f"model_job_id: job {parent.id} ranked with {parent.method}, which needs no labels and "
                            f"keeps no model; to rank dataset {body.dataset_id} with it, submit a train job with "
                            f"method {parent.method!r} (or read GET /api/v1/datasets/{body.dataset_id}/suggested-order)")
    if parent.status != JobStatus.succeeded or not parent.output_key:
        raise Conflict(f"job {parent.id} is {parent.status.value}: its model is there once it has succeeded")
    dataset = referenced_dataset(session, body.dataset_id, "dataset_id")
    config = parent.parameters["config"]
    check_obs_keys(dataset, config["obs_keys"], f"job {parent.id}'s model was trained on")
    scope = body.scope or "all"
    job = store.new_job(
        session, kind=JobKind.score, dataset_id=dataset.id, parent_job_id=parent.id, method=parent.method,
        created_by=principal.name,
        parameters={"config": config, "model_key": parent.output_key, "scope": scope,
                    "rank_demos": demos_to_rank(session, dataset, scope),
                    # the demos the model was fitted on, left out when the ranking is checked against masks
                    "trained_on": sorted(parent.parameters.get("labels") or {}) if parent.dataset_id == dataset.id
                    else []},
    )
    enqueue_after_commit(session, queue, job.id)
    return job


# ------------------------------------------------------------------ body and output


def run(job: JobContext) -> None:
    """Rank with the model an earlier train job saved."""
    from worker.methods import load_saved_model

    inputs = job.inputs()
    job.beat.report(0.0, "loading the model")
    model_dir = unpack(job.blobs.local_path(job.parameters["model_key"]), job.work / "model")
    method = load_saved_model(model_dir, device="auto")  # this worker's device, whatever trained the model
    check = LabelCheck(note=f"a score job reuses job {job.claim.parent_job_id}'s model: that train job's page "
                            "has its agreement with the labels")
    rank_and_store(job, method, inputs["ranked"]["blob_key"], {"skipped_demos": {}}, label_check=check,
                   trained_on=frozenset(job.parameters.get("trained_on", ())))
