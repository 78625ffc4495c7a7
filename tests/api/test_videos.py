"""Demo videos over the API: made on first view (202 with progress, then 200), streamed with byte ranges, made
for a whole dataset by an admin, refused with a 422 naming what a file lacks, and deleted with their dataset, also
when it is deleted while its video job still renders."""

from __future__ import annotations

import io
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import av
import numpy as np
import pytest

from server.jobs.queue import JobQueue
from tests.api.conftest import Api, make_settings, start_api
from tests.renderable_file import write_renderable_file
from worker.demofile import DemoWriter


@dataclass
class Env:
    api: Api
    queue: JobQueue

    def get(self, path: str, **kwargs):  # type: ignore[no-untyped-def]
        headers = {**kwargs.pop("headers", self.api.labeler)}
        return self.api.client.get(f"/api/v1{path}", headers=headers, **kwargs)

    def jobs(self) -> list[dict]:
        return self.get("/jobs", params={"limit": 100}).json()["items"]


def _env(tmp_path: Path, database_url: str, **settings) -> Iterator[Env]:  # type: ignore[no-untyped-def]
    api = start_api(make_settings(tmp_path, database_url, **{"job_heartbeat_seconds": 0.1, "video_size": 32,
                                                             "video_workers": 1, **settings}))
    queue = api.run_jobs_here()
    yield Env(api, queue)
    api.client.close()
    api.database.dispose()


@pytest.fixture
def env(tmp_path: Path, database_url: str) -> Iterator[Env]:
    yield from _env(tmp_path, database_url)


def decoded(data: bytes) -> tuple[list[np.ndarray], float]:
    """The frames of an MP4 as RGB arrays, and its frame rate."""
    with av.open(io.BytesIO(data)) as container:
        stream = container.streams.video[0]
        return [frame.to_ndarray(format="rgb24") for frame in container.decode(stream)], float(stream.average_rate)


def test_a_demo_video_is_made_on_first_view_then_streamed_with_byte_ranges(env: Env, demo_file: Path) -> None:
    dataset = env.api.upload(demo_file)  # 8x8 agentview_image obs: encoded from them, nothing to render
    base = f"/datasets/{dataset['id']}/demos/demo_2"

    first = env.get(f"{base}/video")
    assert first.status_code == 202, first.text
    waiting = first.json()
    assert waiting["status"] == "queued" and waiting["source"] == "dataset" and waiting["bytes"] is None
    assert waiting["frames"] == waiting["length"] == 26 and waiting["fps"] == 20 and waiting["stride"] == 1
    again = env.get(f"{base}/video.mp4")  # the player asking meanwhile: the same job, not a second one
    assert again.status_code == 202 and again.json()["job_id"] == waiting["job_id"]
    assert [j["id"] for j in env.jobs() if j["kind"] == "video"] == [waiting["job_id"]]

    env.queue.run_pending()
    job = env.get(f"/jobs/{waiting['job_id']}").json()
    assert job["status"] == "succeeded", job["error"]
    assert job["metrics"]["videos"] == 1 and job["metrics"]["frames"] == 26

    ready = env.get(f"{base}/video")
    assert ready.status_code == 200 and ready.json()["status"] == "ready"
    assert ready.json()["url"] == f"/api/v1{base}/video.mp4"
    video = env.get(f"{base}/video.mp4")
    assert video.status_code == 200 and video.headers["content-type"] == "video/mp4"
    assert video.headers["accept-ranges"] == "bytes" and int(video.headers["content-length"]) == len(video.content)
    assert len(video.content) == ready.json()["bytes"]
    frames, fps = decoded(video.content)
    assert len(frames) == 26 and fps == 20
    assert frames[0].shape == (32, 32, 3)  # 8x8 images enlarged by whole pixels to a playable size
    with_token = env.api.client.get(f"/api/v1{base}/video.mp4",  # a <video> element cannot send a header
                                    params={"access_token": env.api.labeler["Authorization"].split()[1]})
    assert with_token.status_code == 200 and with_token.content == video.content

    part = env.get(f"{base}/video.mp4", headers={**env.api.labeler, "Range": "bytes=10-109"})
    assert part.status_code == 206 and part.content == video.content[10:110]
    assert part.headers["content-range"] == f"bytes 10-109/{len(video.content)}"
    head = env.api.client.head(f"/api/v1{base}/video.mp4", headers=env.api.labeler)
    assert head.status_code == 200 and head.headers["content-length"] == str(len(video.content))
    past = env.get(f"{base}/video.mp4", headers={**env.api.labeler, "Range": f"bytes={len(video.content)}-"})
    assert past.status_code == 416

    env.get(f"/datasets/{dataset['id']}/demos/demo_2/video")
    assert len([j for j in env.jobs() if j["kind"] == "video"]) == 1  # made once, served from the blob store


