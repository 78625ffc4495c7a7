"""L2D's parts against the paper's definitions, on small hand-made arrays."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

from worker.l2d.config import L2DConfig
from worker.l2d.contrastive import SegmentPool, TripletSampler
from worker.l2d.critic import QualityCritic, bradley_terry_loss
from worker.l2d.data import Demo, DemoScore, Ranking, labels_from_masks, labels_of
from worker.l2d.encoder import SegmentEncoder, bfloat16_is_fast
from worker.l2d.features import FeatureSpec, Normalizer, position_encoding
from worker.l2d.gmm import QualityGMM, map_components_by_mean
from worker.l2d.pipeline import NotEnoughLabels, check_labels
from worker.l2d.segments import SegmentBank, scoring_starts
from worker.l2d.timewarp import warp_positions


def ramp_demo(name: str, length: int, label: str | None = None, width: int = 3) -> Demo:
    """A demo whose every channel counts frames: frame t holds the value t, so cuts are easy to check."""
    frames = np.repeat(np.arange(length, dtype=np.float64)[:, None], width, axis=1)
    return Demo(name, {"x": frames}, np.zeros((length, 2)), label)


def bank_of(lengths, segment_length=8) -> SegmentBank:
    return SegmentBank([np.arange(n, dtype=np.float32)[:, None] for n in lengths], segment_length)


def test_position_encoding_is_t_over_T():
    np.testing.assert_allclose(position_encoding(4)[:, 0], [0.0, 0.25, 0.5, 0.75])


def test_features_are_normalised_with_training_statistics_and_get_one_more_channel():
    demos = [ramp_demo("demo_0", 10), ramp_demo("demo_1", 20)]
    spec = FeatureSpec(("x",), use_actions=False, position_encoding=True)
    normalizer = Normalizer.fit([spec.raw(d) for d in demos])
    features = [spec.build(d, normalizer) for d in demos]
    assert features[0].shape == (10, 4) and features[0].dtype == np.float32
    pooled = np.concatenate(features)[:, :3]
    np.testing.assert_allclose(pooled.mean(axis=0), 0.0, atol=1e-5)
    np.testing.assert_allclose(pooled.std(axis=0), 1.0, atol=1e-5)
    np.testing.assert_allclose(features[1][:, 3], np.arange(20) / 20)
    without = FeatureSpec(("x",), use_actions=True, position_encoding=False)
    assert without.build(demos[0], Normalizer.fit([without.raw(demos[0])])).shape == (10, 5)


def test_velocity_and_acceleration_channels_are_the_per_frame_changes_of_the_obs():
    demo = Demo("demo_0", {"x": np.array([[0.0], [1.0], [3.0], [6.0]])}, np.full((4, 2), 7.0), None)
    spec = FeatureSpec(("x",), use_actions=True, position_encoding=False, use_velocities=True)
    np.testing.assert_array_equal(spec.raw(demo), [[0, 0, 7, 7], [1, 1, 7, 7], [3, 2, 7, 7], [6, 3, 7, 7]])
    both = FeatureSpec.of(L2DConfig(obs_keys=("x",), tremor_key="x", use_velocities=True, use_accelerations=True))
    np.testing.assert_array_equal(both.raw(demo), [[0, 0, 0], [1, 1, 1], [3, 2, 1], [6, 3, 1]])


def test_a_demo_with_a_gap_is_refused_naming_the_demo_and_the_key():
    gap = ramp_demo("demo_7", 10)
    gap.obs["x"][4, 1] = np.nan
    spec = FeatureSpec(("x",), use_actions=False, position_encoding=True)
    with pytest.raises(ValueError, match=r"demo_7: obs/x holds non-finite values"):
        spec.raw(gap)
    normalizer = Normalizer.fit([spec.raw(ramp_demo("demo_0", 10))])
    gap.obs["x"][4, 1] = np.inf
    with pytest.raises(ValueError, match=r"demo_7: obs/x holds non-finite values"):  # scoring builds them too
        spec.build(gap, normalizer)


def test_per_demo_derivatives_take_out_an_operators_pace_but_keep_a_stop():
    """The same path at twice the speed has the same per-demo velocity channel; a pause still shows as a dip."""
    path = np.cumsum(np.random.default_rng(0).uniform(0.5, 1.5, (40, 2)), axis=0)
    slow, fast = Demo("slow", {"x": path}, np.zeros((40, 1))), Demo("fast", {"x": 2 * path}, np.zeros((40, 1)))
    spec = FeatureSpec.of(L2DConfig(obs_keys=("x",), tremor_key="x", derivative_scale="per_demo"))
    np.testing.assert_allclose(spec.raw(slow)[:, 2:], spec.raw(fast)[:, 2:])
    plain = FeatureSpec.of(L2DConfig(obs_keys=("x",), tremor_key="x"))
    np.testing.assert_allclose(plain.raw(fast)[:, 2:4], 2 * plain.raw(slow)[:, 2:4])
    paused = Demo("paused", {"x": np.concatenate([path[:20], np.repeat(path[19:20], 10, axis=0), path[20:]])},
                  np.zeros((50, 1)))
    speed = np.linalg.norm(spec.raw(paused)[:, 2:4], axis=1)
    assert speed[21:30].max() == 0 and np.median(speed) == pytest.approx(1.0)


def test_segments_cut_the_right_frames():
    bank = bank_of([20, 30])
    segments = bank.cut(np.array([0, 1]), np.array([3, 22]))
    assert segments.shape == (2, 8, 1)
    np.testing.assert_array_equal(segments[0, :, 0], np.arange(3, 11))
    np.testing.assert_array_equal(segments[1, :, 0], np.arange(22, 30))


def test_a_demo_shorter_than_a_segment_is_padded_with_its_last_frame():
    bank = bank_of([5])
    segment = bank.cut(np.array([0]), bank.random_starts(np.array([0]), np.random.default_rng(0)))
    np.testing.assert_array_equal(segment[0, :, 0], [0, 1, 2, 3, 4, 4, 4, 4])


def test_random_starts_cover_every_full_segment_and_never_run_past_the_end():
    bank = bank_of([12])
    starts = bank.random_starts(np.zeros(2000, dtype=np.int64), np.random.default_rng(0))
    assert set(starts.tolist()) == set(range(12 - 8 + 1))


def test_s2_windows_pick_initial_and_final_segments():
    bank = bank_of([100, 60])
    rng = np.random.default_rng(0)
    demos = np.array([0, 1] * 500)
    initial = bank.initial_starts(demos, 12, rng)
    assert initial.min() == 0 and initial.max() == 11
    final = bank.final_starts(demos, 6, rng)
    ends = final + 8
    lengths = bank.lengths[demos]
    assert np.all(ends <= lengths) and np.all(ends > lengths - 6)
    middle = bank.middle_starts(demos, 12, rng)
    assert np.all(middle >= 12) and np.all(middle + 8 <= lengths - 12 + 8)


def labeled_bank():
    labels = ["good"] * 3 + ["okay"] * 2 + ["bad"] * 3
    bank = bank_of([40 + 5 * i for i in range(len(labels))])
    return bank, labels


def test_s1_never_draws_the_negative_from_the_anchor_set_and_never_pairs_a_demo_with_itself():
    bank, labels = labeled_bank()
    sampler = TripletSampler(bank, labels, L2DConfig(segment_length=8), np.random.default_rng(1))
    triplets = sampler.s1(4000)
    anchor, positive, negative = triplets.anchor[0], triplets.positive[0], triplets.negative[0]
    label = np.asarray(labels)
    assert np.all(label[anchor] == label[positive])
    assert np.all(label[anchor] != label[negative])
    assert np.all(anchor != positive)
    assert set(label[anchor]) == {"good", "okay", "bad"}


def test_s2_pairs_initial_with_initial_and_final_with_final_across_demos():
    bank, labels = labeled_bank()
    config = L2DConfig(segment_length=8)
    sampler = TripletSampler(bank, labels, config, np.random.default_rng(2))
    t = sampler.s2(2000)
    (a, a_start), (p, p_start), (_, n_start) = t.anchor, t.positive, t.negative
    assert np.all(a != p)
    a_initial = a_start < config.initial_segment_length
    p_initial = p_start < config.initial_segment_length
    np.testing.assert_array_equal(a_initial, p_initial)
    # the final ones end in the last frames of their demos
    a_end = a_start[~a_initial] + 8
    assert np.all(a_end > bank.lengths[a[~a_initial]] - config.final_segment_length)
    # negatives come from elsewhere: away from both windows
    assert np.all(n_start >= config.initial_segment_length)


def test_triplets_need_two_quality_sets():
    bank = bank_of([40, 40, 40])
    with pytest.raises(ValueError, match="two quality sets"):
        TripletSampler(bank, ["good", "good", "good"], L2DConfig(), np.random.default_rng(0))


def test_segment_pool_keeps_the_paper_size_and_every_set():
    bank, labels = labeled_bank()
    pool = SegmentPool(bank, labels, 20000, np.random.default_rng(0))
    assert len(pool.demos) == 20000
    assert set(pool.by_label) == {"good", "okay", "bad"}
    demos, _ = pool.draw("okay", 100, np.random.default_rng(1))
    assert set(np.asarray(labels)[demos]) == {"okay"}


def test_time_warp_is_monotone_and_keeps_both_endpoints():
    positions = warp_positions(500, 48, 0.25, np.random.default_rng(0))
    assert positions.shape == (500, 48)
    assert np.all(np.diff(positions, axis=1) > 0)
    np.testing.assert_allclose(positions[:, 0], 0.0)
    np.testing.assert_allclose(positions[:, -1], 47.0)
    assert np.abs(positions - np.arange(48)).max() > 3  # it does warp


def test_warped_cut_interpolates_between_frames():
    bank = bank_of([20], segment_length=4)
    warped = bank.cut(np.array([0]), np.array([2]), np.array([[0.0, 0.5, 2.25, 3.0]]))
    np.testing.assert_allclose(warped[0, :, 0], [2.0, 2.5, 4.25, 5.0])


def test_encoder_and_critic_shapes():
    encoder = SegmentEncoder(input_size=7, hidden_size=16, embedding_size=12, heads=4)
    critic = QualityCritic(embedding_size=12)
    embeddings = encoder(torch.randn(5, 48, 7))
    assert embeddings.shape == (5, 12)
    assert critic(embeddings).shape == (5,)


BFLOAT16 = bfloat16_is_fast(torch.device("cpu"))


@pytest.mark.skipif(not BFLOAT16, reason="this CPU has no bfloat16 units (AMX or AVX512-BF16)")
def test_a_bfloat16_encoder_gives_float32_embeddings_near_float32s_and_float32_gradients():
    torch.manual_seed(0)
    exact = SegmentEncoder(input_size=7, hidden_size=16, embedding_size=12, heads=4)
    fast = SegmentEncoder(input_size=7, hidden_size=16, embedding_size=12, heads=4, precision="bfloat16")
    fast.load_state_dict(exact.state_dict())  # the weights stay float32: a saved model loads either way
    segments = torch.randn(32, 48, 7)
    near, far = exact(segments), fast(segments)
    assert far.dtype == torch.float32
    assert not torch.equal(near, far)  # it did run in bfloat16
    assert float((far - near).norm() / near.norm()) < 0.05
    fast(segments).pow(2).sum().backward()
    for name, weight in fast.named_parameters():
        assert weight.grad is not None and weight.grad.dtype == torch.float32, name
        assert torch.isfinite(weight.grad).all() and weight.grad.abs().sum() > 0, name
    with pytest.raises(ValueError, match="precision must be one of float32, bfloat16"):
        SegmentEncoder(input_size=7, precision="float16")


@pytest.mark.skipif(BFLOAT16, reason="this CPU has bfloat16 units: the test above runs instead")
def test_a_bfloat16_encoder_computes_in_float32_where_the_cpu_has_no_bfloat16():
    """oneDNN has no bfloat16 LSTM on such a CPU: a bfloat16 model (float32 weights) still scores, exactly as
    its float32 twin, instead of failing."""
    torch.manual_seed(0)
    exact = SegmentEncoder(input_size=7, hidden_size=16, embedding_size=12, heads=4)
    model = SegmentEncoder(input_size=7, hidden_size=16, embedding_size=12, heads=4, precision="bfloat16")
    model.load_state_dict(exact.state_dict())
    segments = torch.randn(32, 48, 7)
    assert torch.equal(model(segments), exact(segments))
    with pytest.raises(ValueError, match="precision must be one of float32, bfloat16"):
        SegmentEncoder(input_size=7, precision="float16")


def test_bradley_terry_loss_with_label_noise_matches_a_hand_computation():
    better, worse = torch.tensor([2.0, 0.0]), torch.tensor([1.0, 1.0])
    eps = 0.1

    def sig(x):
        return 1 / (1 + math.exp(-x))

    # margins 1 and -1: -(0.9 log s(m) + 0.1 log s(-m)), averaged
    expected = -0.5 * ((0.9 * math.log(sig(1)) + 0.1 * math.log(sig(-1)))
                       + (0.9 * math.log(sig(-1)) + 0.1 * math.log(sig(1))))
    assert float(bradley_terry_loss(better, worse, eps)) == pytest.approx(expected, rel=1e-6)
    # without noise it is the plain logistic loss
    assert float(bradley_terry_loss(better, worse, 0.0)) == pytest.approx(
        -0.5 * (math.log(sig(1)) + math.log(sig(-1))), rel=1e-6)


def test_gmm_components_map_to_labels_by_their_means():
    assert map_components_by_mean([0.1, 5.0, 2.0], ["good", "okay", "bad"]) == ["bad", "good", "okay"]
    assert map_components_by_mean([3.0, -1.0], ["okay", "bad"]) == ["okay", "bad"]
    rng = np.random.default_rng(0)
    gmm = QualityGMM.fit({"good": rng.normal(3, 0.3, 300), "okay": rng.normal(0, 0.3, 300),
                          "bad": rng.normal(-3, 0.3, 300)}, seed=0)
    assert gmm.assign(np.array([3.1, 0.1, -2.9])) == ["good", "okay", "bad"]
    restored = QualityGMM.from_arrays(gmm.to_arrays())
    values = np.linspace(-4, 4, 50)
    assert restored.assign(values) == gmm.assign(values)


def test_monotone_assignment_never_gives_a_higher_score_a_worse_label():
    # A wide okay component between two narrow ones: the most probable component is okay again far above the
    # good mean (and far below the bad one), which would call an outstanding segment okay.
    rng = np.random.default_rng(1)
    values = {"good": rng.normal(2, 0.1, 400), "okay": rng.normal(0, 1.0, 400), "bad": rng.normal(-2, 0.1, 400)}
    paper = QualityGMM.fit(values, seed=0)
    assert paper.assign(np.array([2.0, 3.5, -3.5])) == ["good", "okay", "okay"]
    gmm = QualityGMM.fit(values, seed=0, monotone=True)
    grid = np.linspace(-6, 6, 1201)
    rank = {"bad": 0, "okay": 1, "good": 2}
    labels = gmm.assign(grid)
    assert all(rank[a] <= rank[b] for a, b in itertools.pairwise(labels))
    assert gmm.assign(np.array([2.0, 3.5, -3.5, 0.0])) == ["good", "good", "bad", "okay"]
    # Between neighbouring means the boundaries are the GMM's own: where the most probable component changes.
    order, edges = gmm.boundaries()
    assert [gmm.component_labels[c] for c in order] == ["bad", "okay", "good"]
    for edge, (below, above) in zip(edges, (("bad", "okay"), ("okay", "good"))):
        assert paper.assign(np.array([edge - 1e-3, edge + 1e-3])) == [below, above]
    # Saved and loaded alike; a model saved before the option existed keeps the most probable component.
    assert QualityGMM.from_arrays(gmm.to_arrays()).assign(grid) == labels
    old = {k: v for k, v in gmm.to_arrays().items() if k != "monotone"}
    assert QualityGMM.from_arrays(old).assign(grid) == paper.assign(grid)


def test_demos_rank_by_mean_critic_score_or_by_the_share_of_good_segments():
    from worker.l2d.scoring import SegmentScores, fraction_good_scores, mean_critic_scores

    rng = np.random.default_rng(0)
    gmm = QualityGMM.fit({"good": rng.normal(3, 0.3, 300), "bad": rng.normal(-3, 0.3, 300)}, seed=0,
                         monotone=True)

    def line(name, critic):
        critic = np.asarray(critic, dtype=float)
        n = len(critic)
        return SegmentScores(name, np.arange(n), np.arange(n) + 4, critic, gmm.assign(critic))

    # a: one outstanding segment among poor ones; b: steadily fair; c: fair, and one segment just good.
    lines = [line("a", [5.0, -2.0, -2.0, -2.0]), line("b", [-0.2, -0.2, -0.2, -0.2]), line("c", [-0.2, -0.2, -0.2, 0.5])]
    by_mean = mean_critic_scores(lines, gmm)
    assert [s.score for s in by_mean] == pytest.approx([-0.25, -0.2, -0.025])
    assert [s.fraction_good for s in by_mean] == [0.25, 0.0, 0.25] and [s.label for s in by_mean] == ["bad"] * 3
    assert [s.mean_critic for s in by_mean] == [s.score for s in by_mean]
    assert Ranking.from_scores("l2d", by_mean).scores[0].demo == "c"
    by_share = fraction_good_scores(lines, gmm)
    assert [s.demo for s in Ranking.from_scores("l2d", by_share).scores] == ["c", "a", "b"]
    # equal means: the share of good segments decides
    tied = mean_critic_scores([line("e", [-1.0, -1.0, 2.0]), line("d", [2.0, 2.0, -4.0])], gmm)
    assert [s.demo for s in Ranking.from_scores("l2d", tied).scores] == ["d", "e"]


def test_scoring_covers_a_demo_with_ceil_T_over_L_times_k_segments():
    starts = scoring_starts(100, 48, 4.0)
    assert len(starts) == math.ceil(100 / 48 * 4) and starts[0] == 0 and starts[-1] == 52
    assert scoring_starts(10, 48, 4.0).tolist() == [0]


def test_labels_need_two_levels_with_enough_demos():
    demos = [Demo(f"demo_{i}", {}, np.zeros((1, 1)), label) for i, label in enumerate(["good"] * 3 + ["bad"])]
    with pytest.raises(NotEnoughLabels, match="at least 2 demos per labeled level; have 1 bad"):
        check_labels(labels_of(demos), 2)
    with pytest.raises(NotEnoughLabels, match="at least two quality levels"):
        check_labels(labels_of(demos[:3]), 2)
    assert check_labels(labels_of(demos + [Demo("demo_9", {}, np.zeros((1, 1)), "bad")]), 2) == {"good": 3, "bad": 2}


def test_mask_labels_accept_both_spellings_and_refuse_contradictions():
    assert labels_from_masks({"better": ["demo_1"], "worse": ["demo_2"], "okay": ["demo_3"]}) == {
        "demo_1": "good", "demo_2": "bad", "demo_3": "okay"}
    with pytest.raises(ValueError, match="demo_1 is in two quality filter keys"):
        labels_from_masks({"better": ["demo_1"], "bad": ["demo_1"]})


def test_ranking_breaks_score_ties_by_the_tiebreak_and_selects_top_k():
    scores = [DemoScore("demo_0", 0.5, tiebreak=0.1), DemoScore("demo_1", 0.5, tiebreak=0.9),
              DemoScore("demo_2", 0.9)]
    ranking = Ranking.from_scores("l2d", scores, top_k=2)
    assert [s.demo for s in ranking.scores] == ["demo_2", "demo_1", "demo_0"]
    assert ranking.selected == ["demo_2", "demo_1"]


DETERMINISM_SCRIPT = """
import numpy as np
from worker.l2d.config import L2DConfig
from worker.l2d.data import Demo
from worker.l2d.pipeline import L2D

