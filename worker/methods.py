"""Every ranking method by the name the CLI and the benchmarks use, built from one config."""

from __future__ import annotations

from worker.baselines.neural import ContrastiveRanker, PreferenceRanker
from worker.baselines.simple import ActionVarianceRanker, EpisodeLengthRanker, NaiveRanker, OracleRanker
from worker.l2d.config import L2DConfig
from worker.l2d.data import RankingMethod
from worker.l2d.pipeline import L2D

METHODS = ("l2d", "preference", "contrastive", "length", "action_variance", "naive", "oracle")
# Methods whose trained state can be saved with `fit --out` and used later by `rank --model`.
SAVABLE = {"l2d": L2D, "preference": PreferenceRanker}


def make_method(name: str, config: L2DConfig | None = None) -> RankingMethod:
    config = config or L2DConfig()
    if name == "l2d":
        return L2D(config)
    if name == "preference":
        return PreferenceRanker(config)
    if name == "contrastive":
        return ContrastiveRanker(config)
    if name == "length":
        return EpisodeLengthRanker()
    if name == "action_variance":
        return ActionVarianceRanker()
    if name == "naive":
        return NaiveRanker(config.seed)
    if name == "oracle":
        return OracleRanker(config.seed)
    raise ValueError(f"unknown method {name!r}; choose one of: {', '.join(METHODS)}")
