from __future__ import annotations

from fastapi import APIRouter, Request, status

from server.auth import service
from server.auth.deps import AdminDep, PrincipalDep
from server.auth.schemas import Me, TokenCreate, TokenCreated, TokenOut
from server.bounds import Id
from server.db import SessionDep, after_commit

router = APIRouter(tags=["tokens"])


@router.get("/me", response_model=Me)
def whoami(principal: PrincipalDep) -> Me:
    """The calling token's name and role."""
    return Me(name=principal.name, role=principal.role)


@router.get("/tokens", response_model=list[TokenOut])
def list_tokens(session: SessionDep, _: AdminDep) -> list[TokenOut]:
    return [TokenOut.model_validate(t) for t in service.list_tokens(session)]


@router.post("/tokens", response_model=TokenCreated, status_code=status.HTTP_201_CREATED)
def create_token(body: TokenCreate, session: SessionDep, _: AdminDep) -> TokenCreated:
    token, value = service.create_token(session, body.name, body.role)
    return TokenCreated.model_validate({**TokenOut.model_validate(token).model_dump(), "token": value})


@router.delete("/tokens/{token_id}", status_code=status.HTTP_204_NO_CONTENT)
def delete_token(token_id: Id, request: Request, session: SessionDep, _: AdminDep) -> None:
    """Revoke a token; labels it recorded keep its name. Refused at once by this process, within a second by
    others (`RecentTokens`)."""
    service.delete_token(session, token_id)
    after_commit(session, request.app.state.recent_tokens.forget)
