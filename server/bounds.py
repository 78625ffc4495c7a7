"""Bounds on every integer a client sends (in a path, a query or a JSON body), defined once for all routes.

Python's int has no limit, but the database's integers do, and an out-of-range value that reaches a query is a
500, not a 4xx: SQLite binds at most a signed 64-bit value (a larger int raises OverflowError), and PostgreSQL
compares ids as INTEGER (SQLAlchemy's psycopg dialect casts every bound id to `::INTEGER`, so 2**31 already fails
with "integer out of range") and OFFSET / LIMIT as BIGINT. Every id column is INTEGER (migrations 0001, 0002), so
ids stop at 2**31 - 1; OFFSET at 2**63 - 1, what both databases take. Validated here, a bad value is a 422 naming
the parameter, and the bounds show in the OpenAPI document as `minimum` / `maximum`.

The types carry plain `annotated_types` bounds, so the same one works as a path or query parameter (FastAPI) and as
a field of a request model (pydantic); add `Path(...)` / `Query(...)` / `Field(...)` next to it for a description.
"""

from __future__ import annotations

from typing import Annotated

from annotated_types import Interval

INT32_MAX = 2**31 - 1  # SQL INTEGER: every id column, demo lengths
INT64_MAX = 2**63 - 1  # SQL BIGINT, SQLite's INTEGER: OFFSET and LIMIT
MAX_PAGE = 1000  # items in one page of a list

Id = Annotated[int, Interval(ge=1, le=INT32_MAX)]
"""A row's id: dataset, job, export, recording, token; ids start at 1."""

Count = Annotated[int, Interval(ge=1, le=INT32_MAX)]
"""How many rows to take (`top_k`): no table holds more rows than it has ids."""

Index = Annotated[int, Interval(ge=0, le=INT32_MAX)]
"""A 0-based position in a demo (a time step); demo lengths are INTEGER."""

Offset = Annotated[int, Interval(ge=0, le=INT64_MAX)]
"""How many items of a list to skip."""

Limit = Annotated[int, Interval(ge=1, le=MAX_PAGE)]
"""How many items one page holds."""
