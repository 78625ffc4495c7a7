"""The label check (worker/l2d/agreement.py): K-fold cross-validation over labelled demos and the agreement
figures with their bootstrap intervals.

The fitted method here is a tiny learner that reads the labels it is fitted on (the shakiness of good demos),
so the cross-validation itself is what is tested: informative labels must give high agreement, shuffled ones
chance, and no held-out demo may be in its own fold's training part.
"""

from __future__ import annotations

import multiprocessing

import numpy as np
import pytest

from worker.l2d.agreement import agreement, cross_validate, cut_of, fold_splits
from worker.l2d.data import Demo, DemoScore, NotEnoughLabels

LEVELS = {"good": 0.2, "okay": 1.0, "bad": 2.0}  # how shaky each level's demos are


def _demos(per_level: int = 12, seed: int = 0) -> list[Demo]:
    rng = np.random.default_rng(seed)
    demos = []
    for label, shake in LEVELS.items():
        for i in range(per_level):
            steps = 40
            path = np.cumsum(rng.normal(scale=0.1 + shake * rng.uniform(0.8, 1.2), size=(steps, 3)), axis=0)
            demos.append(Demo(f"{label}_{i}", {"pos": path}, np.zeros((steps, 7)), label))
    return demos


def _shake(demo: Demo) -> float:
    return float(np.diff(demo.obs["pos"], axis=0).std())


class ShakeLearner:
    """Scores a demo by how close its shakiness is to that of the demos labelled good it was fitted on."""

    def __init__(self) -> None:
        self.seen: list[tuple[set[str], set[str]]] = []

    def __call__(self, train: list[Demo], test: list[Demo], progress) -> list[DemoScore]:  # type: ignore[no-untyped-def]
        self.seen.append(({d.name for d in train}, {d.name for d in test}))
        progress(1.0, "fitted")
        target = np.mean([_shake(d) for d in train if d.label == "good"])
        return [DemoScore(d.name, -abs(_shake(d) - target)) for d in test]


def _relabelled(demos: list[Demo], labels: list[str]) -> list[Demo]:
    return [Demo(d.name, d.obs, d.actions, label) for d, label in zip(demos, labels)]


def test_informative_labels_agree_and_no_held_out_demo_is_trained_on() -> None:
    demos = _demos()
    learner = ShakeLearner()
    steps: list[float] = []
    groups = cross_validate(demos, learner, folds=3, min_per_level=2, seed=0,
                            progress=lambda fraction, message: steps.append(fraction))
    assert len(groups) == 3 and steps[-1] == 1.0
    held_out = [name for scores, _ in groups for name in (s.demo for s in scores)]
    assert sorted(held_out) == sorted(d.name for d in demos)  # every demo held out exactly once
    for train, test in learner.seen:
        assert not train & test
    result = agreement(groups, cut_fraction=1 / 3, seed=0)
    assert result.demos == 36 and result.good == 12 and result.groups == 3 and result.k == [4, 4, 4]
    assert result.roc_auc is not None and result.precision_at_k is not None
    assert result.roc_auc.value > 0.9 and result.roc_auc.low > 0.75
    assert result.precision_at_k.value > 0.8
    assert result.roc_auc.low <= result.roc_auc.value <= result.roc_auc.high <= 1.0


def test_shuffled_labels_do_not_agree() -> None:
    demos = _demos()
    true = {d.name: d.label for d in demos}
    rng = np.random.default_rng(1)
    aucs, precisions = [], []
    for _ in range(5):
        shuffled = _relabelled(demos, list(rng.permutation([d.label for d in demos])))
        groups = cross_validate(shuffled, ShakeLearner(), folds=3, min_per_level=2, seed=0)
        # judged against the true labels: what the shuffled labels taught is no better than chance
        judged = [(scores, {s.demo: true[s.demo] for s in scores}) for scores, _ in groups]
        result = agreement(judged, cut_fraction=1 / 3, seed=0)
        assert result.roc_auc is not None and result.precision_at_k is not None
        aucs.append(result.roc_auc.value)
        precisions.append(result.precision_at_k.value)
    assert 0.2 < np.mean(aucs) < 0.75
    assert np.mean(precisions) < 0.6


