"""Hostile operations: what a killed process leaves behind, a client that stalls an upload, tokens in the access
log, and recordings that would keep the workers busy for everyone (issue 15).

Each refusal asserts its status, its message and that nothing changed (`api.snapshot()`); every test that takes
`api` runs on SQLite and PostgreSQL.
"""

from __future__ import annotations

import logging
import os
import secrets
import socket
import threading
import time
import types
from collections.abc import Awaitable, Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import anyio
import boto3
import httpx
import pytest
import sqlalchemy as sa
from uvicorn.logging import AccessFormatter

from server import orphans
from server.access_log import ACCESS_LOGGER, RedactTokens, uvicorn_server
from server.app import create_app
from server.blobstore import BlobStore, S3BlobStore, blob_store_from_settings
from server.datasets import upload
from server.datasets.upload import remove_stale_uploads
from server.jobs import store
from server.jobs.kinds.recording import queue_ranking_recording
from server.models import Job, JobKind
from tests.api.conftest import S3_CREDENTIALS, Api, make_settings
from tests.api.jobtools import SMALL_FILE_KEYS, TINY, ScoreRow, TimelineRow

HOUR = 3600.0


def _refused(api: Api, response: httpx.Response, status: int, message: str, before: dict[str, Any]) -> None:
    assert response.status_code == status, response.text
    assert message in response.json()["detail"], response.json()["detail"]
    assert api.snapshot() == before


def _set(api: Api, **settings: Any) -> None:
    """Change settings the routes read (`app.state.settings`) for the rest of the test."""
    api.settings = api.settings.model_copy(update=settings)
    api.app.state.settings = api.settings


# --------------------------------------------------------------------------- startup sweep


def _put(blobs: BlobStore, key: str, data: bytes, tmp_path: Path, age_s: float = 0.0) -> None:
    source = tmp_path / f"put-{secrets.token_hex(4)}"
    source.write_bytes(data)
    blobs.put_file(key, source)
    if age_s:
        path = blobs.local_path(key)
        os.utime(path, (time.time() - age_s, time.time() - age_s))


def _aged(path: Path, data: bytes, age_s: float) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    os.utime(path, (time.time() - age_s, time.time() - age_s))
    return path


def _running_job(api: Api, dataset_id: int) -> store.Claim:
    with api.database.transaction() as session:
        job_id = store.new_job(session, kind=JobKind.export, dataset_id=dataset_id, created_by="root",
                               parameters={"mode": "mask", "demos": ["demo_0"], "filename": "x.hdf5"}).id
    claim = store.claim(api.database, job_id, "live-worker")
    assert claim is not None
    return claim


