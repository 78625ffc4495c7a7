"""Style augmentation: restyled copies keep a demo's task-level behaviour and label, and teach a critic that
speed is not quality when the labelled people happen to say it is."""

from __future__ import annotations

import numpy as np
import pytest

from worker.l2d.config import L2DConfig
from worker.l2d.data import Demo
from worker.l2d.metrics import roc_auc_good_vs_rest
from worker.l2d.pipeline import L2D
from worker.l2d.restyle import resample, restyle, restyled_copies


def test_resample_keeps_the_ends_and_straight_lines():
    line = np.stack([np.arange(11.0), 2 * np.arange(11.0)], axis=1)
    out = resample(line, 21)
    assert out.shape == (21, 2)
    assert out[0] == pytest.approx(line[0]) and out[-1] == pytest.approx(line[-1])
    assert out[:, 1] == pytest.approx(2 * out[:, 0])
    assert np.diff(out[:, 0]) == pytest.approx(np.full(20, 0.5))


def _demo(name: str, length: int, label: str | None) -> Demo:
    t = np.linspace(0, 1, length)[:, None]
    quat = np.concatenate([np.cos(t), np.sin(t), np.zeros((length, 2))], axis=1)
    return Demo(name, {"pos": np.concatenate([t, t**2, 0 * t], axis=1), "robot0_eef_quat": quat},
                np.ones((length, 7)), label)


def test_a_restyled_copy_is_the_same_demo_at_another_speed_with_a_tremor_on_one_key():
    demo = _demo("demo_0", 100, "okay")
    unit = np.full(3, 1e-3)
    fast = restyle(demo, 2.0, 0.0, "pos", unit, 0.8, np.random.default_rng(0))
    assert fast.length == 50 and fast.label == "okay" and fast.name == "demo_0"
    assert fast.obs["pos"][[0, -1]] == pytest.approx(demo.obs["pos"][[0, -1]])
    assert np.linalg.norm(fast.obs["robot0_eef_quat"], axis=1) == pytest.approx(np.ones(50))
    slow_shaky = restyle(demo, 0.5, 1.0, "pos", unit, 0.8, np.random.default_rng(0))
    assert slow_shaky.length == 200
    plain = restyle(demo, 0.5, 0.0, "pos", unit, 0.8, np.random.default_rng(0))
    added = slow_shaky.obs["pos"] - plain.obs["pos"]
    assert 0 < np.abs(added).max() < 0.05
    assert slow_shaky.obs["robot0_eef_quat"] == pytest.approx(plain.obs["robot0_eef_quat"])


def test_copies_are_drawn_per_copy_and_reproducible():
    demos = [_demo(f"demo_{i}", 60 + 10 * i, "good") for i in range(3)]
    one = restyled_copies(demos, 2, "pos", (0.7, 1.4), (0.0, 1.5), 0.8, np.random.default_rng(5))
    two = restyled_copies(demos, 2, "pos", (0.7, 1.4), (0.0, 1.5), 0.8, np.random.default_rng(5))
    assert len(one) == 6 and [d.name for d in one] == [d.name for d in demos] * 2
    assert all(np.array_equal(a.obs["pos"], b.obs["pos"]) for a, b in zip(one, two))
    assert len({d.length for d in one}) > 1  # each copy its own speed
    assert restyled_copies(demos, 0, "pos", (0.7, 1.4), (0.0, 1.5), 0.8, np.random.default_rng(5)) == []
    with pytest.raises(ValueError, match="speed"):
        restyled_copies(demos, 1, "pos", (1.4, 0.7), (0.0, 1.5), 0.8, np.random.default_rng(5))


def _sweep(name: str, length: int, pauses: int, label: str | None, rng: np.random.Generator) -> Demo:
    """A hand sweeping across, `length` frames long; quality is in the pauses (frozen stretches), not the speed."""
    progress = np.linspace(0, 1, length)
    for _ in range(pauses):  # a hesitation: the hand stops for a fifth of the demo, then goes on
        start = int(rng.integers(length // 5, 3 * length // 5))
        progress = np.concatenate([progress[:start], np.full(length // 5, progress[start]), progress[start:]])
    progress = progress[np.linspace(0, len(progress) - 1, length).astype(int)]
    pos = np.stack([progress, 0.2 * np.sin(np.pi * progress), 0 * progress], axis=1)
    return Demo(name, {"pos": pos + rng.normal(0, 1e-4, pos.shape)}, np.zeros((length, 2)), label)


def test_restyled_copies_stop_the_labelled_peoples_speed_standing_in_for_quality():
    """Known: the good person is fast, the bad one slow, and only the bad one pauses. Unseen: a slow good person
    and a fast bad one. Without copies the critic may rank by speed; with them, speed no longer separates the
    labelled levels, and the pauses rank the unseen ones."""
    rng = np.random.default_rng(7)
    known = ([_sweep(f"good_{i}", 40, 0, "good", rng) for i in range(6)]
             + [_sweep(f"bad_{i}", 100, 2, "bad", rng) for i in range(6)])
    unseen = ([_sweep(f"new_good_{i}", 100, 0, None, rng) for i in range(6)]
              + [_sweep(f"new_bad_{i}", 40, 2, None, rng) for i in range(6)])
    truth = {d.name: "good" if "good" in d.name else "bad" for d in unseen}
    base = L2DConfig(obs_keys=("pos",), tremor_key="pos", tremor_pairs=0.0, segment_length=16,
                     contrastive_steps=20, critic_steps=100, learning_rate=2e-3, num_segments=1000, hidden_size=16,
                     ensemble_size=1, device="cpu", position_encoding=False, style_speed=(0.4, 2.5),
                     style_tremor=(0.0, 0.0), task_cues=False, propagation=0.0,  # the critic's own ranking
                     train_encoder_with_critic=True)  # 20 contrastive steps shape no encoder to freeze
    plain = roc_auc_good_vs_rest(L2D(base).fit(known).score(unseen), truth)
    restyled = roc_auc_good_vs_rest(L2D(base.replace(style_copies=4)).fit(known).score(unseen), truth)
    assert restyled > plain + 0.2, (plain, restyled)
    assert restyled > 0.75, (plain, restyled)
