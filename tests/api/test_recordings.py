"""Rerun recordings over HTTP, on SQLite and PostgreSQL: the one every ranking job queues, per-demo ones on
request, the `.rrd` endpoints a browser viewer fetches (token in the query, CORS, ranges), and bad requests."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from server.jobs.queue import JobQueue
from tests.api.conftest import Api, make_settings, start_api
from tests.api.jobtools import SMALL_FILE_KEYS, TINY
from tests.test_recording import read_rrd, series, static, verify
from worker.demofile import DemoWriter

SMALL = {**TINY, "obs_keys": SMALL_FILE_KEYS}
RRD = "application/octet-stream"


@dataclass
class Env:
    api: Api
    queue: JobQueue

    def get(self, path: str, **kwargs):  # type: ignore[no-untyped-def]
        headers = kwargs.pop("headers", self.api.labeler)
        return self.api.client.get(f"/api/v1{path}", headers=headers, **kwargs)

    def post(self, path: str, body: dict, headers: dict[str, str] | None = None):  # type: ignore[no-untyped-def]
        return self.api.client.post(f"/api/v1{path}", json=body, headers=headers or self.api.labeler)


@pytest.fixture
def env(tmp_path: Path, database_url: str) -> Iterator[Env]:
    api = start_api(make_settings(tmp_path, database_url, job_heartbeat_seconds=0.1))
    queue = api.run_jobs_here()
    yield Env(api, queue)
    api.client.close()
    api.database.dispose()


def _trained(env: Env, demo_file: Path) -> dict:
    dataset = env.api.upload(demo_file)
    imported = env.post(f"/datasets/{dataset['id']}/label-imports", {"filter_key": "familiar_known"},
                        env.api.admin)
    assert imported.status_code == 200, imported.text
    response = env.post("/jobs", {"dataset_id": dataset["id"], "hyperparameters": SMALL}, env.api.admin)
    assert response.status_code == 201, response.text
    env.queue.run_pending()  # the training, then the recording it queues
    job = env.get(f"/jobs/{response.json()['id']}").json()
    assert job["status"] == "succeeded", job["error"]
    return job


def _saved(response, path: Path) -> Path:  # type: ignore[no-untyped-def]
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == RRD
    assert response.headers["access-control-allow-origin"] == "*"
    assert int(response.headers["content-length"]) == len(response.content)
    path.write_bytes(response.content)
    verify(path)
    return path


def _demos_in(path: Path) -> set[str]:
    return {entity.split("/")[2] for entity in read_rrd(path) if entity.startswith("/demos/")}


def test_every_ranking_gets_a_recording_that_a_viewer_can_fetch(env: Env, demo_file: Path, tmp_path: Path) -> None:
    job = _trained(env, demo_file)
    listed = env.get("/recordings", params={"job_id": job["id"]}).json()
    assert listed["total"] == 1
    (recording,) = listed["items"]
    assert (recording["status"], recording["job_id"], recording["demos"], recording["render"]) == (
        "succeeded", job["id"], None, False)
    assert recording["rrd_url"] == f"/api/v1/recordings/{recording['id']}/recording.rrd"
    ranking = env.get(f"/jobs/{job['id']}/ranking").json()["items"]
    assert recording["metrics"]["demos"] == len(ranking) == 5
    assert recording["metrics"]["frame_sources"] == {"dataset": 5}  # the file's agentview_image obs
    assert recording["metrics"]["frames"] > 0 and recording["size_bytes"] > 0

    whole = _saved(env.get(f"/jobs/{job['id']}/recording.rrd"), tmp_path / "whole.rrd")
    assert whole.read_bytes() == env.get(recording["rrd_url"].removeprefix("/api/v1")).content
    assert _demos_in(whole) == {item["demo"] for item in ranking}
    # What the viewer draws is what the API says: the critic step series of the best demo, its verdict.
    best = ranking[0]
    data = read_rrd(whole)
    segments = env.get(f"/jobs/{job['id']}/demos/{best['demo']}/segments").json()["segments"]
    frames, values = series(data, f"/demos/{best['demo']}/score/critic", "Scalars:scalars")
    assert frames[0] == 0 and {round(v[0], 5) for v in values} <= {round(s["critic"], 5) for s in segments}
    assert static(data, f"/demos/{best['demo']}/summary", "rank") == [1]

    # A browser cannot send a header from a viewer's fetch or an EventSource: the token rides in the query,
    # on GET and HEAD only.
    token = env.api.labeler["Authorization"].removeprefix("Bearer ")
    path = f"/jobs/{job['id']}/recording.rrd"
    assert env.get(path, headers={}, params={"access_token": token}).content == whole.read_bytes()
    head = env.api.client.head(f"/api/v1{path}", params={"access_token": token})
    assert head.status_code == 200 and int(head.headers["content-length"]) == whole.stat().st_size
    refused = env.get(path, headers={}, params={"access_token": "dsc_not-a-token"})
    assert refused.status_code == 401 and "invalid bearer token" in refused.json()["detail"]
    missing = env.get(path, headers={})
    assert missing.status_code == 401 and "access_token" in missing.json()["detail"]
    posted = env.api.client.post("/api/v1/recordings", params={"access_token": token}, json={"job_id": job["id"]})
    assert posted.status_code == 401
    events = env.get(f"/jobs/{recording['id']}/events", headers={}, params={"access_token": token})
    assert events.status_code == 200 and "event: end" in events.text

    # Byte ranges, as for exports.
    part = env.get(path, headers={**env.api.labeler, "Range": "bytes=0-99"})
    assert part.status_code == 206 and part.content == whole.read_bytes()[:100]


def test_a_recording_of_one_demo_on_request(env: Env, demo_file: Path, tmp_path: Path) -> None:
    job = _trained(env, demo_file)
    ranking = env.get(f"/jobs/{job['id']}/ranking").json()["items"]
    demo = ranking[2]["demo"]
    path = f"/jobs/{job['id']}/demos/{demo}/recording.rrd"
    none_yet = env.get(path)
    assert none_yet.status_code == 404
    assert f'POST /api/v1/recordings {{"job_id": {job["id"]}, "demos": ["{demo}"]}}' in none_yet.json()["detail"]

    made = env.post("/recordings", {"job_id": job["id"], "demos": [demo], "render": False, "frame_stride": 2})
    assert made.status_code == 201, made.text
    made = made.json()
    assert (made["status"], made["demos"], made["frame_stride"], made["rrd_url"]) == ("queued", [demo], 2, None)
    early = env.get(path)
    assert early.status_code == 409 and "queued" in early.json()["detail"]
    env.queue.run_pending()
    done = env.get(f"/recordings/{made['id']}").json()
    assert done["status"] == "succeeded", done["error"]
    assert done["created_by"] == "lena"  # any role may ask for one

    one = _saved(env.get(path), tmp_path / "one.rrd")
    assert _demos_in(one) == {demo}
    length = next(i["length"] for i in ranking if i["demo"] == demo)
    assert done["metrics"]["frames"] == len(range(0, length, 2)) + (1 if (length - 1) % 2 else 0)
    # The whole ranking's recording is still the one served for the job.
    assert _demos_in(_saved(env.get(f"/jobs/{job['id']}/recording.rrd"), tmp_path / "whole.rrd")) == {
        i["demo"] for i in ranking}
    # Several demos: recorded best first, whatever order they were asked in.
    several = env.post("/recordings", {"job_id": job["id"], "demos": [ranking[3]["demo"], ranking[0]["demo"]]})
    assert several.json()["demos"] == [ranking[0]["demo"], ranking[3]["demo"]]
    # ... and the labeler who asked for it may stop it.
    stopped = env.post(f"/recordings/{several.json()['id']}/cancel", {})
    assert stopped.status_code == 200 and stopped.json()["status"] == "cancelled"
    again = env.post(f"/recordings/{several.json()['id']}/cancel", {})
    assert again.status_code == 409 and "already cancelled" in again.json()["detail"]


def test_bad_recording_requests_change_nothing(env: Env, demo_file: Path) -> None:
    job = _trained(env, demo_file)
    before = env.api.snapshot()
    (recording,) = env.get("/recordings", params={"job_id": job["id"]}).json()["items"]
    for body, code, phrase in (
        ({"job_id": 999}, 422, "no job with id 999"),
        ({"job_id": recording["id"]}, 422, "is a recording job"),
        ({"job_id": job["id"], "demos": ["demo_0"]}, 422, "not in job"),  # labeled: trained on, not ranked
        ({"job_id": job["id"], "demos": ["demo_3", "demo_3"]}, 422, "listed more than once: demo_3"),
        ({"job_id": job["id"], "demos": []}, 422, "demos"),
        ({"job_id": job["id"], "image_size": 4}, 422, "image_size"),
        ({"job_id": job["id"], "frame_stride": 0}, 422, "frame_stride"),
        ({"job_id": job["id"], "colour": "red"}, 422, "colour"),
    ):
        response = env.post("/recordings", body)
        assert response.status_code == code and phrase in str(response.json()["detail"]), (body, response.text)
    for path, code, phrase in (
        ("/jobs/999/recording.rrd", 404, "no job with id 999"),
        (f"/jobs/{recording['id']}/recording.rrd", 404, "is a recording job"),
        (f"/jobs/{job['id']}/demos/demo_77/recording.rrd", 404, "demo 'demo_77' is not in job"),
        ("/recordings/999/recording.rrd", 404, "no recording with id 999"),
        (f"/recordings/{job['id']}", 404, f"no recording with id {job['id']}"),
    ):
        response = env.get(path)
        assert response.status_code == code and phrase in response.json()["detail"], (path, response.text)
    assert env.api.snapshot() == before and env.queue.pending() == 0

    # A ranking that is not there yet.
    queued = env.post("/jobs", {"dataset_id": job["dataset_id"], "scope": "all", "hyperparameters": SMALL},
                      env.api.admin).json()
    early = env.post("/recordings", {"job_id": queued["id"]})
    assert early.status_code == 409 and "queued" in early.json()["detail"]
    assert env.get(f"/jobs/{queued['id']}/recording.rrd").status_code == 409


def _file_without_frames(path: Path) -> Path:
    """Like the demo file's familiar_known labels, but no image obs and no simulator states."""
    rng = np.random.default_rng(3)
    with DemoWriter(path, {"env_name": "Lift", "type": 1, "env_kwargs": {}}) as writer:
        for i in range(9):
            steps = 30 + 2 * i
            writer.add_demo({"robot0_eef_pos": rng.normal(size=(steps, 3)), "object": rng.normal(size=(steps, 10))},
                            rng.uniform(-1, 1, size=(steps, 7)))
        names = writer.demo_names
        for level, members in (("better", names[0:3]), ("okay", names[3:6]), ("worse", names[6:9])):
            writer.set_mask(level, members)
        writer.set_mask("familiar_known", [n for i, n in enumerate(names) if i % 3 != 2])
    return path


