"""The sample dataset over the API, on SQLite and PostgreSQL: a sample job generates it in the simulator (one demo
per operator here) and stores it as an upload, once; asking again while one runs answers that job;
the file is reused, the same bytes give the same dataset; a cancelled job stores nothing; refusals are 4xx."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from server.jobs.queue import JobQueue
from tests.api.conftest import Api, make_settings, start_api, write_demo_file
from tests.api.jobtools import Background, wait_for
from tests.api.test_api_server import Server

SAMPLE = "lift_mh_1x6_seed0.hdf5"


def _start(tmp_path: Path, database_url: str, **settings: object) -> tuple[Api, JobQueue]:
    """An API whose default sample has one demo per operator (the least there is), whose jobs run in this
    process."""
    api = start_api(make_settings(tmp_path, database_url, sample_per_operator=1, job_heartbeat_seconds=0.1,
                                  **settings))
    return api, api.run_jobs_here()


@pytest.fixture
def sample_api(tmp_path: Path, database_url: str) -> Iterator[tuple[Api, JobQueue]]:
    """Generating on one simulator process, so a cancel stops it at its first demo."""
    api, queue = _start(tmp_path, database_url, sample_workers=1)
    yield api, queue
    api.client.close()
    api.database.dispose()


def _post(api: Api, body: dict | None = None, headers: dict | None = None) -> httpx.Response:
    kwargs = {} if body is None else {"json": body}
    return api.client.post("/api/v1/datasets/sample", headers=headers or api.admin, **kwargs)


def _job(api: Api, job_id: int) -> dict:
    response = api.client.get(f"/api/v1/jobs/{job_id}", headers=api.labeler)
    assert response.status_code == 200, response.text
    return response.json()


def _datasets(api: Api) -> list[dict]:
    return api.client.get("/api/v1/datasets", headers=api.admin).json()


def _dataset_blobs(api: Api) -> list[str]:
    return api.app.state.blobs.keys("datasets/")


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)  # the generation is the same on both
def test_a_sample_job_generates_the_sample_dataset(tmp_path: Path, database_url: str) -> None:
    """The real thing, once (a minute of simulation): six Lift demos generated on every core, then stored as
    their upload would be."""
    api, queue = _start(tmp_path, database_url)
    try:
        _generates_the_sample(api, queue)
    finally:
        api.client.close()
        api.database.dispose()


def _generates_the_sample(api: Api, queue: JobQueue) -> None:
    samples = api.settings.samples_dir
    samples.mkdir(parents=True)
    (samples / SAMPLE).write_bytes(b"half a file")  # an interrupted quickstart's: made again, not stored
    job = _post(api).json()
    assert queue.run_pending() == 1
    done = _job(api, job["id"])
    assert done["status"] == "succeeded", done["error"]
    metrics = done["metrics"]
    assert (metrics["generated"], metrics["created"], metrics["demos"]) == (True, True, 6)
    assert metrics["generation_seconds"] > 0
    assert (samples / SAMPLE).stat().st_size == metrics["bytes"]  # made again, whole, where quickstart looks
    assert (samples / "lift_mh_1x6_seed0.operators.json").is_file()
    assert not list(samples.glob(".*.part"))

    [dataset] = _datasets(api)
    assert (dataset["id"], dataset["name"], dataset["num_demos"]) == (metrics["dataset_id"], SAMPLE, 6)
    assert (dataset["env_name"], dataset["created_by"]) == ("Lift", "root")
    assert dataset["sources"] == [f"{q}_operator_{i}" for q in ("better", "okay", "worse") for i in (1, 2)]
    assert dataset["default_label_mapping"] == {"better": "good", "okay": "okay", "worse": "bad"}
    # Its labels come from its masks: two operators per quality level, one demo each.
    imported = api.client.post(f"/api/v1/datasets/{dataset['id']}/label-imports", json={}, headers=api.admin)
    assert imported.status_code == 200, imported.text
    counts = api.client.get(f"/api/v1/datasets/{dataset['id']}/label-counts", headers=api.admin).json()
    assert (counts["good"], counts["okay"], counts["bad"], counts["unlabeled"]) == (2, 2, 2, 0)


def test_the_sample_is_stored_once_from_the_file_in_samples(sample_api, tmp_path: Path) -> None:
    """A file already in samples/ (quickstart's, or an earlier job's) is stored as it is, and only once."""
    api, queue = sample_api
    api.settings.samples_dir.mkdir(parents=True)
    made = write_demo_file(api.settings.samples_dir / SAMPLE)  # stands in for quickstart's file

    offer = api.client.get("/api/v1/datasets/sample", headers=api.labeler)
    assert offer.status_code == 200, offer.text
    described = offer.json()
    assert (described["task"], described["per_operator"], described["demos"], described["job"]) == ("lift", 1, 6, None)
    assert described["description"].startswith("6 simulated Lift demos from 6 scripted operators of known quality")
    assert described["admins"] == ["root"]

    first = _post(api)
    assert first.status_code == 202, first.text
    job = first.json()
    assert (job["kind"], job["status"], job["dataset_id"]) == ("sample", "queued", None)
    again = _post(api, {"task": "lift", "per_operator": 1})  # the same sample, asked while it is queued
    assert again.status_code == 202 and again.json()["id"] == job["id"]
    assert api.client.get("/api/v1/datasets/sample", headers=api.labeler).json()["job"]["id"] == job["id"]
    # Reading a job that has no dataset: the list, the job; it has no ranking.
    listed = api.client.get("/api/v1/jobs", headers=api.labeler, params={"kind": "sample"}).json()
    assert [j["id"] for j in listed["items"]] == [job["id"]] and listed["total"] == 1
    ranking = api.client.get(f"/api/v1/jobs/{job['id']}/ranking", headers=api.labeler)
    assert ranking.status_code == 404 and ranking.json()["detail"] == f"job {job['id']} is a sample job and has no ranking"

    assert queue.run_pending() == 1
    done = _job(api, job["id"])
    assert done["status"] == "succeeded", done["error"]
    assert (done["metrics"]["generated"], done["metrics"]["created"]) == (False, True)
    [dataset] = _datasets(api)
    assert (dataset["id"], dataset["name"], dataset["num_demos"]) == (done["metrics"]["dataset_id"], SAMPLE, 12)
    assert made.is_file()  # stored from a copy: the file stays for the next ask

    # Asked again once it is there: the same bytes give the same dataset.
    second = _post(api).json()
    assert second["id"] != job["id"]
    queue.run_pending()
    second = _job(api, second["id"])
    assert second["status"] == "succeeded", second["error"]
    assert (second["metrics"]["generated"], second["metrics"]["created"]) == (False, False)
    assert second["metrics"]["dataset_id"] == dataset["id"]
    assert [d["id"] for d in _datasets(api)] == [dataset["id"]]
    assert len(_dataset_blobs(api)) == 1

    # Deleted, then asked for again: a new dataset from the same file, and the sample jobs stay.
    assert api.client.delete(f"/api/v1/datasets/{dataset['id']}", headers=api.admin).status_code == 204
    third = _post(api).json()
    queue.run_pending()
    third = _job(api, third["id"])
    assert third["status"] == "succeeded", third["error"]
    assert (third["metrics"]["generated"], third["metrics"]["created"]) == (False, True)
    [remade] = _datasets(api)
    assert remade["id"] == third["metrics"]["dataset_id"] != dataset["id"]
    assert remade["sha256"] == dataset["sha256"]
    jobs = api.client.get("/api/v1/jobs", headers=api.labeler).json()["items"]
    assert [(j["id"], j["dataset_id"]) for j in jobs] == [(third["id"], None), (second["id"], None),
                                                          (job["id"], None)]


def test_a_cancelled_sample_job_stores_no_dataset(sample_api) -> None:
    api, queue = sample_api
    job = _post(api, {"per_operator": 1}).json()
    worker = Background(queue.run_pending)
    wait_for(lambda: _job(api, job["id"]), lambda s: s["status"] != "queued", 60, "the sample job to start")
    cancelled = api.client.post(f"/api/v1/jobs/{job['id']}/cancel", headers=api.admin)
    assert cancelled.status_code == 200, cancelled.text  # still generating: its simulator is starting
    worker.join(120)
    final = _job(api, job["id"])
    assert final["status"] == "cancelled" and final["metrics"] is None
    assert _datasets(api) == [] and _dataset_blobs(api) == []
    assert not list(api.settings.samples_dir.glob(".*.part"))  # nothing half-moved is left
    assert list(api.settings.work_dir.iterdir()) == []
    # The offer is open again, with no job.
    assert api.client.get("/api/v1/datasets/sample", headers=api.admin).json()["job"] is None


def test_asking_for_the_sample_refuses_what_it_cannot_do(sample_api, demo_file) -> None:
    api, queue = sample_api
    api.upload(demo_file)
    before = api.snapshot()
    refused = _post(api, {}, headers=api.labeler)
    assert refused.status_code == 403
    assert refused.json()["detail"] == "this needs the admin role; token 'lena' has role labeler"
    for body, phrase in (({"per_operator": 0}, "per_operator: Input should be greater than or equal to 1"),
                         ({"per_operator": 51}, "per_operator: Input should be less than or equal to 50"),
                         ({"per_operator": "many"}, "per_operator: Input should be a valid integer"),
                         ({"task": "stack"}, "task: no task 'stack'; the sample can be made of lift, can, square"),
                         ({"seed": 3}, "seed: Extra inputs are not permitted"),
                         ([1, 2], "Input should be a valid dictionary")):
        response = _post(api, body)  # type: ignore[arg-type]
        assert response.status_code == 422, (body, response.text)
        assert phrase in response.json()["detail"], (body, response.text)
    jobs = api.client.post("/api/v1/jobs", json={"kind": "sample", "dataset_id": 1}, headers=api.admin)
    assert jobs.status_code == 422
    assert jobs.json()["detail"] == "kind: the sample dataset is made with POST /api/v1/datasets/sample"
    assert api.snapshot() == before

    # One sample at a time: another one while the first is queued is a 409 naming it.
    job = _post(api).json()
    other = _post(api, {"per_operator": 2})
    assert other.status_code == 409
    assert other.json()["detail"] == (f"sample job {job['id']} (6 lift demos, 1 per operator) is queued: wait for "
                                      "it, or cancel it, before asking for another sample")
    assert api.client.post(f"/api/v1/jobs/{job['id']}/cancel", headers=api.admin).status_code == 200
    assert queue.run_pending() == 1  # its message runs nothing: the job was cancelled before it started
    assert _job(api, job["id"])["status"] == "cancelled"
    assert _post(api, {"per_operator": 2}).status_code == 202  # and another one may start


def _greeting(server: Server) -> dict[str, str]:
    """What `discern serve` said on stderr up to uvicorn's own line, which comes after all of its own."""
    return wait_for(lambda: {"stderr": "".join(server.stderr)}, lambda s: "Uvicorn running on" in s["stderr"], 30,
                    "the server's greeting")


def test_serve_says_the_sample_can_be_added_while_there_is_no_dataset(tmp_path: Path) -> None:
    data_dir = tmp_path / "data"
    env = {"DISCERN_SERVE_WORKER": "false"}
    server = Server(data_dir, env)
    try:
        server.wait_ready()
        said = _greeting(server)
        assert ("No datasets yet: the page offers to add a sample dataset (24 simulated Lift demos) with one "
                "click") in said["stderr"], said
        token = next(re.search(r"#token=(\S+)", line)[1]  # type: ignore[index]
                     for line in server.stdout_lines() if line.startswith("Sign in: "))
        uploaded = httpx.post(f"{server.url}/api/v1/datasets", params={"name": "small.hdf5"},
                              content=write_demo_file(tmp_path / "small.hdf5").read_bytes(),
                              headers={"Authorization": f"Bearer {token}", "Content-Type": "application/x-hdf5"})
        assert uploaded.status_code == 201, uploaded.text
    finally:
        server.stop()
    server = Server(data_dir, env)
    try:
        server.wait_ready()
        said = _greeting(server)
        assert "No datasets yet" not in said["stderr"]
    finally:
        server.stop()
