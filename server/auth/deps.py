"""Dependencies that turn the Authorization header into a Principal and enforce roles."""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from starlette.concurrency import run_in_threadpool

from server.auth.service import ANONYMOUS, Principal, authenticate, hash_token
from server.db import Database, DatabaseDep
from server.errors import Forbidden, Unauthorized
from server.models import Role

_bearer = HTTPBearer(auto_error=False, description="A token from `discern token create` or POST /api/v1/tokens.")
_CHALLENGE = {"WWW-Authenticate": "Bearer"}
TOKEN_QUERY = "access_token"
"""The query parameter that carries the token where a browser cannot send a header: EventSource, a viewer
fetching a recording, a download link. Only on GET and HEAD, so it never authorises a change."""


def _token(request: Request, credentials: HTTPAuthorizationCredentials | None) -> str | None:
    if credentials is not None and credentials.credentials:
        return credentials.credentials
    if request.method in ("GET", "HEAD"):
        return request.query_params.get(TOKEN_QUERY) or None
    return None


class RecentTokens:
    """Tokens found valid in the last `ttl` seconds, by hash: a client sends one token with every request, and
    looking it up each time cost a thread hop, a pooled connection, a transaction and a query on every request
    (bench/api_load.py's per-request rows show what a request costs). A token deleted through this process is
    forgotten once the deletion commits; one deleted by another process (`discern token delete`, another API
    process), or looked up while the deletion commits, is refused within `ttl`. Only valid tokens are kept, at
    most `size` of them, so made-up tokens are looked up every time and fill nothing."""

    def __init__(self, ttl: float = 1.0, size: int = 1024) -> None:
        self.ttl = ttl
        self.size = size
        self._seen: OrderedDict[str, tuple[float, Principal]] = OrderedDict()
        self._lock = threading.Lock()  # forget() runs after a commit, on the thread pool

    def get(self, token_hash: str) -> Principal | None:
        with self._lock:
            seen = self._seen.get(token_hash)
            if seen is None or time.monotonic() - seen[0] >= self.ttl:
                return None
            self._seen.move_to_end(token_hash)
            return seen[1]

    def put(self, token_hash: str, principal: Principal) -> None:
        with self._lock:
            self._seen[token_hash] = (time.monotonic(), principal)
            self._seen.move_to_end(token_hash)
            while len(self._seen) > self.size:
                self._seen.popitem(last=False)

    def forget(self) -> None:
        with self._lock:
            self._seen.clear()


def _look_up(database: Database, token: str) -> Principal | None:
    # A short read of its own, so no transaction stays open while a long upload streams in.
    with database.transaction(write=False) as session:
        return authenticate(session, token)


async def get_principal(
    request: Request,
    database: DatabaseDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> Principal:
    """`async`, so a token seen in the last second costs no thread hop; a lookup runs on the thread pool."""
    if not request.app.state.settings.auth_enabled:
        return ANONYMOUS
    token = _token(request, credentials)
    if token is None:
        raise Unauthorized(f"missing bearer token: send 'Authorization: Bearer <token>' (or, on GET, "
                           f"?{TOKEN_QUERY}=<token>)", headers=_CHALLENGE)
    recent: RecentTokens = request.app.state.recent_tokens
    token_hash = hash_token(token)
    principal = recent.get(token_hash)
    if principal is None:
        principal = await run_in_threadpool(_look_up, database, token)
        if principal is None:
            raise Unauthorized("invalid bearer token: unknown or deleted", headers=_CHALLENGE)
        recent.put(token_hash, principal)
    return principal


async def require_admin(principal: Annotated[Principal, Depends(get_principal)]) -> Principal:
    if principal.role != Role.admin:
        raise Forbidden(f"this needs the admin role; token {principal.name!r} has role {principal.role.value}")
    return principal


PrincipalDep = Annotated[Principal, Depends(get_principal)]
"""Any role: reading, and labeling (a labeler may do both)."""
AdminDep = Annotated[Principal, Depends(require_admin)]
