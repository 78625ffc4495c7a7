"""Blind labeling: what a labeler of a blind dataset is not told, so no label copies the file's answer.

A demo's source (`better_operator_2`) and its filter keys (`better`, `worse_operator_1`) say how good it is, so
a labeler who sees them labels the key, not the demo. On a dataset with `blind_labeling` (the default), the
server leaves them out of everything it sends a labeler (not only the page: the JSON too) and refuses the
filters and sorts that would tell them apart. Admins always see everything: they import labels from those keys
and switch the setting (`PUT /datasets/{id}/labeling-settings`).
"""

from __future__ import annotations

from server.auth.service import Principal
from server.errors import Forbidden
from server.models import Dataset


def is_blind(dataset: Dataset, principal: Principal) -> bool:
    """True when this caller must not learn the dataset's sources and filter keys."""
    return dataset.blind_labeling and not principal.is_admin


def refuse_revealing_query(dataset: Dataset, principal: Principal, *, source: str | None = None,
                           filter_key: str | None = None, sort: str | None = None) -> None:
    """Filtering or sorting by source or filter key would sort demos into the file's groups: 403 when blind."""
    if not is_blind(dataset, principal):
        return
    asked = [name for name, value in (("source", source), ("filter_key", filter_key)) if value is not None]
    if sort is not None and sort.lstrip("-") == "source":
        asked.append("sort=source")
    if asked:
        raise Forbidden(f"{', '.join(asked)}: dataset {dataset.id} is labeled blind, so labelers see no sources or "
                        "filter keys; an admin can switch blind labeling off in its labeling settings")


def origin_shown(origin: str, blind: bool) -> str:
    """A label's origin as a blind labeler may read it: `mask` without the key that would name the group."""
    return "mask" if blind and origin.startswith("mask:") else origin
