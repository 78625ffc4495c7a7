"""Requests in slots: at most N handled at once, a slot given back when the response starts (so a stream holds
none), uploads exempt, and many concurrent writes all answered rather than stalling."""

from __future__ import annotations

import anyio
import httpx

from server.limits import RequestSlotsMiddleware
from tests.api.conftest import Api

UPLOAD = ("POST", "/upload")


class Probe:
    """An ASGI app that counts the requests it is handling; /stream starts its response and then waits."""

    def __init__(self) -> None:
        self.now = self.most = 0
        self.release_stream = anyio.Event()

    async def __call__(self, scope, receive, send) -> None:  # type: ignore[no-untyped-def]
        self.now += 1
        self.most = max(self.most, self.now)
        try:
            if scope["path"] == "/stream":
                await send({"type": "http.response.start", "status": 200, "headers": []})
                await self.release_stream.wait()
                await send({"type": "http.response.body", "body": b"done"})
                return
            await anyio.sleep(0.05)
            await send({"type": "http.response.start", "status": 200, "headers": []})
            await send({"type": "http.response.body", "body": b"ok"})
        finally:
            self.now -= 1


async def _call(app, method: str, path: str) -> int:  # type: ignore[no-untyped-def]
    sent: list[dict] = []

    async def receive() -> dict:
        return {"type": "http.request", "body": b"", "more_body": False}

    async def send(message: dict) -> None:
        sent.append(message)

    await app({"type": "http", "method": method, "path": path, "headers": []}, receive, send)
    return sent[0]["status"]


def test_no_more_than_the_slots_are_handled_at_once_and_a_stream_holds_none() -> None:
    async def scenario() -> tuple[int, int, int]:
        probe = Probe()
        app = RequestSlotsMiddleware(probe, slots=2, exempt={UPLOAD})
        statuses: list[int] = []
        async with anyio.create_task_group() as tasks:
            tasks.start_soon(_call, app, "GET", "/stream")  # answers at once, finishes only when told
            await anyio.sleep(0.01)

            async def one(path: str) -> None:
                statuses.append(await _call(app, "GET", path))

            for _ in range(8):
                tasks.start_soon(one, "/work")
            with anyio.fail_after(10):
                while len(statuses) < 8:  # all eight end while the stream is still open
                    await anyio.sleep(0.01)
            streaming_and_working = probe.most
            probe.most = 0
            for _ in range(4):  # uploads take no slot: four at once beside the open stream
                tasks.start_soon(_call, app, "POST", "/upload/")
            await anyio.sleep(0.02)
            uploads_at_once = probe.most
            probe.release_stream.set()
        return len(statuses), streaming_and_working, uploads_at_once

    answered, most, uploads = anyio.run(scenario)
    assert answered == 8
    assert most == 3  # two slots of work, and the stream that gave its slot back when it started answering
    assert uploads == 5  # the four uploads and the stream


def test_many_writes_at_once_are_all_answered(api: Api, demo_file) -> None:
    """Sixty label writes at once used to take every thread the routes run in while one of them held SQLite's
    write lock and waited for a thread to commit in: the server stalled until its 30 s timeouts failed them."""
    dataset = api.upload(demo_file)
    transport = httpx.ASGITransport(app=api.app)

    async def scenario() -> list[int]:
        async with httpx.AsyncClient(transport=transport, base_url="http://test", headers=api.admin) as client:
            async def put(i: int) -> int:
                response = await client.put(f"/api/v1/datasets/{dataset['id']}/demos/demo_{i % 12}/label",
                                            json={"label": ("good", "okay", "bad")[i % 3]})
                return response.status_code

            statuses: list[int] = []

            async def one(i: int) -> None:
                statuses.append(await put(i))

            async with anyio.create_task_group() as tasks:
                for i in range(60):
                    tasks.start_soon(one, i)
            return statuses

    statuses = anyio.run(scenario)
    assert statuses == [200] * 60
    history = api.client.get(f"/api/v1/datasets/{dataset['id']}/demos/demo_0/labels", headers=api.admin).json()
    assert len(history) == 5  # demo_0 got writes 0, 12, 24, 36 and 48, each recorded
