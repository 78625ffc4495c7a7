"""Trajectory segments: fixed-length windows cut from demos, sampled for training and laid out for scoring.

All demos' features live in one padded array, so a batch of segments is one fancy-indexing gather. A demo
shorter than a segment is padded by repeating its last frame (section 4 leaves this open; repeating keeps the
final state, which is what a finished demo looks like).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


class SegmentBank:
    """Features of a set of demos, cut into segments of `length` frames on demand."""

    def __init__(self, features: Sequence[np.ndarray], length: int):
        if length < 2:
            raise ValueError("segment length must be at least 2")
        self.length = length
        self.lengths = np.array([len(f) for f in features], dtype=np.int64)
        if (self.lengths < 1).any():
            raise ValueError("every demo needs at least one frame")
        padded = [np.concatenate([f, np.repeat(f[-1:], length, axis=0)]) for f in features]
        self.offsets = np.concatenate([[0], np.cumsum([len(p) for p in padded])[:-1]]).astype(np.int64)
        self.frames = np.concatenate(padded).astype(np.float32)

    def __len__(self) -> int:
        return len(self.lengths)

    @property
    def width(self) -> int:
        return self.frames.shape[1]

    def last_start(self, demos: np.ndarray) -> np.ndarray:
        """The latest start of a full segment per demo (0 for demos shorter than a segment)."""
        return np.maximum(self.lengths[demos] - self.length, 0)

    def cut(self, demos: np.ndarray, starts: np.ndarray, positions: np.ndarray | None = None) -> np.ndarray:
        """(B, L, D) segments starting at `starts` of `demos`.

        `positions` (B, L), if given, are fractional frame positions inside each segment (a time warp); frames
        are linearly interpolated between neighbours.
        """
        demos = np.asarray(demos, dtype=np.int64)
        starts = np.asarray(starts, dtype=np.int64)
        base = (self.offsets[demos] + starts)[:, None]
        if positions is None:
            return self.frames[base + np.arange(self.length)[None, :]]
        lower = np.floor(positions).astype(np.int64)
        upper = np.minimum(lower + 1, self.length - 1)
        weight = (positions - lower)[..., None].astype(np.float32)
        return (1 - weight) * self.frames[base + lower] + weight * self.frames[base + upper]

    def random_starts(self, demos: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Uniform starts over every full segment of each demo."""
        return rng.integers(0, self.last_start(demos) + 1)

    def initial_starts(self, demos: np.ndarray, window: int, rng: np.random.Generator) -> np.ndarray:
        """Starts inside the first `window` frames: S2's initial segments."""
        return np.minimum(rng.integers(0, window, size=len(demos)), self.last_start(demos))

    def final_starts(self, demos: np.ndarray, window: int, rng: np.random.Generator) -> np.ndarray:
        """Starts whose segment ends inside the last `window` frames: S2's final segments."""
        back = rng.integers(0, window, size=len(demos))
        return np.maximum(self.last_start(demos) - back, 0)

    def middle_starts(self, demos: np.ndarray, margin: int, rng: np.random.Generator) -> np.ndarray:
        """Starts away from both ends (beyond `margin` frames), for S2's negatives; any start if none is."""
        last = self.last_start(demos)
        low = np.minimum(margin, last)
        high = np.maximum(last - margin, low)
        return rng.integers(low, high + 1)


def scoring_starts(length: int, segment_length: int, factor: float) -> np.ndarray:
    """Evenly spaced starts of ceil(T / L1 * k) segments covering a demo (section 4's GMM and scoring).

    Evenly spaced rather than random, so a demo's score and its timeline are the same every time.
    """
    count = max(1, math.ceil(length / segment_length * factor))
    last = max(length - segment_length, 0)
    return np.unique(np.round(np.linspace(0, last, count)).astype(np.int64))
