"""Label-free rivals of L2D: how smoothly a demo's end effector moves, from its positions alone.

Skilled operators reach in few, smooth strokes; hesitant or unsteady ones stop and start, correct, and jitter.
Three classic measures of that need no label at all, so they can order a dataset before anyone has labeled a
demo, and they show what L2D's few labels buy over motion quality alone:

- `sparc`: the spectral arc length of the speed profile (Balasubramanian, Melendez-Calderon, Roby-Brami and
  Burdet 2015, "On the analysis of movement smoothness", J NeuroEng Rehabil 12:112), which RINSE (2026) uses
  as a label-free demo-quality score;
- `jerk`: the mean magnitude of the position's third derivative (Flash and Hogan's minimum-jerk model: smooth
  movement minimises it);
- `psd`: the share of the velocity's power above `HIGH_FREQUENCY_HZ` (Welch's power spectral density).

Each is a `RankingMethod` whose fit only checks its input (any number of demos, labeled or not) and whose
score works without a fit; higher is better. The obs key and the control rate are constructor arguments with
robomimic's defaults; `file_control_rate` reads a file's own rate from its env_args.

A demo that never moves (peak speed at most `worker.motion.STILL_SPEED`) has no roughness to measure: it scores 0
under all three, the score of perfect smoothness (jerk and the high-frequency share are exactly 0 there; SPARC,
undefined for a zero spectrum, gets its upper bound). Finite, and order-free, but it ranks such a demo first:
these methods judge how a demo moves, not whether it does the task.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from worker.baselines.simple import _check_demos
from worker.l2d.data import Demo, DemoScore, ProgressFn, WholeDemoScores
from worker.motion import (
    CONTROL_RATE_HZ,
    HIGH_FREQUENCY_HZ,
    high_frequency_share,
    mean_jerk,
    sparc,
    speed_profile,
)

EEF_KEY = "robot0_eef_pos"  # robomimic's end-effector position, metres
MIN_FRAMES = 4  # a third difference needs four positions
MAX_CONTROL_RATE_HZ = 100_000.0  # a file's declared rate above this is not believed


def file_control_rate(env_args: Mapping[str, Any] | None, default: float = CONTROL_RATE_HZ) -> float:
    """The control rate a robomimic file declares (`env_args.env_kwargs.control_freq`), else `default`.

    The file is untrusted: anything but a finite number in (0, MAX_CONTROL_RATE_HZ] falls back to the default.
    """
    kwargs = env_args.get("env_kwargs") if isinstance(env_args, Mapping) else None
    rate = kwargs.get("control_freq") if isinstance(kwargs, Mapping) else None
    if isinstance(rate, bool) or not isinstance(rate, (int, float)):
        return default
    rate = float(rate)
    return rate if math.isfinite(rate) and 0 < rate <= MAX_CONTROL_RATE_HZ else default


class _Smoothness(WholeDemoScores):
    """What the three share: no training, positions read from one obs key, one number per demo."""

    name: str

    def __init__(self, eef_key: str = EEF_KEY, control_rate_hz: float = CONTROL_RATE_HZ) -> None:
        if not isinstance(eef_key, str) or not eef_key:
            raise ValueError(f"eef_key must name an obs key, got {eef_key!r}")
        if not (math.isfinite(control_rate_hz) and control_rate_hz > 0):
            raise ValueError(f"control_rate_hz must be a positive number, got {control_rate_hz!r}")
        self.eef_key = eef_key
        self.control_rate_hz = float(control_rate_hz)

    @property
    def obs_keys(self) -> tuple[str, ...]:
        """The observations a caller must load for `score`."""
        return (self.eef_key,)

    def fit(self, labeled: Sequence[Demo] = (), *, progress: ProgressFn | None = None) -> None:
        """Nothing to learn; checks that any demos given could be scored."""
        _check_demos(labeled, allow_empty=True)
        for demo in labeled:
            self._positions(demo)
        if progress is not None:
            progress(1.0, f"{self.name}: needs no labels, nothing to train")

    def score(self, demos: Sequence[Demo]) -> list[DemoScore]:
        _check_demos(demos, allow_empty=True)
        return [DemoScore(d.name, self.demo_score(self._positions(d))) for d in demos]

    def demo_score(self, positions: np.ndarray) -> float:
        """The score of one demo's (T, D) positions; higher is better."""
        raise NotImplementedError

    def _positions(self, demo: Demo) -> np.ndarray:
        if self.eef_key not in demo.obs:
            have = ", ".join(sorted(demo.obs)) or "none"
            raise ValueError(f"{demo.name}: {self.name} needs obs/{self.eef_key}, which it lacks (it has: {have})")
        positions = np.asarray(demo.obs[self.eef_key])
        if positions.dtype.kind not in "fiu" or positions.ndim not in (1, 2):
            raise ValueError(f"{demo.name}: obs/{self.eef_key} must be numbers of shape (T, D), got "
                             f"{positions.dtype} of shape {positions.shape}")
        positions = positions.astype(float).reshape(len(positions), -1)
        if len(positions) < MIN_FRAMES:
            raise ValueError(f"{demo.name}: too short for {self.name}: {len(positions)} frames, at least "
                             f"{MIN_FRAMES} needed")
        if not np.isfinite(positions).all():
            raise ValueError(f"{demo.name}: obs/{self.eef_key} holds non-finite values")
        return positions


