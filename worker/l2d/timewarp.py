"""Location-sensitive time warping, the augmentation of S2 segments (appendix A).

A segment's clock is bent around one random location: frames before it play faster or slower than those after,
as when one operator rushes the start of a motion and another its end. The warp is monotone and keeps both
endpoints, so a segment still starts and ends where it did.
"""

from __future__ import annotations

import numpy as np


def warp_positions(batch: int, length: int, strength: float, rng: np.random.Generator) -> np.ndarray:
    """(batch, length) fractional frame positions: a piecewise-linear monotone map of [0, L-1] onto itself.

    The knot sits at a random location c inside the segment and moves to c + d, |d| <= strength * L, staying
    strictly inside, so both pieces keep a positive slope.
    """
    last = length - 1
    t = np.arange(length, dtype=np.float64)[None, :]
    knot = rng.uniform(0.2, 0.8, size=(batch, 1)) * last
    shift = rng.uniform(-strength, strength, size=(batch, 1)) * length
    moved = np.clip(knot + shift, 0.1 * last, 0.9 * last)
    before = t * (moved / knot)
    after = moved + (t - knot) * ((last - moved) / (last - knot))
    return np.where(t <= knot, before, after)
