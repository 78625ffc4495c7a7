"""Every ranking method by the name the CLI and the benchmarks use, built from one config.

The method classes (and torch with them) are imported only when one is made: the CLI reads the names at
every start, and torch alone takes seconds to import.
"""

from __future__ import annotations

from worker.l2d.config import L2DConfig
from worker.l2d.data import RankingMethod

METHODS = ("l2d", "preference", "contrastive", "length", "action_variance", "naive", "oracle")
# Methods whose trained state can be saved with `fit --out` and used later by `rank --model`.
SAVABLE = ("l2d", "preference")


def savable_class(name: str):
    """The class that saves and loads models of method `name`."""
    if name == "l2d":
        from worker.l2d.pipeline import L2D

        return L2D
    if name == "preference":
        from worker.baselines.neural import PreferenceRanker

        return PreferenceRanker
    raise ValueError(f"method {name!r} keeps no saved model; these do: {', '.join(SAVABLE)}")


def make_method(name: str, config: L2DConfig | None = None) -> RankingMethod:
    config = config or L2DConfig()
    if name in SAVABLE:
        return savable_class(name)(config)
    if name == "contrastive":
        from worker.baselines.neural import ContrastiveRanker

        return ContrastiveRanker(config)
    from worker.baselines.simple import ActionVarianceRanker, EpisodeLengthRanker, NaiveRanker, OracleRanker

    if name == "length":
        return EpisodeLengthRanker()
    if name == "action_variance":
        return ActionVarianceRanker()
    if name == "naive":
        return NaiveRanker(config.seed)
    if name == "oracle":
        return OracleRanker(config.seed)
    raise ValueError(f"unknown method {name!r}; choose one of: {', '.join(METHODS)}")
