"""L2D end to end on a small generated dataset: trained on three operators, it must separate the good demos of
three operators it has never seen from the rest; a model saved and loaded must score the same, and the same
seed must give the same ranking. Labels shuffled or reversed must not produce the same separation, which shows
the result comes from the labels and not from the data alone (nor from a built-in prior such as the task cues,
which are label-free until the labels weigh them)."""

from __future__ import annotations

import numpy as np
import pytest

from worker.demofile import DemoFile
from worker.l2d.config import L2DConfig
from worker.l2d.data import Ranking, labels_from_masks, load_demos
from worker.l2d.metrics import roc_auc_good_vs_rest
from worker.l2d.pipeline import L2D

pytestmark = pytest.mark.slow
# One model on torch's own threads: the ensemble has tests of its own (test_l2d_ensemble.py). Batches of 32
# segments keep a fit near 10 s on one thread (batches of 128 took twice as long and separated no better here).
SMALL = L2DConfig(contrastive_steps=100, critic_steps=150, num_segments=4000, batch_size=32, seed=0, device="cpu",
                  ensemble_size=1, cpu_threads=None)
# 18 unseen demos of three people, 6 good: real labels reach 1.0 (seed 0, measured with a one-off script on
# this fixture's file, as with batches of 64 and 128); for shuffled and reversed labels see their test.
BOUND = 0.75


@pytest.fixture(scope="module")
def split(lift_file):
    with DemoFile(lift_file) as f:
        labels = labels_from_masks(f.masks)
    known = load_demos(lift_file, filter_key="unseen_known", labels=labels)  # operators _1
    unknown = load_demos(lift_file, filter_key="unseen_unknown")  # operators _2
    truth = {d.name: labels[d.name] for d in unknown}
    return known, unknown, truth


@pytest.fixture(scope="module")
def trained(split):
    known, _, _ = split
    return L2D(SMALL).fit(known)


def test_l2d_separates_good_from_the_rest_on_demos_it_has_not_seen(trained, split):
    _, unknown, truth = split
    scores = trained.score(unknown)
    assert roc_auc_good_vs_rest(scores, truth) >= BOUND
    assert all(0.0 <= s.fraction_good <= 1.0 and s.label in {"good", "okay", "bad"} for s in scores)


def test_shuffled_or_reversed_labels_do_not_separate(split):
    """Scores are pooled over each person's demos (propagation), so with three unseen people one shuffle's
    ROC-AUC is mostly where the good person happens to land: near 1, 0.5 or 0. A ranking drawn from the data
    and not the labels (a built-in prior) lands the same under every shuffle; one that follows the labels
    does not, so over three shuffles the mean stays below the bound. Measured with a one-off script on this
    fixture's file, seed 0: 0.778, 0.500 and 0.028 (mean 0.435); reversed 0.056 (with batches of 128: mean
    0.509, reversed 0.083)."""
    known, unknown, truth = split

    def auc_with(labels) -> float:
        relabeled = [type(d)(d.name, d.obs, d.actions, str(label)) for d, label in zip(known, labels)]
        return roc_auc_good_vs_rest(L2D(SMALL).fit(relabeled).score(unknown), truth)

    rng = np.random.default_rng(5)
    shuffled = [auc_with(rng.permutation([d.label for d in known])) for _ in range(3)]
    assert np.mean(shuffled) < BOUND, shuffled
    reverse = {"good": "bad", "bad": "good", "okay": "okay"}
    assert auc_with([reverse[d.label] for d in known]) < BOUND


def test_same_seed_gives_the_same_ranking(split):
    known, unknown, _ = split
    quick = SMALL.replace(contrastive_steps=20, critic_steps=20)  # any budget: the same seed must repeat itself
    first, second = (Ranking.from_scores("l2d", L2D(quick).fit(known).score(unknown)) for _ in range(2))
    assert [s.demo for s in first.scores] == [s.demo for s in second.scores]
    np.testing.assert_array_equal([s.tiebreak for s in first.scores], [s.tiebreak for s in second.scores])


def test_a_saved_model_scores_exactly_like_the_trained_one(trained, split, tmp_path):
    _, unknown, _ = split
    trained.save(tmp_path / "model")
    loaded = L2D.load(tmp_path / "model")
    assert loaded.config == trained.config
    for a, b in zip(trained.score(unknown), loaded.score(unknown)):
        assert (a.demo, a.score, a.fraction_good, a.label, a.tiebreak) == (b.demo, b.score, b.fraction_good,
                                                                          b.label, b.tiebreak)


def test_progress_reaches_one_and_timelines_cover_each_demo(split):
    known, unknown, _ = split
    seen = []
    model = L2D(SMALL.replace(contrastive_steps=20, critic_steps=20)).fit(
        known, progress=lambda fraction, message: seen.append(fraction))
    assert seen == sorted(seen) and seen[-1] == 1.0
    line = model.timelines(unknown[:1])[0]
    assert line.starts[0] == 0 and line.ends[-1] == unknown[0].length
    assert len(line.critic) == len(line.labels) == len(line.starts)