def test_start_removes_what_a_killed_process_left_and_nothing_live(api: Api, demo_file: Path, tmp_path: Path,
                                                                   caplog: pytest.LogCaptureFixture) -> None:
    blobs = api.app.state.blobs
    dataset = api.upload(demo_file)
    with api.database.engine.connect() as connection:
        named = connection.execute(sa.text("SELECT blob_key FROM datasets")).scalar_one()
    os.utime(blobs.local_path(named), (time.time() - 2 * HOUR, time.time() - 2 * HOUR))  # old, but named
    live = _running_job(api, dataset["id"])
    dead_token = secrets.token_hex(16)

    orphan_dataset = f"datasets/{secrets.token_hex(16)}.hdf5"  # stored, then the process died before its commit
    _put(blobs, orphan_dataset, b"x" * 8400, tmp_path, age_s=2 * HOUR)
    young_dataset = f"datasets/{secrets.token_hex(16)}.hdf5"  # another process's, a moment from its commit
    _put(blobs, young_dataset, b"young", tmp_path, age_s=60)
    no_row = f"jobs/99999/{dead_token}/model.tar"  # a job row that never committed (or was deleted)
    _put(blobs, no_row, b"m" * 100, tmp_path, age_s=2 * HOUR)
    lost_claim = f"jobs/{live.job_id}/{dead_token}/x.hdf5"  # an earlier, dead claim of an existing job
    _put(blobs, lost_claim, b"e" * 10, tmp_path, age_s=2 * HOUR)
    live_claim = f"jobs/{live.job_id}/{live.token}/x.hdf5"  # its running worker may yet name it
    _put(blobs, live_claim, b"live", tmp_path, age_s=2 * HOUR)
    foreign = ["datasets/notes.txt", "other/readme.txt"]  # not a layout the service writes: not ours to judge
    for key in foreign:
        _put(blobs, key, b"n", tmp_path, age_s=2 * HOUR)

    staging = api.settings.upload_dir
    dead = _aged(staging / "upload-dead.part", b"p" * 500, 120)  # the idle timeout (60 s) is long past
    dead_locked = _aged(staging / "upload-gone.part", b"g" * 20, 120)  # its lock file stayed, but no one holds it
    _aged(staging / "upload-gone.lock", b"", 120)
    _aged(staging / "upload-early.lock", b"", 120)  # killed between making its lock and its staging file
    recent = _aged(staging / "upload-recent.part", b"recent", 10)  # younger than the timeout: may be live
    held = _aged(staging / "upload-held.part", b"h" * 7, 120)  # old, but a live upload holds its lock: between
    lock = upload._StagingLock(staging / "upload-held.lock")  # batches, or being checked, in another process
    before = api.snapshot()
    try:
        with caplog.at_level(logging.WARNING):
            again = create_app(api.settings, database=api.database, blobs=blobs, queue=api.app.state.queue)
        assert sorted(p.name for p in staging.iterdir()) == ["upload-held.lock", held.name, recent.name]
    finally:
        lock.release()
    assert again.state.blobs is blobs
    assert not dead.exists() and not dead_locked.exists()

    removed = {orphan_dataset, no_row, lost_claim}
    assert blobs.keys() == sorted(set(before["blobs"]) - removed)
    assert {named, young_dataset, live_claim, *foreign} <= set(blobs.keys())
    assert api.snapshot()["rows"] == before["rows"]
    messages = [r.getMessage() for r in caplog.records]
    assert "removed 3 orphaned blob(s), 8510 bytes, that no row names" in " ".join(messages), messages
    assert f"removed 2 stale upload staging file(s), 520 bytes, from {staging}" in messages, messages

    # The holder died without cleaning up (its lock went with it): the next start removes its file; the one
    # after finds nothing more and says nothing.
    for found in (["removed 1 stale upload staging file(s), 7 bytes"], []):
        caplog.clear()
        with caplog.at_level(logging.WARNING):
            create_app(api.settings, database=api.database, blobs=blobs, queue=api.app.state.queue)
        assert [r.getMessage().split(", from")[0] for r in caplog.records if "removed" in r.getMessage()] == found
    assert sorted(p.name for p in staging.iterdir()) == [recent.name]


