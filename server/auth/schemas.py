from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, ConfigDict, Field

from server.auth.service import MAX_TOKEN_NAME
from server.models import Role


class Me(BaseModel):
    name: str
    role: Role


class TokenCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    name: str = Field(max_length=MAX_TOKEN_NAME, description="Who uses it; recorded as the labeler of each label.")
    role: Role


class TokenOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    name: str
    role: Role
    prefix: str = Field(description="The token's first characters, to tell tokens apart.")
    created_at: datetime


class TokenCreated(TokenOut):
    token: str = Field(description="The bearer token. Shown only now: only its hash is stored.")
