"""One page of a list: the paging parameters every list endpoint takes (`offset`/`limit` in, declared here once as
the `PageDep` dependency) and the shape it answers with (`Page`: the items, `total` out, the paging echoed)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Any, Generic, TypeVar

from fastapi import Depends
from pydantic import BaseModel, Field

from server.bounds import Limit, Offset

Item = TypeVar("Item")
Answer = TypeVar("Answer", bound=BaseModel)

DEFAULT_LIMIT = 100  # items in a page when the request names no limit


class Page(BaseModel, Generic[Item]):
    items: list[Item]
    total: int = Field(description="Items matching the filters, over all pages.")
    offset: int
    limit: int


@dataclass(frozen=True)
class PageQuery:
    """Which page of a list a request asks for."""

    offset: int = 0
    limit: int = DEFAULT_LIMIT

    def answer(self, model: type[Answer], items: list[Any], total: int, **fields: Any) -> Answer:
        """The page's response: `model` (a `Page`, or a model with the same fields and more, given in `fields`)
        holding these items, the total over all pages, and this request's offset and limit."""
        return model(items=items, total=total, offset=self.offset, limit=self.limit, **fields)


async def page_query(offset: Offset = 0, limit: Limit = DEFAULT_LIMIT) -> PageQuery:
    """The `offset` and `limit` query parameters, with their bounds (server/bounds.py), for every list route: a
    value out of bounds is a 422 naming `query.offset` or `query.limit`, as when each route declared them."""
    return PageQuery(offset=offset, limit=limit)


PageDep = Annotated[PageQuery, Depends(page_query)]
