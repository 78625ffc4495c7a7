"""BC-RNN on a tiny Lift file, and its rollouts in robosuite: the plumbing of the policy check, not its success."""

from __future__ import annotations

import math
import shutil

import h5py
import numpy as np
import pytest
import torch

from tests.renderable_file import write_renderable_file
from worker.demofile import add_masks
from worker.l2d.data import load_demos
from worker.policy import BCRNNConfig, BCRNNPolicy, evaluate_policy, read_env_args, train_from_file, train_policy
from worker.policy.gmm_head import GMMHead
from worker.policy.rollout import rollout_horizon, wilson_interval
from worker.policy.sequences import flat_obs

# Small enough to train in a second on one core; the rest of robomimic's values as they are.
TINY = BCRNNConfig(rnn_hidden_dim=16, rnn_num_layers=1, rnn_horizon=4, gmm_num_modes=2, batch_size=16,
                   epochs=4, steps_per_epoch=25, learning_rate=3e-3, device="cpu")


@pytest.fixture(scope="module")
def tiny_file(tmp_path_factory):
    path = write_renderable_file(tmp_path_factory.mktemp("policy") / "tiny.hdf5", lengths=(12, 9, 10, 11))
    add_masks(path, {"better": ["demo_0", "demo_2"]})
    return path


@pytest.fixture(scope="module")
def demos(tiny_file):
    return load_demos(tiny_file, obs_keys=TINY.obs_keys)


@pytest.fixture(scope="module")
def trained(demos):
    return train_policy(demos, TINY)


def test_defaults_are_robomimic_low_dim_bc_rnn():
    cfg = BCRNNConfig()
    assert (cfg.rnn_horizon, cfg.rnn_hidden_dim, cfg.rnn_num_layers, cfg.gmm_num_modes) == (10, 400, 2, 5)
    assert (cfg.gmm_min_std, cfg.learning_rate, cfg.batch_size, cfg.train_steps) == (1e-4, 1e-4, 100, 200_000)
    assert cfg.obs_keys == ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object")
    assert BCRNNConfig.from_json(cfg.to_json()) == cfg
    with pytest.raises(ValueError, match="unknown BC-RNN config fields: bogus"):
        BCRNNConfig.from_json({"bogus": 1})
    with pytest.raises(ValueError, match="rnn_horizon"):
        BCRNNConfig(rnn_horizon=0)


def test_gmm_head_log_likelihood_of_one_mode_is_the_gaussian_by_hand():
    min_std = 1e-4
    head = GMMHead(in_dim=3, action_dim=2, modes=1, min_std=min_std)
    mean, std = 0.3, 0.5
    with torch.no_grad():
        for layer in (head.means, head.stds, head.logits):
            layer.weight.zero_()
        head.means.bias.fill_(math.atanh(mean))  # tanh squashes the mean
        head.stds.bias.fill_(math.log(math.expm1(std - min_std)))  # softplus + min_std gives the std
        head.logits.bias.zero_()
    action = torch.tensor([0.1, 0.9])
    by_hand = sum(-0.5 * ((a - mean) / std) ** 2 - math.log(std) - 0.5 * math.log(2 * math.pi) for a in (0.1, 0.9))
    with torch.no_grad():
        log_prob = head(torch.randn(3)).log_prob(action)
    assert float(log_prob) == pytest.approx(by_hand, abs=1e-5)


def test_two_equal_modes_give_the_likelihood_of_one():
    head = GMMHead(in_dim=3, action_dim=2, modes=2, min_std=1e-4)
    with torch.no_grad():
        head.means.weight.zero_()
        head.stds.weight.zero_()
        head.means.bias.fill_(0.2)
        head.stds.bias.fill_(0.0)
    with torch.no_grad():
        params = head(torch.randn(3))
    one = torch.distributions.Normal(params.means[0], params.stds[0]).log_prob(torch.tensor([0.0, 0.5])).sum()
    assert float(params.log_prob(torch.tensor([0.0, 0.5]))) == pytest.approx(float(one), abs=1e-5)


