"""Demo names and stored text, the small rules that reading, validation and writing all apply.

Kept apart so that none of those modules has to import another for them: how a demo group is named and sorted,
how a list of names is shortened in a message, how a stored string is decoded.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from typing import Any

import numpy as np

from worker.hdf5_guard import DemoFileError

_DEMO_PREFIX = "demo_"
# robomimic's demo_<int>, canonical (no sign, no leading zero, ASCII digits): two names never share a number.
_DEMO_NAME = re.compile(r"demo_(0|[1-9][0-9]*)")
MAX_DEMO_NAME = 64
"""Longest demo group name (the SQL column's width)."""
_MAX_DEMO_NUMBER = 2**63 - 1


def demo_sort_key(name: str) -> int:
    """Number of a demo group name ('demo_10' -> 10), so demo_2 sorts before demo_10."""
    match = _DEMO_NAME.fullmatch(name) if len(name) <= MAX_DEMO_NAME else None
    if match is None:
        shown = name if len(name) <= MAX_DEMO_NAME else f"{name[:MAX_DEMO_NAME]}... ({len(name)} characters)"
        raise DemoFileError(f"badly named demo group {shown!r}: expected demo_<integer>, the integer without "
                            f"leading zeros, at most {MAX_DEMO_NAME} characters")
    number = int(match.group(1))
    if number > _MAX_DEMO_NUMBER:
        raise DemoFileError(f"demo group {name!r}: its number is larger than {_MAX_DEMO_NUMBER}")
    return number



def _to_str(value: Any, where: str = "a stored string") -> str:
    """Decode a stored string, which h5py may hand back as str, bytes or numpy bytes."""
    if isinstance(value, (bytes, np.bytes_)):
        try:
            return bytes(value).decode("utf-8")
        except UnicodeDecodeError:
            raise DemoFileError(f"{where} is not valid UTF-8") from None
    return str(value)


def abbreviated(names: Sequence[str], limit: int = 10) -> str:
    """Demo names for an error message: the first `limit`, then how many in all ("a, b, ... (12 in all)"). The one
    spelling of such a list, for this module's errors and the server's (labels, exports, recordings)."""
    shown = ", ".join(names[:limit])
    return shown + (f", ... ({len(names)} in all)" if len(names) > limit else "")
