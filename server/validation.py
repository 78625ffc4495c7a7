"""Checks on names people choose (datasets, tokens): they end up in file names, logs and the UI."""

from __future__ import annotations

import unicodedata

from server.errors import Unprocessable

MAX_NAME = 200


def check_name(value: str, what: str) -> str:
    """The name, stripped of surrounding spaces; Unprocessable naming the problem otherwise."""
    name = value.strip()
    if not name:
        raise Unprocessable(f"{what} must not be empty")
    if len(name) > MAX_NAME:
        raise Unprocessable(f"{what} is {len(name)} characters long; at most {MAX_NAME} are allowed")
    if "\x00" in name:
        raise Unprocessable(f"{what} must not contain a NUL character")
    for sep in ("/", "\\"):
        if sep in name:
            raise Unprocessable(f"{what} {name!r} must not contain {sep!r} (a path separator)")
    if name in (".", ".."):
        raise Unprocessable(f"{what} must not be {name!r}")
    if any(unicodedata.category(ch) == "Cc" for ch in name):
        raise Unprocessable(f"{what} {name!r} must not contain control characters")
    return name