def test_frames_are_rendered_only_where_they_can_be_and_a_demand_that_cannot_fails_saying_why(
        env: Env, demo_file: Path, tmp_path: Path) -> None:
    # The demo file has image obs: nothing needs rendering, so render=True records the dataset's frames.
    job = _trained(env, demo_file)
    with_images = env.post("/recordings", {"job_id": job["id"], "demos": ["demo_3"], "render": True}).json()
    env.queue.run_pending()
    done = env.get(f"/recordings/{with_images['id']}").json()
    assert done["status"] == "succeeded" and done["metrics"]["frame_sources"] == {"dataset": 1}

    # No images, no states: the automatic recording goes without frames; asking for rendered ones fails.
    bare = _trained(env, _file_without_frames(tmp_path / "bare.hdf5"))
    (auto,) = env.get("/recordings", params={"job_id": bare["id"]}).json()["items"]
    assert auto["status"] == "succeeded" and auto["metrics"]["frames"] == 0
    asked = env.post("/recordings", {"job_id": bare["id"], "render": True}).json()
    when_it_can = env.post("/recordings", {"job_id": bare["id"]}).json()
    env.queue.run_pending()
    failed = env.get(f"/recordings/{asked['id']}").json()
    assert failed["status"] == "failed" and "stores no simulator states" in failed["error"]
    refused = env.get(f"/recordings/{asked['id']}/recording.rrd")
    assert refused.status_code == 409 and "failed" in refused.json()["detail"]
    noted = env.get(f"/recordings/{when_it_can['id']}").json()
    assert noted["status"] == "succeeded" and any("simulator states" in n for n in noted["metrics"]["notes"])


def test_a_ranking_without_recordings_when_turned_off(tmp_path: Path, database_url: str, demo_file: Path) -> None:
    api = start_api(make_settings(tmp_path, database_url, record_rankings=False))
    queue = api.run_jobs_here()
    try:
        env = Env(api, queue)
        job = _trained(env, demo_file)
        assert env.get("/recordings").json()["total"] == 0
        missing = env.get(f"/jobs/{job['id']}/recording.rrd")
        assert missing.status_code == 404 and "POST /api/v1/recordings" in missing.json()["detail"]
    finally:
        api.client.close()
        api.database.dispose()
