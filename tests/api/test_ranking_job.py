"""The one check that a job id names a succeeded ranking job (server/jobs/service.ranking_job), as each of its
callers words it: the ranking and segment routes (404 / 409), exports and recordings (422 for the body's
`job_id`, 409 while it runs), and a job's recording download (404 / 409). The job rows are written directly, so no
job needs to run."""

from __future__ import annotations

from pathlib import Path

from server.jobs import store
from server.models import JobKind, JobStatus
from tests.api.conftest import Api


def _job(api: Api, dataset_id: int, kind: JobKind, status: JobStatus, progress: float = 0.0) -> int:
    with api.database.transaction() as session:
        job = store.new_job(session, kind=kind, dataset_id=dataset_id, created_by="root", parameters={},
                            method="l2d" if kind == JobKind.train else None)
        job.status, job.progress = status, progress
        return job.id


def test_each_caller_keeps_its_status_and_message(api: Api, demo_file: Path) -> None:
    ds = api.upload(demo_file)["id"]
    export = _job(api, ds, JobKind.export, JobStatus.succeeded)
    queued = _job(api, ds, JobKind.train, JobStatus.queued)
    running = _job(api, ds, JobKind.score, JobStatus.running, 0.4)
    before = api.snapshot()
    get, post, h = api.client.get, api.client.post, api.admin
    cases = [
        (get("/api/v1/jobs/999/ranking", headers=h), 404, "no job with id 999"),
        (get(f"/api/v1/jobs/{export}/ranking", headers=h), 404, f"job {export} is an export job and has no ranking"),
        (get(f"/api/v1/jobs/{export}/demos/demo_0/segments", headers=h), 404,
         f"job {export} is an export job and has no ranking"),
        (get(f"/api/v1/jobs/{queued}/ranking", headers=h), 409,
         f"job {queued} is queued: its ranking is there once it has succeeded"),
        (get(f"/api/v1/jobs/{running}/ranking", headers=h), 409,
         f"job {running} is running (40%): its ranking is there once it has succeeded"),
        (post("/api/v1/exports", json={"job_id": 999, "top_k": 1}, headers=h), 422, "job_id: no job with id 999"),
        (post("/api/v1/exports", json={"job_id": export, "top_k": 1}, headers=h), 422,
         f"job_id: job {export} is an export job; exports select from the ranking of a train or score job"),
        (post("/api/v1/exports", json={"job_id": running, "top_k": 1}, headers=h), 409,
         f"job {running} is running: export from its ranking once it has succeeded"),
        (post("/api/v1/recordings", json={"job_id": 999}, headers=h), 422, "job_id: no job with id 999"),
        (post("/api/v1/recordings", json={"job_id": export}, headers=h), 422,
         f"job_id: job {export} is an export job; recordings show the ranking of a train or score job"),
        (post("/api/v1/recordings", json={"job_id": queued}, headers=h), 409,
         f"job {queued} is queued: record its ranking once it has succeeded"),
        (get("/api/v1/jobs/999/recording.rrd", headers=h), 404, "no job with id 999"),
        (get(f"/api/v1/jobs/{export}/recording.rrd", headers=h), 404,
         f"job {export} is an export job; recordings show the ranking of a train or score job"),
        (get(f"/api/v1/jobs/{running}/demos/demo_0/recording.rrd", headers=h), 409,
         f"job {running} is running: record its ranking once it has succeeded"),
    ]
    for response, status, detail in cases:
        assert (response.status_code, response.json()["detail"]) == (status, detail), response.request.url
    assert api.snapshot() == before
