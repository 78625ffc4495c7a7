"""Comparison methods for L2D, each a `RankingMethod`, looked up by name for benchmarks and the CLI."""

from __future__ import annotations

from worker.baselines.simple import ActionVarianceRanker, EpisodeLengthRanker, NaiveRanker, OracleRanker
from worker.baselines.smoothness import SMOOTHNESS_METHODS, JerkRanker, PsdRanker, SparcRanker

SIMPLE_METHODS: dict[str, type] = {
    cls.name: cls for cls in (NaiveRanker, EpisodeLengthRanker, ActionVarianceRanker, OracleRanker)
}

__all__ = ["SIMPLE_METHODS", "SMOOTHNESS_METHODS", "ActionVarianceRanker", "EpisodeLengthRanker", "JerkRanker",
           "NaiveRanker", "OracleRanker", "PsdRanker", "SparcRanker"]
