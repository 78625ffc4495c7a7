"""Hyperparameters of a job request, checked against L2DConfig's fields before anything is stored.

The L2D library's config is a plain dataclass that trusts its caller; a value of the wrong type or out of range
would only fail minutes later inside a worker. Here every name must be a field of L2DConfig and every value
must fit the field's type (and the range it makes sense in), so a bad request is a 422 that says which one.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from typing import Any

from pydantic import TypeAdapter, ValidationError

from server.errors import Unprocessable
from worker.l2d.config import L2DConfig

# Fields that must be at least 1 (counts and sizes); every other int must be >= 0 (numpy refuses negative seeds).
_POSITIVE = {"num_segments", "segment_length", "initial_segment_length", "final_segment_length",
             "embedding_size", "hidden_size", "attention_heads", "critic_steps", "batch_size",
             "min_demos_per_level", "cpu_threads", "ensemble_size", "ensemble_processes", "neighbours"}
_STRICTLY_POSITIVE_FLOAT = {"learning_rate", "contrastive_learning_rate", "gmm_segments_factor"}
_CHOICES = {"scoring": ("mean_critic", "fraction_good", "rank_gmm"),
            "gmm_assignment": ("monotone", "most_probable"), "device": ("auto", "cpu", "cuda"),
            "derivative_scale": ("global", "per_demo")}
_UNIT_INTERVAL = {"label_noise": (0.0, 0.5), "time_warp": (0.0, 1.0), "tremor_correlation": (0.0, 0.99),
                  "propagation": (0.0, 0.999)}
# Upper bounds, so no value sizes an allocation or a loop beyond reason or overflows a seed (scikit-learn's GMM
# takes a random_state of at most 2**32 - 1); far above the defaults and the paper's 500k steps. Every int field
# is here (tests/security/test_integer_bounds.py checks that).
_AT_MOST: dict[str, int | float] = {
    "segment_length": 10_000, "initial_segment_length": 10_000, "final_segment_length": 10_000,
    "num_segments": 10_000_000, "embedding_size": 4096, "hidden_size": 4096, "attention_heads": 256,
    "contrastive_steps": 100_000_000, "critic_steps": 100_000_000, "batch_size": 65_536,
    "ensemble_size": 100, "ensemble_processes": 1024, "min_demos_per_level": 1_000_000, "seed": 2**32 - 1,
    "cpu_threads": 1024, "style_copies": 64, "neighbours": 1000,
    # floats that size something: tremor rows per critic batch (x batch_size), GMM components (x demo length)
    "tremor_pairs": 100.0, "gmm_segments_factor": 1000.0,
}


def _describe(hint: Any) -> str:
    """A type as a JSON client thinks of it."""
    names = {int: "an integer", float: "a number", bool: "true or false", str: "a string"}
    if hint in names:
        return names[hint]
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is tuple:
        return f"a list of {_describe(args[0]).removeprefix('a ').removeprefix('an ')}s"
    if args and type(None) in args:
        return " or ".join(_describe(a) for a in args if a is not type(None)) + " or null"
    return str(hint)


def _fields() -> dict[str, Any]:
    hints = typing.get_type_hints(L2DConfig)
    return {f.name: hints[f.name] for f in dataclasses.fields(L2DConfig)}


def _check_range(name: str, value: Any) -> str | None:
    if isinstance(value, bool) or value is None:
        return None
    if isinstance(value, int):
        if name in _POSITIVE and value < 1:
            return "must be at least 1"
        if name not in _POSITIVE and value < 0:
            return "must not be negative"
        if value > _AT_MOST.get(name, value):
            return f"must be at most {_AT_MOST[name]}"
    if isinstance(value, float):
        if not math.isfinite(value):
            return "must be a finite number"
        if name in _STRICTLY_POSITIVE_FLOAT and value <= 0:
            return "must be greater than 0"
        if name in _UNIT_INTERVAL:
            low, high = _UNIT_INTERVAL[name]
            if not low <= value <= high:
                return f"must be between {low:g} and {high:g}"
        elif value < 0:
            return "must not be negative"
        if value > _AT_MOST.get(name, value):
            return f"must be at most {_AT_MOST[name]:g}"
    if name in _CHOICES and value not in _CHOICES[name]:
        return f"must be one of {', '.join(map(repr, _CHOICES[name]))}"
    if name == "obs_keys" and not value:
        return "must name at least one observation key"
    if name == "tremor_scale" and not 0 < value[0] <= value[1]:
        return "must be two numbers, low and high, with 0 < low <= high"
    if name == "style_speed" and not 0.1 <= value[0] <= value[1] <= 10:  # a copy's length is T / speed
        return "must be two numbers, low and high, with 0.1 <= low <= high <= 10"
    if name == "style_tremor" and not 0 <= value[0] <= value[1] <= 100:
        return "must be two numbers, low and high, with 0 <= low <= high <= 100"
    return None


def build_config(hyperparameters: dict[str, Any], base: L2DConfig | None = None) -> L2DConfig:
    """L2DConfig with the given fields replaced; Unprocessable naming every unknown name or bad value."""
    fields = _fields()
    unknown = sorted(set(hyperparameters) - set(fields))
    if unknown:
        raise Unprocessable(
            f"unknown hyperparameters: {', '.join(unknown)}; L2DConfig has: {', '.join(sorted(fields))}"
        )
    values: dict[str, Any] = {}
    problems: list[str] = []
    for name, raw in hyperparameters.items():
        hint = fields[name]
        try:
            value = TypeAdapter(hint).validate_python(raw, strict=not isinstance(raw, list))
        except ValidationError as exc:
            problems.append(f"{name}: expected {_describe(hint)}, got {raw!r} ({exc.errors()[0]['msg']})")
            continue
        if isinstance(value, float) and isinstance(raw, int) and not isinstance(raw, bool):
            value = float(raw)
        problem = _check_range(name, value)
        if problem:
            problems.append(f"{name}: {problem}, got {raw!r}")
            continue
        values[name] = value
    if problems:
        raise Unprocessable("bad hyperparameters: " + "; ".join(problems))
    config = (base or L2DConfig()).replace(**values)
    if config.tremor_pairs > 0 and config.tremor_key not in config.obs_keys:
        raise Unprocessable(f"bad hyperparameters: tremor_key {config.tremor_key!r} must be one of obs_keys "
                            f"({', '.join(config.obs_keys)}) while tremor_pairs is above 0; add it or set "
                            "tremor_pairs to 0")
    if config.hidden_size % config.attention_heads:
        raise Unprocessable(f"bad hyperparameters: hidden_size ({config.hidden_size}) must be a multiple of "
                            f"attention_heads ({config.attention_heads})")
    return config