def test_s3_blob_ages_come_from_the_listing_and_the_sweep_uses_them(api: Api, demo_file: Path, tmp_path: Path,
                                                                    s3_endpoint: str,
                                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    bucket = f"sweep-{secrets.token_hex(4)}"
    boto3.client("s3", endpoint_url=s3_endpoint, region_name=S3_CREDENTIALS["s3_region"],
                 aws_access_key_id=S3_CREDENTIALS["s3_access_key_id"],
                 aws_secret_access_key=S3_CREDENTIALS["s3_secret_access_key"]).create_bucket(Bucket=bucket)
    s3 = blob_store_from_settings(make_settings(tmp_path, None, blob_url=f"s3://{bucket}/pre",
                                                s3_endpoint_url=s3_endpoint, **S3_CREDENTIALS))
    assert isinstance(s3, S3BlobStore)
    api.upload(demo_file)
    with api.database.engine.connect() as connection:
        named = connection.execute(sa.text("SELECT blob_key FROM datasets")).scalar_one()
    orphan = f"datasets/{secrets.token_hex(16)}.hdf5"
    started = time.time()
    _put(s3, named, b"named", tmp_path)
    _put(s3, orphan, b"o" * 42, tmp_path)

    entries = s3.entries("datasets/")
    assert [(e.key, e.size) for e in entries] == sorted([(named, 5), (orphan, 42)])
    assert all(started - 60 < e.stored_at < time.time() + 60 for e in entries)  # LastModified; clocks may differ
    assert orphans.remove_orphan_blobs(api.database, s3, HOUR) == (0, 0)  # both young
    later = time.time() + 2 * HOUR
    monkeypatch.setattr(orphans, "time", types.SimpleNamespace(time=lambda: later))
    assert orphans.remove_orphan_blobs(api.database, s3, HOUR) == (1, 42)
    assert s3.keys() == [named]


# --------------------------------------------------------------------------- stalled uploads


def _upload_scope(api: Api, declared: int) -> dict[str, Any]:
    token = api.admin["Authorization"].encode()
    return {
        "type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": "POST", "scheme": "http",
        "path": "/api/v1/datasets", "raw_path": b"/api/v1/datasets", "query_string": b"name=stalled.hdf5",
        "root_path": "", "client": ("127.0.0.1", 40000), "server": ("testserver", 80),
        "headers": [(b"host", b"testserver"), (b"authorization", token), (b"content-type", b"application/x-hdf5"),
                    (b"content-length", str(declared).encode())],
    }


def _stalled_upload(api: Api, while_stalled: Callable[[], Awaitable[None]], timeout: float) -> list[dict[str, Any]]:
    """Send an upload's first 100 bytes and then nothing, running `while_stalled` once it stalls, until the
    server cuts it off; the messages the app sent back."""
    sent: list[dict[str, Any]] = []
    calls = 0

    async def receive() -> dict[str, Any]:
        nonlocal calls
        calls += 1
        if calls == 1:
            return {"type": "http.request", "body": b"\x89HDF" * 25, "more_body": True}
        await while_stalled()
        await anyio.sleep_forever()
        raise AssertionError("unreachable")

    async def send(message: dict[str, Any]) -> None:
        sent.append(message)

    async def call() -> None:
        with anyio.fail_after(timeout):
            await api.app(_upload_scope(api, 1000), receive, send)

    anyio.run(call)
    return sent


def test_a_stalled_upload_keeps_no_one_else_from_writing(api: Api, demo_file: Path) -> None:
    """While an upload's body streams in, its request holds a session: other writers (a labeler's PUT) must be
    answered at once, not after the upload (on SQLite, writers queue for one write lock)."""
    dataset = api.upload(demo_file)
    _set(api, upload_idle_timeout_seconds=3)
    seen_while_stalled: dict[str, Any] = {}

    def put_label() -> None:
        started = time.monotonic()
        response = api.client.put(f"/api/v1/datasets/{dataset['id']}/demos/demo_0/label", json={"label": "good"},
                                  headers=api.labeler)
        seen_while_stalled.update(status=response.status_code, seconds=time.monotonic() - started)

    async def label_meanwhile() -> None:
        await anyio.to_thread.run_sync(put_label)

    sent = _stalled_upload(api, label_meanwhile, timeout=30)
    assert seen_while_stalled["status"] == 200 and seen_while_stalled["seconds"] < 2, seen_while_stalled
    assert next(m for m in sent if m["type"] == "http.response.start")["status"] == 408
    labels = api.client.get(f"/api/v1/datasets/{dataset['id']}/demos", params={"label": "good"}, headers=api.admin)
    assert [d["name"] for d in labels.json()["items"]] == ["demo_0"]


def test_a_stalled_upload_is_cut_off_with_408_and_leaves_nothing(api: Api) -> None:
    _set(api, upload_idle_timeout_seconds=0.5)
    before = api.snapshot()
    seen_while_stalled: dict[str, Any] = {}

    async def sweep_meanwhile() -> None:
        # Another process starting would sweep the staging folder: the live upload's file is older than the
        # timeout there, but locked, so it stays.
        (part,) = api.settings.upload_dir.glob("upload-*.part")
        for path in (part, part.with_suffix(".lock")):
            os.utime(path, (time.time() - HOUR, time.time() - HOUR))
        seen_while_stalled["swept"] = remove_stale_uploads(api.settings.upload_dir, 0.5)
        seen_while_stalled["still_there"] = part.exists() and part.with_suffix(".lock").exists()

    started = time.monotonic()
    sent = _stalled_upload(api, sweep_meanwhile, timeout=10)
    elapsed = time.monotonic() - started
    assert 0.5 <= elapsed < 5, elapsed
    start = next(m for m in sent if m["type"] == "http.response.start")
    body = b"".join(m.get("body", b"") for m in sent if m["type"] == "http.response.body")
    assert start["status"] == 408, body
    assert (b"connection", b"close") in start["headers"]
    assert httpx.Response(408, content=body).json()["detail"] == (
        "upload aborted: no data arrived for 0.5 s (DISCERN_UPLOAD_IDLE_TIMEOUT_SECONDS) after 100 bytes")
    assert seen_while_stalled == {"swept": (0, 0), "still_there": True}
    assert api.snapshot() == before  # the partial file went with the request


# --------------------------------------------------------------------------- the access log


def test_the_access_log_filter_redacts_the_record_uvicorn_emits() -> None:
    # uvicorn/protocols/http/{h11,httptools}_impl.py: access_logger.info('%s - "%s %s HTTP/%s" %d', client,
    # method, get_path_with_query_string(scope), http_version, status)
    def record(path: str) -> logging.LogRecord:
        return logging.LogRecord(ACCESS_LOGGER, logging.INFO, __file__, 1, '%s - "%s %s HTTP/%s" %d',
                                 ("127.0.0.1:51234", "GET", path, "1.1", 200), None)

    for path, shown in (
        ("/api/v1/me?access_token=dsc_secret", "/api/v1/me?access_token=***"),
        ("/api/v1/jobs/1/events?x=1&token=dsc_secret&y=2", "/api/v1/jobs/1/events?x=1&token=***&y=2"),
        ("/a?access%5Ftoken=dsc_secret", "/a?access%5Ftoken=***"),  # the app decodes the name: so does the filter
        ("/a?ACCESS_TOKEN=dsc_secret&access_token=dsc_secret", "/a?ACCESS_TOKEN=***&access_token=***"),
        ("/a?q=#&access_token=dsc_secret", "/a?q=#&access_token=***"),  # a raw '#' reaches the app's query too
        ("/a?tokens=2&page=1", "/a?tokens=2&page=1"),
        ("/api/v1/health", "/api/v1/health"),
    ):
        item = record(path)
        assert RedactTokens().filter(item) is True
        assert item.getMessage() == f'127.0.0.1:51234 - "GET {shown} HTTP/1.1" 200'
        line = AccessFormatter('%(client_addr)s - "%(request_line)s" %(status_code)s', use_colors=False).format(item)
        assert line == f'127.0.0.1:51234 - "GET {shown} HTTP/1.1" 200 OK'
        assert "dsc_secret" not in line


class _Lines(logging.Handler):
    def __init__(self) -> None:
        super().__init__()
        self.setFormatter(AccessFormatter('%(client_addr)s - "%(request_line)s" %(status_code)s', use_colors=False))
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(self.format(record))


@contextmanager
def _served(api: Api) -> Iterator[tuple[int, _Lines]]:
    """The app on a real socket, started the way `discern serve` starts it, its access log collected."""
    server = uvicorn_server(api.app, "127.0.0.1", 0)
    lines = _Lines()
    access = logging.getLogger(ACCESS_LOGGER)
    access.addHandler(lines)
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        deadline = time.monotonic() + 10
        while not server.started:
            assert time.monotonic() < deadline and thread.is_alive(), "uvicorn did not start"
            time.sleep(0.02)
        yield server.servers[0].sockets[0].getsockname()[1], lines
    finally:
        server.should_exit = True
        thread.join(10)
        access.removeHandler(lines)


def test_tokens_never_reach_the_access_log_of_a_real_server(api: Api) -> None:
    _set(api, upload_idle_timeout_seconds=0.5)
    admin = api.admin["Authorization"].removeprefix("Bearer ")
    labeler = api.labeler["Authorization"].removeprefix("Bearer ")
    before = api.snapshot()
    with _served(api) as (port, log):
        base = f"http://127.0.0.1:{port}/api/v1"
        me = httpx.get(f"{base}/me", params={"access_token": admin})
        assert me.status_code == 200 and me.json()["name"] == "root"
        assert httpx.get(f"{base}/me?access%5Ftoken={labeler}").json()["name"] == "lena"
        assert httpx.get(f"{base}/health", params={"token": labeler, "page": "1"}).status_code == 200

        # A client that sends headers and part of the body, then nothing: 408 after the idle timeout.
        with socket.create_connection(("127.0.0.1", port), timeout=5) as client:
            client.sendall(b"POST /api/v1/datasets?name=slow.hdf5 HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                           + f"Authorization: Bearer {admin}\r\n".encode()
                           + b"Content-Type: application/x-hdf5\r\nContent-Length: 5000\r\n\r\n" + b"x" * 300)
            started = time.monotonic()
            answer = b""
            while b"}" not in answer:
                chunk = client.recv(4096)
                if not chunk:
                    break
                answer += chunk
            waited = time.monotonic() - started
        assert answer.startswith(b"HTTP/1.1 408 "), answer
        assert b"no data arrived for 0.5 s (DISCERN_UPLOAD_IDLE_TIMEOUT_SECONDS) after 300 bytes" in answer
        assert 0.4 < waited < 5, waited
    logged = "\n".join(log.lines)
    assert admin not in logged and labeler not in logged, logged
    assert '"GET /api/v1/me?access_token=*** HTTP/1.1" 200 OK' in logged, logged
    assert '"GET /api/v1/me?access%5Ftoken=*** HTTP/1.1" 200 OK' in logged, logged
    assert '"GET /api/v1/health?token=***&page=1 HTTP/1.1" 200 OK' in logged, logged
    assert '"POST /api/v1/datasets?name=slow.hdf5 HTTP/1.1" 408 Request Timeout' in logged, logged
    assert api.snapshot() == before


# --------------------------------------------------------------------------- recordings


SMALL = {**TINY, "obs_keys": SMALL_FILE_KEYS}




def _ranking(api: Api, demo_file: Path) -> int:
    """A succeeded train job (by admin 'root') with a two-demo ranking, written directly: no training runs."""
    dataset = api.upload(demo_file)
    imported = api.client.post(f"/api/v1/datasets/{dataset['id']}/label-imports", headers=api.admin,
                               json={"filter_key": "familiar_known"})
    assert imported.status_code == 200, imported.text
    job = api.client.post("/api/v1/jobs", headers=api.admin,
                          json={"dataset_id": dataset["id"], "hyperparameters": SMALL})
    assert job.status_code == 201, job.text
    api.app.state.queue.huey.flush()  # nothing runs it: the ranking is written below
    claim = store.claim(api.database, job.json()["id"], "test")
    assert claim is not None
    store.finish_ranking(api.database, claim, [ScoreRow("demo_3"), ScoreRow("demo_1", score=0.5)],
                         [TimelineRow("demo_3"), TimelineRow("demo_1")], output_key=None, output_bytes=None, metrics={})
    return claim.job_id


def _record(api: Api, headers: dict[str, str], **body: Any) -> httpx.Response:
    return api.client.post("/api/v1/recordings", headers=headers, json=body)


def test_recordings_ask_only_for_frames_within_the_server_limits(api: Api, demo_file: Path) -> None:
    job_id = _ranking(api, demo_file)
    before = api.snapshot()
    for who in (api.labeler, api.admin):  # admins too: the limits guard the workers everybody shares
        _refused(api, _record(api, who, job_id=job_id, render=True, image_size=1024), 422,
                 "image_size: 1024 is larger than this server allows, 256 pixels (DISCERN_MAX_RECORDING_IMAGE_SIZE)",
                 before)
        _refused(api, _record(api, who, job_id=job_id, max_frames=100_000), 422,
                 "max_frames: 100000 is more than this server allows, 1000 frames per demo "
                 "(DISCERN_MAX_RECORDING_FRAMES)", before)
        _refused(api, _record(api, who, job_id=job_id, image_size=4096), 422, "image_size", before)  # the schema's

    _set(api, max_recording_image_size=64, max_recording_frames=10)
    _refused(api, _record(api, api.labeler, job_id=job_id, image_size=65), 422,
             "image_size: 65 is larger than this server allows, 64 pixels", before)
    _refused(api, _record(api, api.labeler, job_id=job_id, image_size=64, max_frames=11), 422,
             "max_frames: 11 is more than this server allows, 10 frames per demo", before)
    at_limit = _record(api, api.labeler, job_id=job_id, image_size=64, max_frames=10, frame_stride=1)
    assert at_limit.status_code == 201, at_limit.text
    assert (at_limit.json()["image_size"], at_limit.json()["max_frames"]) == (64, 10)
    # Nothing asked for: the defaults, within the limits (the schema's 128 pixels would be past 64 here).
    unasked = _record(api, api.labeler, job_id=job_id)
    assert unasked.status_code == 201, unasked.text
    assert (unasked.json()["image_size"], unasked.json()["max_frames"]) == (64, 10)


def _active_recording_ids(api: Api, name: str) -> list[int]:
    with api.database.engine.connect() as connection:
        return list(connection.execute(
            sa.select(Job.id).where(Job.kind == JobKind.recording, Job.created_by == name,
                                    Job.status.in_(("queued", "running"))).order_by(Job.id)).scalars())


def test_one_person_may_queue_only_so_many_recordings(api: Api, demo_file: Path) -> None:
    job_id = _ranking(api, demo_file)
    _set(api, max_active_recordings_per_user=2)
    # The system's recordings of root's ranking (as after every ranking) are root's, but count against no one.
    automatic = [queue_ranking_recording(api.database, job_id) for _ in range(3)]
    assert None not in automatic

    for who, name in ((api.admin, "root"), (api.labeler, "lena")):
        for _ in range(2):
            made = _record(api, who, job_id=job_id, demos=["demo_1"])
            assert made.status_code == 201, made.text
        before = api.snapshot()
        _refused(api, _record(api, who, job_id=job_id, demos=["demo_3"]), 429,
                 f"{name!r} already has 2 recording(s) queued or running, the most one person may have at once "
                 "(2, DISCERN_MAX_ACTIVE_RECORDINGS_PER_USER): wait for one to finish, or cancel one", before)

    # A finished one frees its place: lena cancels one of hers and may ask again.
    mine = _active_recording_ids(api, "lena")
    assert len(mine) == 2
    cancelled = api.client.post(f"/api/v1/recordings/{mine[0]}/cancel", headers=api.labeler)
    assert cancelled.status_code == 200 and cancelled.json()["status"] == "cancelled"
    assert _record(api, api.labeler, job_id=job_id).status_code == 201
    assert _record(api, api.labeler, job_id=job_id).status_code == 429


def test_the_recording_limit_holds_under_concurrent_requests(api: Api, demo_file: Path) -> None:
    job_id = _ranking(api, demo_file)
    _set(api, max_active_recordings_per_user=2)
    start = threading.Barrier(6)
    codes: list[int] = []

    def ask() -> None:
        start.wait()
        codes.append(_record(api, api.labeler, job_id=job_id).status_code)

    threads = [threading.Thread(target=ask) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert sorted(codes) == [201, 201, 429, 429, 429, 429]
    assert len(_active_recording_ids(api, "lena")) == 2


def test_a_labeler_cancels_only_their_own_recordings(api: Api, demo_file: Path) -> None:
    job_id = _ranking(api, demo_file)
    automatic = queue_ranking_recording(api.database, job_id)  # root's ranking, so root's recording
    roots = _record(api, api.admin, job_id=job_id).json()["id"]
    other = api.token("olga", "labeler")
    olgas = _record(api, other, job_id=job_id).json()["id"]
    lenas = _record(api, api.labeler, job_id=job_id).json()["id"]
    before = api.snapshot()
    for recording_id, owner in ((roots, "root"), (olgas, "olga"), (automatic, "root")):
        _refused(api, api.client.post(f"/api/v1/recordings/{recording_id}/cancel", headers=api.labeler), 403,
                 f"recording {recording_id} was asked for by {owner!r}: a labeler may cancel only their own "
                 "recordings (an admin may cancel any)", before)
    # A missing one is still a 404, not a 403.
    _refused(api, api.client.post("/api/v1/recordings/99999/cancel", headers=api.labeler), 404,
             "no recording with id 99999", before)

    own = api.client.post(f"/api/v1/recordings/{lenas}/cancel", headers=api.labeler)
    assert own.status_code == 200 and own.json()["status"] == "cancelled" and own.json()["message"] == (
        "cancelled by lena")
    for recording_id in (olgas, automatic):  # an admin may cancel anyone's
        by_admin = api.client.post(f"/api/v1/recordings/{recording_id}/cancel", headers=api.admin)
        assert by_admin.status_code == 200 and by_admin.json()["status"] == "cancelled", by_admin.text
