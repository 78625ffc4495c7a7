"""Dependencies that turn the Authorization header into a Principal and enforce roles."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from server.auth.service import ANONYMOUS, Principal, authenticate
from server.db import DatabaseDep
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


def get_principal(
    request: Request,
    database: DatabaseDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> Principal:
    if not request.app.state.settings.auth_enabled:
        return ANONYMOUS
    token = _token(request, credentials)
    if token is None:
        raise Unauthorized(f"missing bearer token: send 'Authorization: Bearer <token>' (or, on GET, "
                           f"?{TOKEN_QUERY}=<token>)", headers=_CHALLENGE)
    # A short read of its own, so no transaction stays open while a long upload streams in.
    with database.transaction(write=False) as session:
        principal = authenticate(session, token)
    if principal is None:
        raise Unauthorized("invalid bearer token: unknown or deleted", headers=_CHALLENGE)
    return principal


async def require_admin(principal: Annotated[Principal, Depends(get_principal)]) -> Principal:
    if principal.role != Role.admin:
        raise Forbidden(f"this needs the admin role; token {principal.name!r} has role {principal.role.value}")
    return principal


PrincipalDep = Annotated[Principal, Depends(get_principal)]
"""Any role: reading, and labeling (a labeler may do both)."""
AdminDep = Annotated[Principal, Depends(require_admin)]
