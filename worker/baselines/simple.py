"""The simple comparison methods of the paper: random selection, an oracle, and two one-number heuristics.

They bracket L2D from below (naive uniform sampling; episode length and action variance, which an
unsupervised filter such as ILEED would lean on) and from above (the oracle that knows every true label).
Each follows `RankingMethod`: higher score is better.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence

import numpy as np

from worker.l2d.data import LABELS, RANK, Demo, DemoScore, ProgressFn, WholeDemoScores


def _check_demos(demos: Sequence[Demo], *, allow_empty: bool) -> None:
    """Light validation, so a wrong argument fails here rather than deep inside a benchmark."""
    if isinstance(demos, (str, bytes)) or not isinstance(demos, Sequence):
        raise TypeError(f"expected a sequence of Demo, got {type(demos).__name__}")
    if not demos and not allow_empty:
        raise ValueError("no demos given")
    for demo in demos:
        if not isinstance(demo, Demo):
            raise TypeError(f"expected Demo objects, got {type(demo).__name__}")


def _uniform(seed: int, name: str) -> float:
    """A uniform [0, 1) number fixed by (seed, demo name): reproducible and independent of demo order.

    crc32 rather than hash(), which Python salts per process for strings.
    """
    return float(np.random.default_rng([seed, zlib.crc32(name.encode())]).random())


class _NoTraining(WholeDemoScores):
    """Methods that learn nothing from labels: fit only checks its input and reports completion."""

    name: str
    obs_keys: tuple[str, ...] = ()  # they read lengths, actions or labels: no observation needs loading

    def fit(self, labeled: Sequence[Demo], *, progress: ProgressFn | None = None) -> None:
        _check_demos(labeled, allow_empty=False)
        if progress is not None:
            progress(1.0, f"{self.name}: nothing to train")


class _Seeded(_NoTraining):
    """Methods with a random draw, fixed by a seed."""

    def __init__(self, seed: int = 0) -> None:
        if seed < 0:
            raise ValueError(f"seed must be non-negative, got {seed}")
        self.seed = seed


class NaiveRanker(_Seeded):
    """Uniform random scores: the paper's naive baseline, selection by chance."""

    name = "naive"

    def score(self, demos: Sequence[Demo]) -> list[DemoScore]:
        _check_demos(demos, allow_empty=True)
        return [DemoScore(d.name, _uniform(self.seed, d.name)) for d in demos]


class EpisodeLengthRanker(_NoTraining):
    """Shorter is better: skilled operators tend to finish the task in fewer steps."""

    name = "length"

    def score(self, demos: Sequence[Demo]) -> list[DemoScore]:
        _check_demos(demos, allow_empty=True)
        return [DemoScore(d.name, -float(d.length)) for d in demos]


class ActionVarianceRanker(_NoTraining):
    """ILEED's premise that experts act more steadily: score = -(sum over action dims of variance over time).

    The same number as `demo_statistics(...)["action_variance"]`, computed from the actions alone.
    """

    name = "action_variance"

    def score(self, demos: Sequence[Demo]) -> list[DemoScore]:
        _check_demos(demos, allow_empty=True)
        return [
            DemoScore(d.name, -float(np.asarray(d.actions, dtype=float).var(axis=0).sum())) for d in demos
        ]


class OracleRanker(_Seeded):
    """The ideal filter, reading each demo's true label: every good above every okay above every bad.

    Within a label, order is random but fixed by (seed, demo name), as for `NaiveRanker`.
    """

    name = "oracle"

    def score(self, demos: Sequence[Demo]) -> list[DemoScore]:
        _check_demos(demos, allow_empty=True)
        unlabeled = [d.name for d in demos if d.label not in LABELS]
        if unlabeled:
            raise ValueError(f"the oracle needs a true label (one of {', '.join(LABELS)}) for: "
                             f"{', '.join(unlabeled)}")
        # Tier (2 good, 1 okay, 0 bad) plus a tie-break in [0, 1): tiers never overlap.
        return [
            DemoScore(d.name, (len(LABELS) - 1 - RANK[d.label]) + _uniform(self.seed, d.name), label=d.label)
            for d in demos
        ]