def test_an_admin_renders_a_whole_dataset_and_made_videos_are_skipped(env: Env, demo_file: Path) -> None:
    dataset = env.api.upload(demo_file)
    env.get(f"/datasets/{dataset['id']}/demos/demo_0/video")
    env.queue.run_pending()
    refused = env.api.client.post(f"/api/v1/datasets/{dataset['id']}/videos", headers=env.api.labeler)
    assert refused.status_code == 403
    response = env.api.client.post(f"/api/v1/datasets/{dataset['id']}/videos", headers=env.api.admin)
    assert response.status_code == 202, response.text
    assert response.json()["kind"] == "video"
    env.queue.run_pending()
    job = env.get(f"/jobs/{response.json()['id']}").json()
    assert job["status"] == "succeeded", job["error"]
    assert job["metrics"]["videos"] == dataset["num_demos"] - 1 and job["metrics"]["already_made"] == 1
    for i in range(dataset["num_demos"]):
        state = env.get(f"/datasets/{dataset['id']}/demos/demo_{i}/video")
        assert state.status_code == 200 and state.json()["frames"] == 20 + 3 * i, state.text
    assert env.queue.pending() == 0

    assert env.api.app.state.blobs.keys("videos/")
    deleted = env.api.client.delete(f"/api/v1/datasets/{dataset['id']}", headers=env.api.admin)
    assert deleted.status_code == 204, deleted.text
    assert not env.api.app.state.blobs.keys("videos/")


@pytest.fixture
def slow_heartbeat_env(tmp_path: Path, database_url: str) -> Iterator[Env]:
    yield from _env(tmp_path, database_url, job_heartbeat_seconds=60)


def test_videos_made_after_their_dataset_is_deleted_are_not_kept(slow_heartbeat_env: Env, demo_file: Path,
                                                                   monkeypatch) -> None:
    """Cancelled, then deleted, while it renders: the worker hears of the cancel at its next heartbeat (a minute
    here), so videos finished meanwhile would outlive the dataset's own sweep of its videos."""
    import worker.video

    env = slow_heartbeat_env
    dataset = env.api.upload(demo_file)
    job = env.api.client.post(f"/api/v1/datasets/{dataset['id']}/videos", headers=env.api.admin).json()
    render = worker.video.render_videos
    deleted: list[int] = []

    def delete_after_the_first(*args, on_video, **kwargs):  # type: ignore[no-untyped-def]
        def made(report, path):  # type: ignore[no-untyped-def]
            on_video(report, path)
            if not deleted:
                assert env.api.app.state.blobs.keys("videos/")  # the first video is stored
                for method, url in (("POST", f"/api/v1/jobs/{job['id']}/cancel"),
                                    ("DELETE", f"/api/v1/datasets/{dataset['id']}")):
                    response = env.api.client.request(method, url, headers=env.api.admin)
                    assert response.status_code in (200, 204), response.text
                deleted.append(dataset["id"])
        return render(*args, on_video=made, **kwargs)

    monkeypatch.setattr(worker.video, "render_videos", delete_after_the_first)
    env.queue.run_pending()
    assert deleted and env.get(f"/datasets/{dataset['id']}").status_code == 404
    assert env.api.app.state.blobs.keys("videos/") == []


def _unfilmable(path: Path, env_args: dict, *, states: bool) -> Path:
    """Low-dim demos without image obs: nothing to encode; whether they can be rendered is the test's."""
    rng = np.random.default_rng(0)
    with DemoWriter(path, env_args) as writer:
        for steps in (10, 12):
            writer.add_demo({"robot0_eef_pos": rng.normal(size=(steps, 3))}, rng.uniform(-1, 1, size=(steps, 7)),
                            states=rng.normal(size=(steps, 5)) if states else None)
    return path