class SparcRanker(_Smoothness):
    """SPARC of the end-effector speed (Balasubramanian et al. 2015; RINSE 2026's label-free quality score).

    A rival because it is the standard dimensionless smoothness measure: independent of a movement's
    amplitude and duration, it counts submovements, stops and tremor. Score = SPARC (closer to 0 is better).
    """

    name = "sparc"

    def demo_score(self, positions: np.ndarray) -> float:
        return sparc(speed_profile(positions, self.control_rate_hz), self.control_rate_hz)


class JerkRanker(_Smoothness):
    """Mean jerk of the end effector: smooth movement minimises it (Flash and Hogan 1985, minimum jerk).

    A rival because it is the oldest and simplest smoothness cost, in physical units (per second cubed), so it
    also rewards slow, gentle demos. Score = -mean jerk.
    """

    name = "jerk"

    def demo_score(self, positions: np.ndarray) -> float:
        return 0.0 - mean_jerk(positions, self.control_rate_hz)  # 0.0 -, not -: no -0.0


class PsdRanker(_Smoothness):
    """High-frequency power of the end-effector velocity (Welch PSD; the tremor literature's spectral measure).

    A rival because tremor and corrective jitter, the signs of an unsteady operator, sit above deliberate
    movement in frequency: score = -(share of the velocity's power above `cutoff_hz`, 3 Hz by default).
    """

    name = "psd"

    def __init__(self, eef_key: str = EEF_KEY, control_rate_hz: float = CONTROL_RATE_HZ,
                 cutoff_hz: float = HIGH_FREQUENCY_HZ) -> None:
        super().__init__(eef_key, control_rate_hz)
        if not 0 < cutoff_hz < self.control_rate_hz / 2:
            raise ValueError(f"cutoff_hz must lie between 0 and Nyquist ({self.control_rate_hz / 2:g} Hz), "
                             f"got {cutoff_hz!r}")
        self.cutoff_hz = float(cutoff_hz)

    def demo_score(self, positions: np.ndarray) -> float:
        velocity = np.diff(positions, axis=0) * self.control_rate_hz
        return 0.0 - high_frequency_share(velocity, self.control_rate_hz, self.cutoff_hz)


SMOOTHNESS_METHODS: dict[str, type[_Smoothness]] = {cls.name: cls for cls in (SparcRanker, JerkRanker, PsdRanker)}
