"""`discern policy-check` as scripts use it: every key and whether the file can be simulated checked before any
training, a tiny policy trained and rolled out a few steps (the plumbing, not success), plain progress lines in a
log, `--json`, and rollout videos. Small files, so a check trains for a second."""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path
from typing import Any

import av
import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

import worker.policy_cli
from server.cli import app
from tests.cli_results import one_error_line
from tests.renderable_file import write_renderable_file
from worker.demofile import add_masks

runner = CliRunner()
# Small enough to train in about a second: the rest of robomimic's values as they are.
TINY = ["--set", "rnn_hidden_dim=16", "--set", "rnn_num_layers=1", "--set", "rnn_horizon=4", "--set",
        "gmm_num_modes=2", "--set", "batch_size=16", "--set", "steps_per_epoch=10", "--epochs", "3",
        "--device", "cpu"]


def run(*args: Any):  # type: ignore[no-untyped-def]
    return runner.invoke(app, ["policy-check", *(str(a) for a in args)])


@pytest.fixture(scope="module")
def lift(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = write_renderable_file(tmp_path_factory.mktemp("policy_cli") / "lift.hdf5", lengths=(10, 8, 9))
    add_masks(path, {"better": ["demo_0", "demo_2"], "empty": []})
    return path


@pytest.fixture
def no_training(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("the check started: it got as far as training")
    monkeypatch.setattr(worker.policy_cli, "run_policy_check", refuse)


@pytest.mark.parametrize(("args", "message"), [
    (["--filter", "nope"], "unknown filter key 'nope' (--filter); the file's filter keys are: better, empty"),
    (["--filter", "empty"], "filter key 'empty' (--filter) names no demos"),
    (["--set", "bogus=1"], "bogus: not a field of BCRNNConfig (from --set bogus=1)"),
    (["--set", "epochs=ten"], "epochs: expected a whole number, got 'ten' (from --set epochs=ten)"),
    (["--set", "rnn_hidden_dim=0"], "rnn_hidden_dim: must be from 1 to 4096, got 0 (from --set rnn_hidden_dim=0)"),
    (["--device", "tpu"], "device must be auto, cpu or cuda, got 'tpu' (from --device)"),
    (["--set", "obs_keys=robot0_eef_pos,robot0_joint_vel"], "obs keys robot0_joint_vel are not in the file"),
    (["--videos", "1"], "--videos needs --video-dir"),
])
def test_a_bad_option_or_key_fails_at_once_before_any_training(lift: Path, no_training: None, args: list[str],
                                                                message: str) -> None:
    assert message in one_error_line(run(lift, *args))


def test_a_file_that_cannot_be_simulated_is_refused_naming_what_it_lacks(lift: Path, tmp_path: Path,
                                                                          no_training: None) -> None:
    bare = shutil.copy(lift, tmp_path / "no_env_args.hdf5")
    with h5py.File(bare, "r+") as f:
        del f["data"].attrs["env_args"]
    assert "the file has no env_args" in one_error_line(run(bare))
    gym = shutil.copy(lift, tmp_path / "gym.hdf5")
    with h5py.File(gym, "r+") as f:
        f["data"].attrs["env_args"] = json.dumps({"env_name": "Hopper-v4", "type": 2, "env_kwargs": {}})
    assert "env_args type 2 is not a robosuite environment" in one_error_line(run(gym))
    other = shutil.copy(lift, tmp_path / "other_task.hdf5")
    with h5py.File(other, "r+") as f:
        f["data"].attrs["env_args"] = json.dumps({"env_name": "Door", "type": 1, "env_kwargs": {}})
    line = one_error_line(run(other))
    assert "env_args set no horizon and 'Door' is none of the generator's tasks; give a horizon" in line
    extra = shutil.copy(lift, tmp_path / "extra_obs.hdf5")  # a key the file has but a rollout cannot give
    with h5py.File(extra, "r+") as f:
        for demo in f["data"].values():
            demo["obs/robot0_joint_vel"] = np.zeros((demo["actions"].shape[0], 7))
    line = one_error_line(run(extra, "--set", "obs_keys=robot0_eef_pos,robot0_joint_vel"))
    assert "the policy would read obs robot0_joint_vel, which rollouts do not compute" in line


def test_a_tiny_policy_is_trained_on_a_filter_key_and_rolled_out_with_progress_lines(lift: Path) -> None:
    result = run(lift, "--filter", "better", "--episodes", 2, "--horizon", 5, "--workers", 0, "--seed", 3, *TINY)
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert lines[0] == "success rate     0/2 = 0.0% (95 % interval 0.0% to 65.8%)"  # Wilson, 0 of 2
    assert lines[1] == "mean length      5.0 steps (horizon 5)"  # random-motion demos teach no lift
    assert lines[2].startswith("final loss       ") and "(epoch 3; first " in lines[2]
    assert lines[3] == "trained on       2 demos"
    assert lines[4].startswith("time             load ") and "train " in lines[4] and "rollouts " in lines[4]
    log = result.stderr
    assert "BC-RNN on 2 demos of lift.hdf5 (filter key better), 3 x 10 steps; 2 episodes of up to 5 steps " \
           "(Lift, horizon from the request), seed 3" in log
    assert "policy check: started" in log and "BC-RNN epoch 3/3" in log and "rollout 2/2: 0 succeeded" in log
    assert "policy check: done in" in log and "\r" not in log  # plain lines in a log, no live bar


def test_json_holds_the_check_and_videos_film_the_first_episodes(lift: Path, tmp_path: Path) -> None:
    result = run(lift, "--episodes", 2, "--workers", 0, "--json", "--videos", 1, "--video-dir", tmp_path / "v",
                 "--video-size", 32, "--horizon", 4, *TINY)
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["demos"] == 3 and out["episodes"] == 2 and out["successes"] == 0 and out["success_rate"] == 0.0
    assert out["interval_95"][0] == 0.0 and 0.6 < out["interval_95"][1] < 0.7
    assert out["rollout_lengths"] == [4, 4] and out["mean_length"] == 4.0 and out["horizon_from"] == "request"
    assert len(out["training_curve"]) == 3 and out["final_loss"] == out["training_curve"][-1]
    assert set(out["seconds"]) == {"load", "train", "rollouts", "videos", "total"}
    assert out["config"]["rnn_hidden_dim"] == 16 and out["config"]["seed"] == 0
    assert [v["episode"] for v in out["videos"]] == [0] and out["videos"][0]["frames"] == 5  # 4 steps and the end
    with av.open(io.BytesIO((tmp_path / "v" / "videos" / "rollout_0.mp4").read_bytes())) as container:
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(container.streams.video[0])]
    assert len(frames) == 5 and frames[0].shape == (32, 32, 3) and frames[0].std() > 5  # a scene