def test_a_file_that_cannot_be_filmed_is_refused_saying_what_it_lacks(env: Env, tmp_path: Path) -> None:
    robosuite = {"env_name": "Lift", "type": 1, "env_kwargs": {}}
    for path, phrase in (
        (_unfilmable(tmp_path / "no_states.hdf5", robosuite, states=False), "demo_0 stores no simulator states"),
        (_unfilmable(tmp_path / "no_xml.hdf5", robosuite, states=True), "demo_0 stores no model XML"),
        (_unfilmable(tmp_path / "gym.hdf5", {"env_name": "Hopper-v4", "type": 2, "env_kwargs": {}}, states=True),
         "not a robosuite environment"),
    ):
        dataset = env.api.upload(path)
        before = env.api.snapshot()
        for url in (f"/datasets/{dataset['id']}/demos/demo_0/video", f"/datasets/{dataset['id']}/demos/demo_0/video.mp4"):
            response = env.get(url)
            assert response.status_code == 422, response.text
            assert "has no video: it has no image obs" in response.json()["detail"]
            assert phrase in response.json()["detail"], response.text
        everything = env.api.client.post(f"/api/v1/datasets/{dataset['id']}/videos", headers=env.api.admin)
        assert everything.status_code == 422 and phrase in everything.json()["detail"]
        assert env.api.snapshot() == before and env.queue.pending() == 0  # no job, nothing stored

    ok = env.api.upload(tmp_path / "no_xml.hdf5")
    for url, code, message in ((f"/datasets/{ok['id']}/demos/demo_9/video", 404, "has no demo 'demo_9'"),
                               ("/datasets/999/demos/demo_0/video.mp4", 404, "no dataset with id 999"),
                               ("/datasets/999/videos", 404, "no dataset with id 999")):
        response = (env.api.client.post(f"/api/v1{url}", headers=env.api.admin) if url.endswith("/videos")
                    else env.get(url))
        assert response.status_code == code and message in response.json()["detail"], response.text


def test_a_failed_video_says_why_until_asked_to_try_again(env: Env, tmp_path: Path) -> None:
    path = tmp_path / "unknown_task.hdf5"
    rng = np.random.default_rng(0)
    with DemoWriter(path, {"env_name": "NoSuchTask", "type": 1, "env_kwargs": {}}) as writer:  # robosuite has none
        writer.add_demo({"robot0_eef_pos": rng.normal(size=(6, 3))}, rng.uniform(-1, 1, size=(6, 7)),
                        states=rng.normal(size=(6, 5)), model_file="<mujoco/>")
    dataset = env.api.upload(path)
    url = f"/datasets/{dataset['id']}/demos/demo_0/video"
    assert env.get(url).status_code == 202  # its attributes promise a video: only robosuite can say otherwise
    env.queue.run_pending()
    failed = env.get(url)
    assert failed.status_code == 422, failed.text
    assert "could not be made" in failed.json()["detail"] and "NoSuchTask" in failed.json()["detail"]
    assert "retry=true" in failed.json()["detail"] and env.queue.pending() == 0
    retried = env.get(url, params={"retry": "true"})
    assert retried.status_code == 202 and env.queue.pending() == 1


@pytest.mark.slow
def test_a_video_rendered_from_states_on_sqlite(tmp_path: Path) -> None:
    """Rendered with robosuite in the worker: one per backend would add nothing but time."""
    path = write_renderable_file(tmp_path / "lift.hdf5", (7, 5))
    for env in _env(tmp_path, f"sqlite:///{tmp_path / 'videos.db'}", auto_migrate=True):
        dataset = env.api.upload(path)
        url = f"/datasets/{dataset['id']}/demos/demo_0/video"
        assert env.get(url).json()["source"] == "rendered"
        env.queue.run_pending()
        state = env.get(url)
        assert state.status_code == 200, state.text
        frames, fps = decoded(env.get(f"{url}.mp4").content)
        assert len(frames) == 7 and fps == 20 and frames[0].shape == (32, 32, 3)
        assert frames[0].std() > 5 and not np.array_equal(frames[0], frames[-1])  # a scene, and the arm moved


def test_an_upload_queues_every_demos_video_where_the_setting_says(tmp_path: Path, database_url: str,
                                                                    demo_file: Path) -> None:
    for env in _env(tmp_path, database_url, render_videos_after_upload=True):
        low_dim = env.api.upload(_unfilmable(tmp_path / "no_states.hdf5", {"env_name": "Lift", "type": 1,
                                                                           "env_kwargs": {}}, states=False))
        assert low_dim["num_demos"] == 2 and env.jobs() == []  # nothing to film: uploaded all the same
        dataset = env.api.upload(demo_file)
        (job,) = env.jobs()
        assert job["kind"] == "video" and job["dataset_id"] == dataset["id"]
        again = env.api.upload_response(demo_file)  # the same bytes: the dataset there, no second job
        assert again.status_code == 200 and len(env.jobs()) == 1
        env.queue.run_pending()
        assert env.get(f"/jobs/{job['id']}").json()["metrics"]["videos"] == dataset["num_demos"]
        assert env.get(f"/datasets/{dataset['id']}/demos/demo_11/video").status_code == 200


def test_post_jobs_sends_videos_to_their_own_route(env: Env, demo_file: Path) -> None:
    dataset = env.api.upload(demo_file)
    response = env.api.client.post("/api/v1/jobs", json={"kind": "video", "dataset_id": dataset["id"]},
                                   headers=env.api.admin)
    assert response.status_code == 422 and "videos are made with POST /api/v1/datasets/{id}/videos" in response.text
    assert env.jobs() == [] and env.queue.pending() == 0