def test_the_cut_scales_with_the_group() -> None:
    assert [cut_of(n, 0.25) for n in (1, 4, 10, 200)] == [1, 1, 2, 50]
    scores = [DemoScore(f"d{i}", float(-i)) for i in range(8)]  # d0 best
    labels = {f"d{i}": "good" if i in (0, 1, 5) else "bad" for i in range(8)}
    result = agreement([(scores, labels)], cut_fraction=0.25, seed=0, resamples=200)
    assert result.k == [2]
    assert result.precision_at_k is not None and result.precision_at_k.value == 1.0
    # good at ranks 1, 2 and 6 of 8: 12 of the 15 good-bad pairs are in order (5 + 5 + 2)
    assert result.roc_auc is not None and result.roc_auc.value == pytest.approx(12 / 15)


def test_labels_that_cannot_be_split_say_why() -> None:
    labels = {"a": "good", "b": "good", "c": "bad", "d": "bad", "e": "bad"}
    with pytest.raises(NotEnoughLabels, match="3 folds need at least 3 demos of every label used; the fewest are 2"):
        fold_splits(labels, 3, min_per_level=1, seed=0)
    with pytest.raises(NotEnoughLabels, match="a training part of 2 folds has too few labels"):
        fold_splits(labels, 2, min_per_level=2, seed=0)
    with pytest.raises(ValueError, match="at least 2 folds"):
        fold_splits(labels, 1, min_per_level=1, seed=0)


def test_no_good_demo_leaves_the_figures_out_and_says_why() -> None:
    scores = [DemoScore("a", 1.0), DemoScore("b", 0.0)]
    result = agreement([(scores, {"a": "bad", "b": "okay"})], cut_fraction=0.5, resamples=50)
    assert (result.roc_auc, result.precision_at_k, result.note) == (None, None, "no demo compared is labelled good")
    with pytest.raises(ValueError, match="no label for demos b"):
        agreement([(scores, {"a": "good"})], cut_fraction=0.5)


def test_the_roc_auc_counts_every_good_and_other_pair_with_ties_as_halves() -> None:
    rng = np.random.default_rng(3)
    groups = []
    for size in (40, 25):
        values = rng.integers(0, 6, size=size).astype(float)  # few distinct scores: many ties
        labels = {f"d{size}_{i}": rng.choice(["good", "okay", "bad"]) for i in range(size)}
        groups.append(([DemoScore(name, v) for name, v in zip(labels, values)], labels))
    expected, weights = [], []
    for scores, labels in groups:  # every (good, other) pair, counted one by one
        good = [s.score for s in scores if labels[s.demo] == "good"]
        rest = [s.score for s in scores if labels[s.demo] != "good"]
        expected.append(np.mean([1.0 if g > r else 0.5 if g == r else 0.0 for g in good for r in rest]))
        weights.append(len(scores))
    result = agreement(groups, cut_fraction=0.2, resamples=200)
    assert result.roc_auc is not None
    assert result.roc_auc.value == pytest.approx(np.average(expected, weights=weights), abs=1e-12)
    assert result.roc_auc.low <= result.roc_auc.value <= result.roc_auc.high


def test_folds_fitted_side_by_side_in_processes_are_the_folds_fitted_in_turn() -> None:
    """L2D itself (a tiny config without task cues, 12 demos, 2 folds), as a train job's label check fits it: the
    same groups either way."""
    from worker.l2d.config import L2DConfig
    from worker.methods import FitThenScore

    rng = np.random.default_rng(3)
    t = np.linspace(0, 1, 40)[:, None]
    demos = [Demo(f"demo_{i}", {"x": np.hstack([t, t ** 2, np.sin(3 * t)]) + shake * rng.normal(size=(40, 3))},
                  rng.normal(size=(40, 2)), label)
             for i, (label, shake) in enumerate([("good", 0.01), ("okay", 0.1), ("bad", 0.3)] * 4)]
    config = L2DConfig(obs_keys=("x",), tremor_key="x", segment_length=16, contrastive_steps=5, critic_steps=10,
                       num_segments=200, hidden_size=16, device="cpu", ensemble_size=1, task_cues=False)
    fit = FitThenScore("l2d", config)
    in_turn = cross_validate(demos, fit, folds=2, min_per_level=2, seed=0)
    steps: list[float] = []
    side_by_side = cross_validate(demos, fit, folds=2, min_per_level=2, seed=0, processes=2,
                                  progress=lambda fraction, message: steps.append(fraction))
    assert [[(s.demo, s.score) for s in scores] for scores, _ in side_by_side] == [
        [(s.demo, s.score) for s in scores] for scores, _ in in_turn]
    assert [labels for _, labels in side_by_side] == [labels for _, labels in in_turn]
    assert len({s.score for scores, _ in in_turn for s in scores}) > 3  # real scores, not a constant
    assert steps == sorted(steps) and steps[-1] == 1.0
    assert not multiprocessing.active_children()
