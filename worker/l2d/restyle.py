"""Style augmentation: copies of the labelled demos made at another speed and with another hand's tremor.

Not in the paper. With one labelled operator per quality level, as in robomimic's MH files, every labelled
pair contrasts two people's styles as well as their quality, so a critic can learn "slow is bad" or "shaky is
bad" from three people and misrank a fourth. A copy of a labelled demo replayed faster or slower, or with a
tremor added to the hand, shows the same task-level behaviour (the same hesitations, corrections and regrasps)
in another style, so it keeps its label: the encoder and the critic then see every quality level in many styles,
and style stops telling the levels apart. Unlike the tremor pairs (worker/l2d/tremor.py), it asserts nothing
about which style is better, so it cannot overrule the labels; it only weakens a style's claim to be quality.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from worker.l2d.data import Demo
from worker.l2d.tremor import acceleration_rms, ar1_noise, second_difference_std


def resample(values: np.ndarray, length: int) -> np.ndarray:
    """`values` (T, ...) linearly interpolated onto `length` evenly spaced frames over the same span."""
    values = np.asarray(values, dtype=np.float64)
    flat = values.reshape(len(values), -1)
    where = np.linspace(0.0, len(values) - 1, length)
    lower = np.floor(where).astype(np.int64)
    upper = np.minimum(lower + 1, len(values) - 1)
    weight = (where - lower)[:, None]
    out = (1 - weight) * flat[lower] + weight * flat[upper]
    return out.reshape((length, *values.shape[1:]))


def restyle(demo: Demo, speed: float, tremor: float, tremor_key: str, tremor_unit: np.ndarray,
            correlation: float, rng: np.random.Generator) -> Demo:
    """`demo` done `speed` times as fast, with an AR(1) tremor of `tremor` units added to obs `tremor_key`."""
    length = max(2, round(demo.length / speed))
    obs = {}
    for key, values in demo.obs.items():
        moved = resample(values, length)
        if "quat" in key:  # interpolated unit quaternions, made unit again
            moved /= np.maximum(np.linalg.norm(moved, axis=-1, keepdims=True), 1e-12)
        obs[key] = moved
    if tremor > 0 and tremor_key in obs:
        flat = obs[tremor_key].reshape(length, -1)
        noise = tremor * tremor_unit * ar1_noise(length, flat.shape[1], correlation, rng)
        obs[tremor_key] = (flat + noise).reshape(obs[tremor_key].shape)
    return dataclasses.replace(demo, obs=obs, actions=resample(demo.actions, length))


def restyled_copies(demos: Sequence[Demo], copies: int, tremor_key: str, speed: tuple[float, float],
                    tremor: tuple[float, float], correlation: float, rng: np.random.Generator) -> list[Demo]:
    """`copies` restyled copies of each demo (labels kept): speed log-uniform in `speed`, tremor uniform in
    `tremor` times the demos' own frame-to-frame acceleration, one draw per copy."""
    if copies <= 0:
        return []
    low, high = speed
    if not 0.0 < low <= high:
        raise ValueError("the style speed range must be positive and ordered")
    unit = np.zeros(1)
    if tremor_key in demos[0].obs:
        unit = acceleration_rms(demos, tremor_key) / second_difference_std(correlation)
    out = []
    for _ in range(copies):
        for demo in demos:
            factor = float(np.exp(rng.uniform(np.log(low), np.log(high))))
            out.append(restyle(demo, factor, float(rng.uniform(*tremor)), tremor_key, unit, correlation, rng))
    return out
