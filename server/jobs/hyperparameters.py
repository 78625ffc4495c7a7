"""Hyperparameters of a job request, checked before anything is stored.

Every name must be a field of L2DConfig; every value is checked by L2DConfig's own rules (its type, its range in
worker/l2d/config.LIMITS, the rules between fields), so a bad request is a 422 that names each bad value now,
not a failure minutes later inside a worker.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from server.errors import Unprocessable
from worker.l2d.config import ConfigError, L2DConfig, check_field


def build_config(hyperparameters: dict[str, Any], base: L2DConfig | None = None) -> L2DConfig:
    """L2DConfig with the given fields replaced; Unprocessable naming every unknown name or bad value."""
    fields = {f.name for f in dataclasses.fields(L2DConfig)}
    unknown = sorted(set(hyperparameters) - fields)
    if unknown:
        raise Unprocessable(
            f"unknown hyperparameters: {', '.join(unknown)}; L2DConfig has: {', '.join(sorted(fields))}"
        )
    values: dict[str, Any] = {}
    problems: list[str] = []
    for name, raw in hyperparameters.items():  # each field alone first, so the 422 names every bad one
        try:
            values[name] = check_field(name, raw)
        except ConfigError as exc:
            problems.append(str(exc))
    if problems:
        raise Unprocessable("bad hyperparameters: " + "; ".join(problems))
    try:
        return (base or L2DConfig()).replace(**values)
    except ConfigError as exc:  # a rule between fields
        raise Unprocessable(f"bad hyperparameters: {exc}") from None
