"""The filter keys of robomimic's MH layout, for the small files tests write: what methods and the service read."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any


def set_mh_masks(writer: Any, names: Sequence[str]) -> None:
    """A third of `names` each better, okay, worse (in order), the first half of each level operator 1 and the
    rest operator 2; the even demos familiar_known and the odd ones familiar_unknown."""
    third = len(names) // 3
    for j, level in enumerate(("better", "okay", "worse")):
        members = list(names[j * third:(j + 1) * third if j < 2 else len(names)])
        half = len(members) // 2
        writer.set_mask(level, members)
        writer.set_mask(f"{level}_operator_1", members[:half])
        writer.set_mask(f"{level}_operator_2", members[half:])
    writer.set_mask("familiar_known", list(names[0::2]))
    writer.set_mask("familiar_unknown", list(names[1::2]))
