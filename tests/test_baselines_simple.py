"""Tests for the simple baselines in worker.baselines: each ranks tiny hand-made demos as its premise says."""

from __future__ import annotations

import numpy as np
import pytest

from worker.baselines import SIMPLE_METHODS
from worker.baselines.simple import ActionVarianceRanker, EpisodeLengthRanker, NaiveRanker, OracleRanker
from worker.l2d.data import Demo, Ranking


def demo(name: str, length: int = 10, label: str | None = None, actions: np.ndarray | None = None) -> Demo:
    actions = np.zeros((length, 7)) if actions is None else actions
    return Demo(name, {"robot0_eef_pos": np.zeros((len(actions), 3))}, actions, label)


DEMOS = [demo(f"demo_{i}") for i in range(8)]


def by_name(result) -> dict[str, float]:
    return {s.demo: s.score for s in result}


def test_registry_maps_names_to_classes() -> None:
    assert SIMPLE_METHODS == {
        "naive": NaiveRanker, "length": EpisodeLengthRanker,
        "action_variance": ActionVarianceRanker, "oracle": OracleRanker,
    }  # fmt: skip
    for name, cls in SIMPLE_METHODS.items():
        assert cls().name == name


@pytest.mark.parametrize("cls", list(SIMPLE_METHODS.values()))
def test_fit_validates_and_reports_progress(cls) -> None:
    calls: list[tuple[float, str]] = []
    cls().fit(DEMOS, progress=lambda f, msg: calls.append((f, msg)))
    assert [f for f, _ in calls] == [1.0]
    with pytest.raises(ValueError):
        cls().fit([])
    with pytest.raises(TypeError):
        cls().fit(["demo_0"])


def test_naive_is_deterministic_per_seed_and_differs_across_seeds() -> None:
    first = by_name(NaiveRanker(seed=3).score(DEMOS))
    assert by_name(NaiveRanker(seed=3).score(DEMOS)) == first
    assert by_name(NaiveRanker(seed=4).score(DEMOS)) != first
    assert all(0.0 <= v < 1.0 for v in first.values())
    assert len(set(first.values())) == len(DEMOS)


def test_naive_does_not_depend_on_input_order() -> None:
    ranker = NaiveRanker(seed=7)
    assert by_name(ranker.score(DEMOS[::-1])) == by_name(ranker.score(DEMOS))
    # A demo's score does not depend on which other demos are scored with it either.
    assert by_name(ranker.score(DEMOS[2:3])) == {"demo_2": by_name(ranker.score(DEMOS))["demo_2"]}


def test_length_ranks_short_demo_above_long() -> None:
    result = EpisodeLengthRanker().score([demo("long", 50), demo("short", 20)])
    assert by_name(result) == {"long": -50.0, "short": -20.0}
    assert Ranking.from_scores("length", result).scores[0].demo == "short"


def test_action_variance_ranks_smooth_demo_above_jittery() -> None:
    t = np.linspace(0, 1, 40)[:, None]
    smooth = np.repeat(0.1 * t, 7, axis=1)
    jittery = smooth + np.random.default_rng(0).normal(0, 0.5, smooth.shape)
    demos = [demo("jittery", actions=jittery), demo("smooth", actions=smooth)]
    result = by_name(ActionVarianceRanker().score(demos))
    assert result["smooth"] > result["jittery"]
    assert result["smooth"] == pytest.approx(-smooth.var(axis=0).sum())


def test_oracle_orders_good_above_okay_above_bad() -> None:
    labels = ["bad", "good", "okay"] * 4
    demos = [demo(f"demo_{i}", label=label) for i, label in enumerate(labels)]
    result = OracleRanker(seed=1).score(demos)
    assert {s.demo: s.label for s in result} == {d.name: d.label for d in demos}
    ordered = [s.label for s in Ranking.from_scores("oracle", result).scores]
    assert ordered == ["good"] * 4 + ["okay"] * 4 + ["bad"] * 4
    assert by_name(OracleRanker(seed=1).score(demos[::-1])) == by_name(result)


def test_oracle_raises_for_missing_label() -> None:
    with pytest.raises(ValueError, match="demo_x"):
        OracleRanker().score([demo("demo_ok", label="good"), demo("demo_x")])
