"""Limits on what one request may take: its body (other than an upload's), a NUL in its URL, and a slot among
the requests the server handles at once."""

from __future__ import annotations

import json

import anyio
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send


def _passes_by(scope: Scope, exempt: set[tuple[str, str]]) -> bool:
    """Whether a limit leaves this request alone: not HTTP, or one of the (method, path) routes it exempts."""
    return scope["type"] != "http" or (scope["method"], scope["path"].rstrip("/")) in exempt


class _TooLarge(HTTPException):
    """An HTTPException, so FastAPI's body parsing passes it on as a 413 rather than a generic 400."""


class BodyLimitMiddleware:
    """413 for bodies over `limit` bytes, by Content-Length up front or by counting a chunked body.

    Routes that stream their body to disk themselves (uploads) are exempt and enforce their own limit.
    """

    def __init__(self, app: ASGIApp, limit: int, exempt: set[tuple[str, str]]) -> None:
        self.app = app
        self.limit = limit
        self.exempt = exempt

    def _message(self) -> str:
        return f"request body is larger than the limit of {self.limit} bytes (DISCERN_MAX_JSON_BYTES)"

    async def _refuse(self, send: Send) -> None:
        body = json.dumps({"detail": self._message()}).encode()
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", b"application/json"),
                                (b"content-length", str(len(body)).encode()),
                                (b"connection", b"close")]})
        await send({"type": "http.response.body", "body": body})

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if _passes_by(scope, self.exempt):
            await self.app(scope, receive, send)
            return
        for name, value in scope.get("headers", []):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = 0
                if declared > self.limit:
                    await self._refuse(send)
                    return

        received = 0
        started = False

        async def counting_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.limit:
                    raise _TooLarge(413, self._message())
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, counting_receive, tracking_send)
        except _TooLarge:
            if started:
                raise
            await self._refuse(send)


class NulInUrlMiddleware:
    """400 for a NUL character anywhere in the URL: no name Discern stores can contain one, and PostgreSQL
    refuses to even compare text with it, so it is turned away before it reaches a query."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http" and ("\x00" in scope["path"] or b"%00" in scope.get("query_string", b"")):
            body = json.dumps({"detail": "the URL contains a NUL character (%00), which no name may contain"})
            await send({"type": "http.response.start", "status": 400,
                        "headers": [(b"content-type", b"application/json"),
                                    (b"content-length", str(len(body)).encode())]})
            await send({"type": "http.response.body", "body": body.encode()})
            return
        await self.app(scope, receive, send)


class RequestSlotsMiddleware:
    """At most `slots` requests are handled at once; the others wait their turn in the event loop.

    Each route runs its session dependency, its body and its commit as separate calls into the thread pool, and
    a write transaction on SQLite holds the database's write lock from its first statement to its commit. With
    every pool thread taken by requests waiting on that lock (or on a pooled connection), the request holding it
    found no thread to commit in, and the server stalled until timeouts fired (bench/api_load.py: 55 of 4,000
    requests answered at 200 a second, most failing after 30 s). Fewer slots than threads keeps a thread free
    for every request that holds one. A slot is given back when the response starts (the commit has run by
    then: the session dependency ends before the response is sent), so a long download or event stream holds
    none; uploads (`exempt`) stream their body for minutes and take none either.
    """

    def __init__(self, app: ASGIApp, slots: int, exempt: set[tuple[str, str]]) -> None:
        self.app = app
        self.slots = slots
        self.exempt = exempt
        self._limiter: anyio.CapacityLimiter | None = None  # made in the event loop that serves

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if _passes_by(scope, self.exempt):
            await self.app(scope, receive, send)
            return
        if self._limiter is None:
            self._limiter = anyio.CapacityLimiter(self.slots)
        limiter = self._limiter
        borrower = object()
        await limiter.acquire_on_behalf_of(borrower)
        held = True

        def give_back() -> None:
            nonlocal held
            if held:
                held = False
                limiter.release_on_behalf_of(borrower)

        async def releasing_send(message: Message) -> None:
            if message["type"] == "http.response.start":
                give_back()
            await send(message)

        try:
            await self.app(scope, receive, releasing_send)
        finally:
            give_back()