def test_training_lowers_the_loss_on_a_fixed_batch(demos):
    policy = BCRNNPolicy.untrained(demos, TINY)
    before = policy.loss_on(demos)
    seen = []
    policy.fit(demos, progress=lambda fraction, message: seen.append((fraction, message)))
    after = policy.loss_on(demos)
    assert after < before - 1.0, (before, after)
    assert len(policy.history) == TINY.epochs and policy.history[-1] < policy.history[0]
    assert [f for f, _ in seen] == [(i + 1) / TINY.epochs for i in range(TINY.epochs)]
    assert seen[-1][1].startswith(f"BC-RNN epoch {TINY.epochs}/{TINY.epochs}: loss")


def test_same_seed_gives_the_same_policy_and_another_seed_another(demos, trained):
    again = train_policy(demos, TINY)
    other = train_policy(demos, TINY.replace(seed=2))
    for key, value in trained.network.state_dict().items():
        assert torch.equal(value, again.network.state_dict()[key]), key
    assert not all(torch.equal(v, other.network.state_dict()[k]) for k, v in trained.network.state_dict().items())


def test_a_selection_trains_the_same_policy_in_whatever_order_it_is_listed(tiny_file):
    # a ranking lists its top K best first, an export in the file's order: the same demos, the same policy
    config = TINY.replace(epochs=1, steps_per_epoch=5)
    ranked = train_from_file(tiny_file, demos=["demo_3", "demo_0", "demo_2"], config=config)
    in_order = train_from_file(tiny_file, demos=["demo_0", "demo_2", "demo_3", "demo_0"], config=config)
    for key, value in in_order.network.state_dict().items():
        assert torch.equal(value, ranked.network.state_dict()[key]), key
    with pytest.raises(ValueError, match="badly named demo group 'first'"):
        train_from_file(tiny_file, demos=["first"], config=config)


def _actions(policy, demo, seed=0):
    """The policy's actions along a demo's observations, the LSTM state carried (past an rnn_horizon reset)."""
    torch.manual_seed(seed)
    policy.reset()
    return np.stack([policy.act({k: v[t] for k, v in demo.obs.items()}) for t in range(demo.length)])


def test_save_and_load_give_identical_actions(trained, demos, tmp_path):
    loaded = BCRNNPolicy.load(trained.save(tmp_path / "policy"))
    expected = _actions(trained, demos[0])
    assert expected.shape == (demos[0].length, 7) and np.all(np.abs(expected) <= 1.0)
    np.testing.assert_array_equal(_actions(loaded, demos[0]), expected)
    assert loaded.config == trained.config and loaded.history == trained.history
    np.testing.assert_array_equal(loaded.normalizer.mean, trained.normalizer.mean)
    with pytest.raises(ValueError, match="no saved policy"):
        BCRNNPolicy.load(tmp_path)


def test_rollout_actions_are_drawn_at_low_noise_around_a_mode_mean(trained, demos):
    # robomimic's low_noise_eval: at rollout every mode's std is min_std, so an action lies at one mode's mean
    obs = {k: v[0] for k, v in demos[0].obs.items()}
    flat = trained.normalizer(flat_obs({k: v[None] for k, v in obs.items()}, TINY.obs_keys))
    with torch.no_grad():
        params, _ = trained.network(torch.as_tensor(flat, dtype=torch.float32)[None])
    means = params.means[0, 0].numpy()  # (modes, action_dim)
    for seed in range(5):
        torch.manual_seed(seed)
        trained.reset()
        action = trained.act(obs)
        assert np.min(np.max(np.abs(means - action), axis=1)) < 10 * TINY.gmm_min_std


