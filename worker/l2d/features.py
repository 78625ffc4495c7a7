"""Per-demo feature arrays: chosen obs keys, z-normalised with training statistics, plus position t/T.

Section 4: identical states can mean different quality depending on when in the task they occur, so each
frame gets its normalised time p_t = t / T as one more channel.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from worker.l2d.config import L2DConfig
from worker.l2d.data import Demo


def _per_demo_scale(values: np.ndarray) -> np.ndarray:
    """`values` divided by their demo's median frame norm: the operator's own pace (or shake) taken out."""
    norms = np.linalg.norm(values, axis=1)
    return values / max(float(np.median(norms)), 1e-12) if norms.any() else values


def raw_features(demo: Demo, obs_keys: Sequence[str], use_actions: bool, use_velocities: bool = False,
                 use_accelerations: bool = False, per_demo_derivatives: bool = False) -> np.ndarray:
    """(T, D) float64: the chosen obs keys flattened per frame, optionally their per-frame changes, then actions.

    Velocities and accelerations (first and second differences, zero at the first frame) are there because the
    cues that separate quality across people -- tremble, hesitation, overshoot -- are millimetre-scale motions
    that vanish when absolute poses are z-normalised over a whole workspace, while absolute poses mostly carry a
    person's style. Accelerations see tremble apart from speed: a brisk smooth motion has little of them.

    With `per_demo_derivatives`, each demo's velocities are divided by their median frame norm, and its
    accelerations by theirs: what is left is how a demo's motion varies against its own pace and shake (a stop,
    a reversal, a burst), not how fast or how shaky its operator is overall, which is style.
    """
    gaps = demo.non_finite_keys(obs_keys)  # a NaN would make every score NaN, or fail deep in the cues
    if gaps:
        raise ValueError(f"{demo.name}: obs/{gaps[0]} holds non-finite values (a gap in the recording?); "
                         "leave the demo out or fill the gap")
    obs = np.concatenate([np.asarray(demo.obs[key], dtype=np.float64).reshape(demo.length, -1)
                          for key in obs_keys], axis=1)
    parts = [obs]
    velocities = np.diff(obs, axis=0, prepend=obs[:1])
    if use_velocities:
        parts.append(_per_demo_scale(velocities) if per_demo_derivatives else velocities)
    if use_accelerations:
        accelerations = np.diff(velocities, axis=0, prepend=velocities[:1])
        parts.append(_per_demo_scale(accelerations) if per_demo_derivatives else accelerations)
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
    use_velocities: bool = False
    use_accelerations: bool = False
    per_demo_derivatives: bool = False

    @classmethod
    def of(cls, config: L2DConfig) -> FeatureSpec:
        """The feature spec an L2DConfig asks for."""
        return cls(tuple(config.obs_keys), config.use_actions, config.position_encoding, config.use_velocities,
                   config.use_accelerations, config.derivative_scale == "per_demo")

    def raw(self, demo: Demo) -> np.ndarray:
        return raw_features(demo, self.obs_keys, self.use_actions, self.use_velocities, self.use_accelerations,
                            self.per_demo_derivatives)

    def build(self, demo: Demo, normalizer: Normalizer) -> np.ndarray:
        """(T, D[+1]) float32 features of one demo, ready for segmenting."""
        features = normalizer(self.raw(demo))
        if self.position_encoding:
            features = np.concatenate([features, position_encoding(demo.length)], axis=1)
        return features.astype(np.float32)

    def width(self, normalizer: Normalizer) -> int:
        return len(normalizer.mean) + int(self.position_encoding)
