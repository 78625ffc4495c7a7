"""Synthetic tremor pairs: the noise they add, and what they teach the critic."""

from __future__ import annotations

import numpy as np
import pytest

from worker.l2d.config import ConfigError, L2DConfig
from worker.l2d.data import Demo
from worker.l2d.pipeline import L2D
from worker.l2d.tremor import acceleration_rms, ar1_noise, second_difference_std, with_tremor


def smooth_demo(name: str, length: int, label: str | None, rng: np.random.Generator, offset: float = 0.0) -> Demo:
    """A hand sweeping a smooth random path, and a second key that must not be touched."""
    t = np.linspace(0, 1, length)[:, None]
    phase = rng.uniform(0, 2 * np.pi, size=3)
    pos = np.sin(2 * np.pi * t + phase) * 0.1 + offset
    return Demo(name, {"pos": pos, "other": np.cos(3 * t)}, np.zeros((length, 2)), label)


def test_ar1_noise_has_unit_variance_and_the_asked_correlation():
    noise = ar1_noise(50_000, 2, 0.8, np.random.default_rng(0))
    assert noise.std(axis=0) == pytest.approx([1.0, 1.0], abs=0.05)
    lag_one = [np.corrcoef(noise[1:, i], noise[:-1, i])[0, 1] for i in range(2)]
    assert lag_one == pytest.approx([0.8, 0.8], abs=0.02)
    second = np.diff(noise, n=2, axis=0).std(axis=0)
    assert second == pytest.approx([second_difference_std(0.8)] * 2, rel=0.05)
    with pytest.raises(ValueError, match="correlation"):
        ar1_noise(10, 1, 1.0, np.random.default_rng(0))


def test_tremor_is_sized_by_the_demos_own_acceleration_and_touches_one_key():
    rng = np.random.default_rng(1)
    demos = [smooth_demo(f"demo_{i}", 4000, "good", rng) for i in range(4)]
    # a shaky demo makes the labelled acceleration, and with it the tremor, larger
    demos[0].obs["pos"] = demos[0].obs["pos"] + rng.normal(0, 1e-3, size=demos[0].obs["pos"].shape)
    unit = acceleration_rms(demos, "pos")
    trembling = with_tremor(demos, "pos", (0.5, 2.0), 0.8, np.random.default_rng(2))
    for clean, shaky in zip(demos, trembling):
        assert shaky.name == clean.name and shaky.label == clean.label
        assert shaky.obs["other"] is clean.obs["other"]  # only the tremor key changes
        added = shaky.obs["pos"] - clean.obs["pos"]
        ratio = np.diff(added, n=2, axis=0).std(axis=0) / unit
        assert np.all((ratio > 0.45) & (ratio < 2.2)), ratio  # scale drawn from [0.5, 2] of the data's own
        assert np.ptp(ratio) < 0.2  # one scale per demo, the same on every axis
    with pytest.raises(ValueError, match="scale"):
        with_tremor(demos, "pos", (2.0, 1.0), 0.8, np.random.default_rng(0))


def test_the_critic_learns_that_a_trembling_copy_is_worse():
    """Labels here follow a sideways offset, not steadiness: only the tremor pairs can teach the critic that
    tremor is worse, so with them it scores trembling copies of unseen demos below the clean ones."""
    rng = np.random.default_rng(3)
    labeled = [smooth_demo(f"demo_{i}", 80, label, rng, offset=off)
               for i, (label, off) in enumerate([("good", 0.3), ("okay", 0.0), ("bad", -0.3)] * 4)]
    unseen = [smooth_demo(f"new_{i}", 80, None, rng, offset=0.1 * (i % 3 - 1)) for i in range(9)]
    shaken = with_tremor(unseen, "pos", (1.0, 1.0), 0.8, np.random.default_rng(4))
    base = L2DConfig(obs_keys=("pos",), tremor_key="pos", tremor_pairs=0.5, segment_length=16, contrastive_steps=20,
                     critic_steps=150, learning_rate=1e-3, num_segments=2000, hidden_size=16, device="cpu",
                     ensemble_size=1, train_encoder_with_critic=True)  # the pairs reach the encoder: 20
    # contrastive steps on labels that follow the offset shape an encoder that carries no tremor to freeze

    def tremor_penalty(config: L2DConfig) -> float:
        model = L2D(config).fit(labeled)
        clean = np.array([s.mean_critic for s in model.score(unseen)])
        shaky = np.array([s.mean_critic for s in model.score(shaken)])
        return float(np.mean(clean - shaky) / (np.std(clean) + 1e-9))

    with_pairs, without = tremor_penalty(base), tremor_penalty(base.replace(tremor_pairs=0.0))
    assert with_pairs > 1.0 and with_pairs > without + 1.0, (with_pairs, without)


def test_tremor_on_a_key_the_model_does_not_learn_from_is_refused():
    rng = np.random.default_rng(0)
    demos = [smooth_demo(f"demo_{i}", 40, label, rng) for i, label in enumerate(["good", "bad"] * 2)]
    small = dict(obs_keys=("pos",), segment_length=8, contrastive_steps=1, critic_steps=1, device="cpu",
                 ensemble_size=1)
    with pytest.raises(ConfigError, match=r"tremor_key 'robot0_eef_pos' must be one of obs_keys \(pos\)"):
        L2DConfig(tremor_pairs=0.5, **small)  # the config refuses it, before any training
    L2D(L2DConfig(tremor_pairs=0.0, **small)).fit(demos)  # without tremor pairs it trains
