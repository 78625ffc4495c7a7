"""Tests for worker.l2d.metrics against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from worker.l2d.data import DemoScore, Ranking
from worker.l2d.metrics import (
    composition,
    precision_at_k,
    roc_auc_good_vs_rest,
    summary,
    wasserstein_distances,
)

LABELS = {"d1": "good", "d2": "okay", "d3": "bad", "d4": "good", "d5": "bad", "d6": "bad"}


def scores(values: dict[str, float]) -> list[DemoScore]:
    return [DemoScore(name, value) for name, value in values.items()]


# composition


def test_composition_counts_each_label_and_keeps_absent_ones_at_zero() -> None:
    assert composition(["d1", "d3", "d5", "d4"], LABELS) == {"good": 2, "okay": 0, "bad": 2}
    assert composition([], LABELS) == {"good": 0, "okay": 0, "bad": 0}


def test_composition_names_a_demo_without_label() -> None:
    with pytest.raises(ValueError, match="d99"):
        composition(["d1", "d99"], LABELS)


def test_composition_rejects_unknown_label_and_duplicates() -> None:
    with pytest.raises(ValueError, match="better"):
        composition(["x"], {"x": "better"})
    with pytest.raises(ValueError, match="d1"):
        composition(["d1", "d1"], LABELS)


# precision@k


def test_precision_at_k_on_names() -> None:
    ranked = ["d1", "d2", "d4", "d3", "d5", "d6"]  # good okay good bad bad bad
    assert precision_at_k(ranked, LABELS, 1) == 1.0
    assert precision_at_k(ranked, LABELS, 2) == 0.5
    assert precision_at_k(ranked, LABELS, 3) == pytest.approx(2 / 3)
    assert precision_at_k(ranked, LABELS, 4, positive="bad") == 0.25


def test_precision_at_k_reads_a_ranking_best_first_and_caps_k() -> None:
    ranking = Ranking.from_scores("m", scores({"d3": 0.1, "d1": 0.9, "d2": 0.5}))
    assert precision_at_k(ranking, LABELS, 1) == 1.0
    # k beyond the ranking: all three demos are used, one of them good.
    assert precision_at_k(ranking, LABELS, 10) == pytest.approx(1 / 3)


def test_precision_at_k_rejects_bad_k() -> None:
    with pytest.raises(ValueError):
        precision_at_k(["d1"], LABELS, 0)


# ROC-AUC


def test_roc_auc_perfect_and_reversed() -> None:
    ordered = {"d1": 6, "d4": 5, "d2": 4, "d3": 3, "d5": 2, "d6": 1}
    assert roc_auc_good_vs_rest(scores(ordered), LABELS) == 1.0
    reversed_ = {name: -value for name, value in ordered.items()}
    assert roc_auc_good_vs_rest(scores(reversed_), LABELS) == 0.0


def test_roc_auc_mixed_case_by_hand() -> None:
    # good: 3, 1; rest: 2, 0, 1.  Pairs good > rest: (3>2, 3>0, 3>1, 1<2, 1>0, 1=1 half) = 4.5 / 6.
    values = {"d1": 3, "d4": 1, "d2": 2, "d3": 0, "d5": 1}
    assert roc_auc_good_vs_rest(scores(values), LABELS) == pytest.approx(4.5 / 6)


def test_roc_auc_needs_both_classes() -> None:
    with pytest.raises(ValueError, match="at least one good"):
        roc_auc_good_vs_rest(scores({"d1": 1.0, "d4": 2.0}), LABELS)


# Wasserstein


def test_wasserstein_identical_distributions_are_zero() -> None:
    same = [0.1, 0.5, 2.0]
    result = wasserstein_distances({"good": same, "okay": same, "bad": same})
    assert result == {"good/okay": 0.0, "good/bad": 0.0, "okay/bad": 0.0, "total": 0.0}


def test_wasserstein_shifted_distributions_by_hand() -> None:
    good, okay, bad = [0.0, 1.0], [1.0, 2.0], [4.0, 5.0]
    # Same-shape, same-size sets: the 1-D Wasserstein distance is the shift, divided by the pooled std.
    std = np.std(np.array(good + okay + bad))
    result = wasserstein_distances({"good": good, "okay": okay, "bad": bad})
    assert result["good/okay"] == pytest.approx(1 / std)
    assert result["good/bad"] == pytest.approx(4 / std)
    assert result["okay/bad"] == pytest.approx(3 / std)
    assert result["total"] == pytest.approx(8 / std)


def test_wasserstein_unequal_sizes_by_hand() -> None:
    # Point mass at 0 against {1, 3}: the distance is the mean |x - 0| = 2, in pooled-std units.
    std = np.std(np.array([0.0, 1.0, 3.0]))
    result = wasserstein_distances({"good": [0.0], "bad": [1.0, 3.0]})
    assert result["good/bad"] == pytest.approx(2 / std)


def test_wasserstein_is_scale_invariant() -> None:
    rng = np.random.default_rng(0)
    groups = {"good": rng.normal(2, 1, 20), "okay": rng.normal(1, 2, 15), "bad": rng.normal(0, 1, 25)}
    base = wasserstein_distances(groups)
    scaled = wasserstein_distances({label: 10 * v + 3 for label, v in groups.items()})
    assert base["total"] > 0
    for key in base:
        assert scaled[key] == pytest.approx(base[key])


def test_wasserstein_total_is_sum_of_pairs() -> None:
    rng = np.random.default_rng(1)
    groups = {label: rng.normal(i, 1, 10) for i, label in enumerate(("good", "okay", "bad"))}
    result = wasserstein_distances(groups)
    assert result["total"] == pytest.approx(result["good/okay"] + result["good/bad"] + result["okay/bad"])


def test_wasserstein_missing_label_gives_nan_pairs_and_partial_total() -> None:
    result = wasserstein_distances({"good": [0.0, 1.0], "bad": [2.0, 3.0], "okay": []})
    assert math.isnan(result["good/okay"]) and math.isnan(result["okay/bad"])
    std = np.std([0.0, 1.0, 2.0, 3.0])
    assert result["good/bad"] == pytest.approx(2 / std)
    assert result["total"] == pytest.approx(result["good/bad"])


def test_wasserstein_constant_scores_are_zero() -> None:
    result = wasserstein_distances({"good": [4.0, 4.0], "okay": [4.0], "bad": [4.0]})
    assert result == {"good/okay": 0.0, "good/bad": 0.0, "okay/bad": 0.0, "total": 0.0}


def test_wasserstein_rejects_unknown_label() -> None:
    with pytest.raises(ValueError, match="better"):
        wasserstein_distances({"better": [1.0]})


# summary


def test_summary_bundles_selection_precision_and_auc() -> None:
    values = {"d1": 6, "d2": 5, "d4": 4, "d3": 3, "d5": 2, "d6": 1}
    ranking = Ranking.from_scores("m", scores(values), top_k=2)
    row = summary(ranking, LABELS, k=3)
    assert row["method"] == "m"
    assert row["composition"] == {"good": 1, "okay": 1, "bad": 0}  # the ranking's own selection of 2
    assert row["precision_at_k"] == pytest.approx(2 / 3)
    # good 6, 4 vs rest 5, 3, 2, 1: 7 of 8 pairs.
    assert row["roc_auc"] == pytest.approx(7 / 8)


def test_summary_uses_top_k_without_selection_and_nan_auc_for_one_class() -> None:
    ranking = Ranking("m", scores({"d3": 2.0, "d5": 1.0, "d6": 0.0}))
    row = summary(ranking, LABELS, k=2)
    assert row["composition"] == {"good": 0, "okay": 0, "bad": 2}
    assert row["precision_at_k"] == 0.0
    assert math.isnan(row["roc_auc"])
