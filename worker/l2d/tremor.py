"""Synthetic tremor: preference pairs for the critic that contrast steadiness and nothing else.

Not in the paper. With one operator per quality level, as in robomimic's MH files, every labelled pair contrasts
two people's styles as well as their quality, and a critic can rank by style: on generated Lift it put an
unseen novice who moves slowly, like the known okay operator, level with the unseen expert. A copy of a labelled
demo with a hand tremor added to one position channel differs from it in steadiness alone, so "the clean
segment beats its trembling copy" teaches a cue that is quality in every style. It is D-REX's idea (Brown et
al., CoRL 2019: rollouts with more injected noise rank lower) applied to recorded demos.

The tremor is an AR(1) process (temporally correlated, as a shaking hand is) whose second differences are
`scale` times the labelled demos' own per-axis frame-to-frame acceleration, with `scale` drawn per demo, so it
is sized by the data whatever its units and rate.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from worker.l2d.data import Demo


def ar1_noise(length: int, width: int, correlation: float, rng: np.random.Generator) -> np.ndarray:
    """(length, width) stationary AR(1) noise with unit variance and lag-one correlation `correlation`."""
    if not 0.0 <= correlation < 1.0:
        raise ValueError("the tremor correlation must be in [0, 1)")
    innovations = rng.normal(size=(length, width))
    noise = np.empty((length, width))
    noise[0] = innovations[0]
    spread = np.sqrt(1.0 - correlation ** 2)
    for t in range(1, length):
        noise[t] = correlation * noise[t - 1] + spread * innovations[t]
    return noise


def second_difference_std(correlation: float) -> float:
    """The std of x[t] - 2 x[t-1] + x[t-2] for unit-variance AR(1) noise: sqrt(6 - 8 rho + 2 rho^2)."""
    return float(np.sqrt(6.0 - 8.0 * correlation + 2.0 * correlation ** 2))


def acceleration_rms(demos: Sequence[Demo], key: str) -> np.ndarray:
    """Per-axis RMS of the second differences of obs `key` over the frames of `demos`."""
    values = [np.asarray(d.obs[key], dtype=np.float64).reshape(d.length, -1) for d in demos]
    frames = np.concatenate([np.diff(v, n=2, axis=0) for v in values])
    if not len(frames):  # no demo has three frames: nothing to size a tremor by, so none is added
        return np.zeros(values[0].shape[1])
    return np.sqrt((frames ** 2).mean(axis=0))


def with_tremor(demos: Sequence[Demo], key: str, scale: tuple[float, float], correlation: float,
                rng: np.random.Generator) -> list[Demo]:
    """Copies of `demos` with AR(1) tremor added to obs `key`; every other array is shared, not copied."""
    low, high = scale
    if not 0.0 < low <= high:
        raise ValueError("the tremor scale range must be positive and ordered")
    unit = acceleration_rms(demos, key) / second_difference_std(correlation)
    trembling = []
    for demo in demos:
        values = np.asarray(demo.obs[key], dtype=np.float64)
        flat = values.reshape(demo.length, -1)
        noise = rng.uniform(low, high) * unit * ar1_noise(demo.length, flat.shape[1], correlation, rng)
        obs = {**demo.obs, key: (flat + noise).reshape(values.shape)}
        trembling.append(dataclasses.replace(demo, obs=obs))
    return trembling
