"""bench/l2d_profile.py finds each stage of a real (tiny) fit in the profile."""

from __future__ import annotations

import cProfile
import pstats

from bench.l2d_profile import STAGES, stage_seconds
from tests.test_l2d_ensemble import CONFIG, DEMOS
from worker.l2d.pipeline import L2D


def test_every_stage_of_a_fit_is_found_and_the_stages_fit_inside_it():
    profiler = cProfile.Profile()
    profiler.enable()
    L2D(CONFIG.replace(ensemble_size=1)).fit(DEMOS)
    profiler.disable()
    stats = pstats.Stats(profiler)
    stages = stage_seconds(stats)
    assert set(stages) == set(STAGES)
    assert all(seconds > 0 for seconds in stages.values()), stages  # a renamed function would read 0
    total = stats.total_tt  # type: ignore[attr-defined]
    whole = stages["contrastive stage"] + stages["critic stage (with the embedding)"] + stages[
        "cue evidence (weights, chance check)"]
    assert whole <= total
    assert stages["critic's pool embedding"] <= stages["critic stage (with the embedding)"]
