"""Per-demo feature arrays: chosen obs keys, z-normalised with training statistics, plus position t/T.

Section 4: identical states can mean different quality depending on when in the task they occur, so each
frame gets its normalised time p_t = t / T as one more channel.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from worker.l2d.data import Demo


def raw_features(demo: Demo, obs_keys: Sequence[str], use_actions: bool) -> np.ndarray:
    """(T, D) float64: the chosen obs keys flattened per frame, optionally followed by the actions."""
    parts = [np.asarray(demo.obs[key], dtype=np.float64).reshape(demo.length, -1) for key in obs_keys]
    if use_actions:
        parts.append(np.asarray(demo.actions, dtype=np.float64).reshape(demo.length, -1))
    return np.concatenate(parts, axis=1)


def position_encoding(length: int) -> np.ndarray:
    """(T, 1): t / T for t = 0 .. T-1."""
    return (np.arange(length, dtype=np.float64) / length)[:, None]


@dataclass
class Normalizer:
    """Per-channel mean and std of the training demos' frames (std floored so constant channels stay finite)."""

    mean: np.ndarray
    std: np.ndarray

    @classmethod
    def fit(cls, arrays: Sequence[np.ndarray]) -> Normalizer:
        frames = np.concatenate(arrays, axis=0)
        return cls(frames.mean(axis=0), np.maximum(frames.std(axis=0), 1e-6))

    def __call__(self, array: np.ndarray) -> np.ndarray:
        return (array - self.mean) / self.std


@dataclass(frozen=True)
class FeatureSpec:
    obs_keys: tuple[str, ...]
    use_actions: bool
    position_encoding: bool

    def raw(self, demo: Demo) -> np.ndarray:
        return raw_features(demo, self.obs_keys, self.use_actions)

    def build(self, demo: Demo, normalizer: Normalizer) -> np.ndarray:
        """(T, D[+1]) float32 features of one demo, ready for segmenting."""
        features = normalizer(self.raw(demo))
        if self.position_encoding:
            features = np.concatenate([features, position_encoding(demo.length)], axis=1)
        return features.astype(np.float32)

    def width(self, normalizer: Normalizer) -> int:
        return len(normalizer.mean) + int(self.position_encoding)
