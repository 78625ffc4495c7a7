"""Tokens: created with a random value shown once, stored as a hash, looked up by hash."""

from __future__ import annotations

import hashlib
import secrets
from dataclasses import dataclass

from sqlalchemy import String, func, select
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from server.db import Database
from server.errors import Conflict, NotFound, Unprocessable
from server.models import Role, Token
from server.validation import check_name

TOKEN_PREFIX = "dsc_"
FIRST_ADMIN = "admin"
_NAME_TYPE = Token.__table__.c.name.type
assert isinstance(_NAME_TYPE, String) and _NAME_TYPE.length is not None  # a VARCHAR(n), so the check has a bound
MAX_TOKEN_NAME = _NAME_TYPE.length  # 100: PostgreSQL refuses longer (a 500); labels record it


@dataclass(frozen=True)
class Principal:
    """Who is calling: the token's name is the labeler recorded with each label."""

    name: str
    role: Role
    token_id: int | None

    @property
    def is_admin(self) -> bool:
        return self.role == Role.admin


ANONYMOUS = Principal(name="anonymous", role=Role.admin, token_id=None)


def hash_token(value: str) -> str:
    return hashlib.sha256(value.encode("utf-8")).hexdigest()


def create_token(session: Session, name: str, role: Role) -> tuple[Token, str]:
    """A new token row and its value (the only time the value exists outside the caller)."""
    name = check_name(name, "token name")
    if len(name) > MAX_TOKEN_NAME:
        raise Unprocessable(f"token name is {len(name)} characters long; at most {MAX_TOKEN_NAME} are allowed")
    if session.scalar(select(Token.id).where(Token.name == name)) is not None:
        raise Conflict(f"a token named {name!r} already exists; choose another name or delete that token")
    value = TOKEN_PREFIX + secrets.token_urlsafe(32)
    token = Token(name=name, role=Role(role), token_hash=hash_token(value), prefix=value[: len(TOKEN_PREFIX) + 6])
    try:
        with session.begin_nested():  # a savepoint: the caller's transaction survives a lost race
            session.add(token)
    except IntegrityError:  # the same name created concurrently
        raise Conflict(f"a token named {name!r} already exists; choose another name or delete that token") from None
    return token, value


def list_tokens(session: Session) -> list[Token]:
    return list(session.scalars(select(Token).order_by(Token.id)))


def delete_token(session: Session, token_id: int) -> None:
    token = session.get(Token, token_id)
    if token is None:
        raise NotFound(f"no token with id {token_id}")
    session.delete(token)
    session.flush()


def authenticate(session: Session, value: str) -> Principal | None:
    if not value.startswith(TOKEN_PREFIX):
        return None
    token = session.scalars(select(Token).where(Token.token_hash == hash_token(value))).one_or_none()
    if token is None:
        return None
    return Principal(name=token.name, role=token.role, token_id=token.id)


def ensure_first_admin(database: Database) -> str | None:
    """On a database without tokens, create the admin token and return its value; else None."""
    try:
        with database.transaction() as session:
            if session.scalar(select(func.count()).select_from(Token)):
                return None
            _, value = create_token(session, FIRST_ADMIN, Role.admin)
            return value
    except Conflict:  # another server process created it first
        return None