def test_training_on_a_filter_key_normalises_with_its_demos(tiny_file):
    policy = train_from_file(tiny_file, filter_key="better", config=TINY.replace(epochs=1, steps_per_epoch=2))
    chosen = load_demos(tiny_file, demos=["demo_0", "demo_2"], obs_keys=TINY.obs_keys)
    frames = np.concatenate([flat_obs(d.obs, TINY.obs_keys) for d in chosen])
    np.testing.assert_allclose(policy.normalizer.mean, frames.mean(axis=0))
    by_name = train_from_file(tiny_file, demos=["demo_0", "demo_2"], config=TINY.replace(epochs=1, steps_per_epoch=2))
    np.testing.assert_array_equal(by_name.normalizer.mean, policy.normalizer.mean)


def test_bad_inputs_raise_value_errors_naming_the_problem(tiny_file, tmp_path):
    with pytest.raises(ValueError, match="unknown filter key 'nope'"):
        train_from_file(tiny_file, filter_key="nope", config=TINY)
    with pytest.raises(ValueError, match="robot0_joint_vel"):
        train_from_file(tiny_file, config=TINY.replace(obs_keys=("robot0_eef_pos", "robot0_joint_vel")))
    with pytest.raises(ValueError, match="empty"):
        train_from_file(tiny_file, demos=[], config=TINY)
    with pytest.raises(ValueError, match="unknown demo 'demo_99'"):
        train_from_file(tiny_file, demos=["demo_99"], config=TINY)
    bare = tmp_path / "no_env_args.hdf5"
    shutil.copy(tiny_file, bare)
    with h5py.File(bare, "r+") as f:
        del f["data"].attrs["env_args"]
    with pytest.raises(ValueError, match="no env_args"):
        read_env_args(bare)
    with pytest.raises(ValueError, match="not a robosuite environment"):
        evaluate_policy(tmp_path, {"env_name": "Lift", "type": 2}, episodes=1, horizon=3)
    with pytest.raises(ValueError, match="set no horizon"):
        rollout_horizon({"env_name": "Lift", "env_kwargs": {}}, None)
    assert rollout_horizon({"env_name": "Lift", "env_kwargs": {"horizon": 7}}, None) == 7


def test_wilson_interval_matches_its_closed_form():
    # 0 of n: the Wilson interval is [0, z^2 / (n + z^2)] (Wilson 1927; Brown, Cai & DasGupta 2001, eq. 4)
    z2 = 1.959963984540054**2
    low, high = wilson_interval(0, 10)
    assert low == pytest.approx(0.0, abs=1e-12) and high == pytest.approx(z2 / (10 + z2))
    low, high = wilson_interval(5, 10)
    assert low == pytest.approx(1 - high) and low < 0.5 < high
    with pytest.raises(ValueError, match="at least one episode"):
        wilson_interval(0, 0)


@pytest.mark.slow
def test_rollouts_in_two_processes_end_at_the_horizon_and_match_those_run_here(trained, tiny_file, tmp_path):
    directory = trained.save(tmp_path / "policy")
    env_args = read_env_args(tiny_file)
    seen = []
    two = evaluate_policy(directory, env_args, episodes=4, seed=5, horizon=6, workers=2, record=4,
                          progress=lambda fraction, message: seen.append(fraction))
    here = evaluate_policy(directory, env_args, episodes=4, seed=5, horizon=6, workers=0, record=4)  # no process
    again = evaluate_policy(directory, env_args, episodes=4, seed=5, horizon=6, workers=0, record=4)
    assert [e.length for e in two.episodes] == [6] * 4  # random-motion demos teach no lift: no early success
    assert all(isinstance(e.success, bool) for e in two.episodes) and two.success_rate == 0.0
    # the same scene and the same steps, state for state: whichever process ran an episode, and run after run
    # (robosuite draws Lift's cube size when it builds the env, which rollouts seed)
    for ran in (here, again):
        assert [(e.index, e.seed, e.success, e.length) for e in ran.episodes] == [
            (e.index, e.seed, e.success, e.length) for e in two.episodes]
        for mine, theirs in zip(ran.episodes, two.episodes):
            np.testing.assert_array_equal(mine.states, theirs.states)
    assert len({e.seed for e in two.episodes}) == 4
    assert seen[-1] == 1.0 and two.interval == wilson_interval(0, 4)
    assert two.to_json()["mean_length"] == 6.0
