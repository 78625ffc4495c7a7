"""One page of a list: the shape every list endpoint answers with (`offset`/`limit` in, `total` out)."""

from __future__ import annotations

from typing import Generic, TypeVar

from pydantic import BaseModel, Field

Item = TypeVar("Item")


class Page(BaseModel, Generic[Item]):
    items: list[Item]
    total: int = Field(description="Items matching the filters, over all pages.")
    offset: int
    limit: int
