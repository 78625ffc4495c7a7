"""Generated multi-operator datasets: robomimic layout, successes only, replayable, deterministic, and hard
enough (quality shows in the data, yet no single simple statistic gives the levels away)."""

from __future__ import annotations

import shutil

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from server.cli import app
from tests.conftest import SMALL_PER_OPERATOR as PER_OPERATOR
from worker.demo_statistics import file_statistics, separability
from worker.demofile import DemoFile, validate
from worker.sim.env import OBS_KEYS
from worker.sim.generate import generate
from worker.sim.operators import OPERATORS
from worker.sim.replay import replay_demos

pytestmark = pytest.mark.slow


def test_generated_file_is_robomimic_layout(lift_file):
    infos = validate(lift_file)
    assert len(infos) == PER_OPERATOR * len(OPERATORS)
    with DemoFile(lift_file) as f:
        assert f.env_args["env_name"] == "Lift" and f.env_args["type"] == 1
        arm = f.env_args["env_kwargs"]["controller_configs"]["body_parts"]["right"]
        assert arm["type"] == "OSC_POSE" and arm["input_type"] == "delta"
        assert f.total == sum(info.length for info in infos)
        for info in infos:
            assert set(info.obs) == set(OBS_KEYS)
            assert info.num_samples == info.length
            assert info.action.shape == (7,)
            assert info.has_states and info.has_rewards and info.has_dones and info.has_model_file
        actions = f.actions("demo_0")
        assert np.all(np.abs(actions) <= 1.0)
        assert f.obs("demo_0", "object").shape[1] == 10  # Lift's object-state: cube pos, quat, gripper-to-cube


def test_every_demo_succeeds_and_ends_done(lift_file):
    with DemoFile(lift_file) as f:
        for demo in f.demo_names:
            rewards, dones = f.rewards(demo), f.dones(demo)
            assert rewards[-1] == 1.0, f"{demo} did not end in success"
            assert dones[-1] == 1 and dones[:-1].sum() == 0


def test_replay_reproduces_a_demo_of_every_operator(lift_file):
    # one demo per operator, in one environment: every style of hand, not every repeat of it
    with DemoFile(lift_file) as f:
        demos = [f.masks[op.name][-1] for op in OPERATORS]
    reports = list(replay_demos(lift_file, demos))
    assert [r.demo for r in reports] == demos
    for demo, report in zip(demos, reports):
        assert report.reproduced, (demo, report.max_error)
        assert set(report.max_error) == set(OBS_KEYS)
        assert report.success_at_end


def test_discern_sim_replay_names_the_demo_whose_observations_do_not_match_its_states(lift_file, tmp_path):
    tampered = tmp_path / "tampered.hdf5"
    shutil.copy(lift_file, tampered)
    with h5py.File(tampered, "r+") as f:
        f["data/demo_1/obs/robot0_eef_pos"][5, 0] += 0.01
    result = CliRunner().invoke(app, ["sim", "replay", str(tampered), "--demo", "demo_1", "--demo", "demo_2"])
    assert result.exit_code == 1, result.output
    lines = result.stdout.splitlines()
    assert lines[0].startswith("demo_1: DIFFERS - ") and lines[0].endswith("largest error 1.00e-02 (robot0_eef_pos)")
    assert lines[1].startswith("demo_2: reproduced - ")
    assert "1 of 2 demos did not reproduce within 1e-06" in result.stderr


def test_filter_keys_follow_robomimic_mh_and_the_paper_splits(lift_file):
    with DemoFile(lift_file) as f:
        masks = f.masks
        everything = set(f.demo_names)
    for op in OPERATORS:
        assert len(masks[op.name]) == PER_OPERATOR
    for quality in ("better", "okay", "worse"):
        assert set(masks[quality]) == set(masks[f"{quality}_operator_1"]) | set(masks[f"{quality}_operator_2"])
        assert set(masks[f"{quality}_train"]) | set(masks[f"{quality}_valid"]) == set(masks[quality])
    assert set(masks["better"]) | set(masks["okay"]) | set(masks["worse"]) == everything
    assert set(masks["train"]).isdisjoint(masks["valid"]) and set(masks["train"]) | set(masks["valid"]) == everything
    # familiar demonstrators: every operator split evenly between known and unknown
    for op in OPERATORS:
        assert len(set(masks[op.name]) & set(masks["familiar_known"])) == PER_OPERATOR // 2
    assert set(masks["familiar_known"]) | set(masks["familiar_unknown"]) == everything
    # unseen demonstrators: operators _1 known, _2 unknown
    assert set(masks["unseen_known"]) == {d for q in ("better", "okay", "worse") for d in masks[f"{q}_operator_1"]}
    assert set(masks["unseen_unknown"]) == everything - set(masks["unseen_known"])


def test_operators_are_interleaved(lift_file):
    with DemoFile(lift_file) as f:
        first_round = {key for key, demos in f.masks.items() if "_operator_" in key and not key.endswith(
            ("_train", "_valid")) for d in demos if d in {f"demo_{i}" for i in range(len(OPERATORS))}}
    assert len(first_round) == len(OPERATORS)


def test_same_seed_gives_the_same_demos_whatever_the_worker_count(tmp_path, lift_file):
    """Each operator keeps its first successes in seed order, so one worker asked for one demo each makes
    exactly the first demo of each operator that two workers made when asked for six (the session's file)."""
    one = generate("lift", 1, seed=3, out=tmp_path / "one.hdf5", workers=1)
    with DemoFile(one.path) as a, DemoFile(lift_file) as b:
        for op in OPERATORS:
            (mine,), theirs = a.masks[op.name], b.masks[op.name][0]
            assert a.demo_attrs(mine)["discern_seed"] == b.demo_attrs(theirs)["discern_seed"], op.name
            np.testing.assert_array_equal(a.actions(mine), b.actions(theirs))
            np.testing.assert_array_equal(a.states(mine), b.states(theirs))


def test_quality_shows_in_the_data_but_no_simple_statistic_gives_it_away(lift_file):
    stats, operators = file_statistics(lift_file)
    rows = {row.statistic: row for row in separability(stats, operators)}
    # Worse operators wander: longer paths and more idling than better ones, on average.
    means = rows["path_length"].level_means
    assert means["better"] < means["okay"] < means["worse"]
    assert rows["length"].level_means["better"] < rows["length"].level_means["worse"]
    # ... yet length and action variance alone are no perfect filter, and the two operators of one level
    # differ about as much as the levels do.
    for statistic in ("length", "action_variance"):
        assert rows[statistic].better_vs_rest < 0.95, statistic
        assert rows[statistic].within_level > 0.6, statistic
    # Each one-number filter gets some pairs of operators the wrong way round: the deliberate expert takes
    # longer than the brisk okay operator, and the brisk expert acts with more variance than the slow novice.
    def median(statistic, name):
        return np.median([s[statistic] for s, o in zip(stats, operators) if o == name])

    assert median("length", "better_operator_2") > median("length", "okay_operator_2")
    assert median("action_variance", "better_operator_1") > median("action_variance", "worse_operator_2")