rng = np.random.default_rng(0)
def demo(i, label, shake):
    t = np.linspace(0, 1, 60)[:, None]
    x = np.hstack([t, t ** 2, np.sin(3 * t)]) + shake * rng.normal(size=(60, 3))
    return Demo(f"demo_{i}", {"x": x}, rng.normal(size=(60, 2)), label)
known = [demo(i, label, s) for i, (label, s) in enumerate([("good", 0.01), ("okay", 0.1), ("bad", 0.3)] * 3)]
config = L2DConfig(obs_keys=("x",), tremor_key="x", tremor_pairs=0.5, segment_length=16, contrastive_steps=5,
                   critic_steps=10, num_segments=500, hidden_size=16, device="cpu", ensemble_size=1)
print([round(s.score, 10) for s in L2D(config).fit(known).score(known)])
"""


def test_same_seed_gives_the_same_model_in_another_process_whatever_the_hash_seed():
    import os
    import subprocess
    import sys

    outputs = set()
    for hash_seed in ("1", "2"):
        env = {**os.environ, "PYTHONHASHSEED": hash_seed}
        run = subprocess.run([sys.executable, "-c", DETERMINISM_SCRIPT], capture_output=True, text=True, env=env,
                             check=True)
        outputs.add(run.stdout.strip().splitlines()[-1])
    assert len(outputs) == 1, outputs


def test_a_model_saved_before_the_derivative_channels_loads_without_them(tmp_path):
    import json

    from worker.l2d.pipeline import L2D

    rng = np.random.default_rng(0)
    demos = [Demo(f"demo_{i}", {"x": rng.normal(size=(30, 2)) * (1 + (i % 2))}, np.zeros((30, 2)),
                  "good" if i % 2 else "bad") for i in range(6)]
    tiny = L2DConfig(obs_keys=("x",), tremor_key="x", use_velocities=False, use_accelerations=False,
                     contrastive_steps=2, critic_steps=2, num_segments=50, segment_length=8, device="cpu",
                     ensemble_size=1)
    model = L2D(tiny).fit(demos)
    model.save(tmp_path)
    meta = json.loads((tmp_path / "model.json").read_text())
    for key in ("use_velocities", "use_accelerations"):
        del meta["config"][key]
    (tmp_path / "model.json").write_text(json.dumps(meta))
    loaded = L2D.load(tmp_path)
    assert not loaded.config.use_velocities and not loaded.config.use_accelerations
    assert [s.score for s in loaded.score(demos)] == [s.score for s in model.score(demos)]


def test_the_critic_stage_freezes_the_encoder_unless_told_to_fine_tune_it():
    from worker.l2d.pipeline import L2D

    rng = np.random.default_rng(0)
    demos = [Demo(f"demo_{i}", {"x": rng.normal(size=(30, 2)) * (1 + (i % 2))}, np.zeros((30, 2)),
                  "good" if i % 2 else "bad") for i in range(6)]
    # tremor pairs on, so both the fine-tuned and the frozen path train with them too
    no_contrastive = L2DConfig(obs_keys=("x",), tremor_key="x", tremor_pairs=0.5, contrastive_steps=0,
                               critic_steps=5, num_segments=50, segment_length=8, device="cpu", ensemble_size=1)

    def encoder_moved(config: L2DConfig) -> bool:
        from worker.l2d.member import build_networks

        model = L2D(config).fit(demos)
        # the same seed: the weights fit() started from
        untouched, _ = build_networks(config, model.spec.width(model.normalizer), torch.device("cpu"))
        return any(not torch.equal(a, b) for a, b in zip(model.members[0].encoder.state_dict().values(),
                                                          untouched.state_dict().values()))

    assert not encoder_moved(no_contrastive)  # the default, as published: the critic trains on a frozen encoder
    assert encoder_moved(no_contrastive.replace(train_encoder_with_critic=True))
