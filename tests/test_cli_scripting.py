"""The CLI as scripts use it (issue 18): keys checked before any training, plain progress lines in a log,
`rank --out` writing an export with its provenance, any config field from `--config` / `--set`, and
`discern info`. On a small synthetic file, so a test that must fit trains for a second or two."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
from rich.console import Console
from typer.testing import CliRunner

import worker.rank_cli
from server.cli import app
from tests.cli_results import one_error_line
from tests.mh_layout import set_mh_masks
from worker.cli_progress import ProgressLines, clock_text
from worker.demofile import LABEL_ATTR, PROVENANCE_ATTR, RANK_ATTR, SCORE_ATTR, DemoFile, DemoWriter, validate

runner = CliRunner()
ENV_ARGS = {"env_name": "Lift", "type": 1, "env_version": "1.5.1",
            "env_kwargs": {"control_freq": 20, "robots": ["Panda"]}}
# A fit of a second or two: one model, few steps and segments, short segments for these short demos.
TINY = ["--ensemble-size", "1", "--device", "cpu", "--config",
        json.dumps({"contrastive_steps": 10, "num_segments": 400, "segment_length": 16}),
        "--set", "critic_steps=20"]
TRAIN = ["--train-filter", "familiar_known", "--filter", "familiar_unknown"]


def run(*args: Any):  # type: ignore[no-untyped-def]
    return runner.invoke(app, [str(a) for a in args])


def write_file(path: Path, n_demos: int = 12, seed: int = 0) -> Path:
    """n_demos demos with the default obs keys: a third each better, okay, worse (shakier the worse), two
    operators per level, the even demos familiar_known and the odd ones familiar_unknown."""
    rng = np.random.default_rng(seed)
    with DemoWriter(path, ENV_ARGS) as writer:
        for i in range(n_demos):
            steps, shake = 40 + 2 * i, 0.002 * (1 + 4 * (3 * i // n_demos))
            t = np.linspace(0, 1, steps)[:, None]
            writer.add_demo(
                {"robot0_eef_pos": t * [0.1, 0.2, 0.3] + rng.normal(scale=shake, size=(steps, 3)),
                 "robot0_eef_quat": np.tile([0.0, 0.0, 0.0, 1.0], (steps, 1)) + rng.normal(scale=shake, size=(steps, 4)),
                 "robot0_gripper_qpos": np.hstack([t, -t]) * 0.04,
                 "object": rng.normal(scale=0.01, size=(steps, 10))},
                np.clip(rng.normal(scale=0.3, size=(steps, 7)), -1, 1), states=rng.normal(size=(steps, 9)))
        set_mh_masks(writer, writer.demo_names)
    return path


@pytest.fixture(scope="module")
def small(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_file(tmp_path_factory.mktemp("cli") / "small_mh.hdf5")


@pytest.fixture
def no_training(monkeypatch: pytest.MonkeyPatch) -> None:
    """Any attempt to build a method (and so to train) fails the test: the checks must come first."""
    def refuse(*args: Any, **kwargs: Any) -> None:
        raise AssertionError("a method was built: the command got as far as training")
    monkeypatch.setattr(worker.rank_cli, "make_method", refuse)


# --------------------------------------------------------------------------- keys checked before training


@pytest.mark.parametrize(("args", "message"), [
    (["--train-filter", "familiar_known", "--filter", "familiar_unknwon"],
     "unknown filter key 'familiar_unknwon' (--filter); the file's filter keys are: better, better_operator_1"),
    (["--train-filter", "familar_known", "--filter", "familiar_unknown"],
     "unknown filter key 'familar_known' (--train-filter)"),
    ([*TRAIN, "--obs-key", "robot0_nose", "--obs-key", "robot0_eef_pos"],
     ("obs keys robot0_nose are not in the file (demo_0 has object, robot0_eef_pos, robot0_eef_quat, "
     "robot0_gripper_qpos)")),
    ([*TRAIN, "--set", 'obs_keys=["object", "robot0_eef_pos", "robot0_ear"]'], "obs keys robot0_ear are not"),
    (["--train-filter", "worse", "--filter", "familiar_unknown"], ("need labeled demos of at least two quality "
                                                                  "levels; have 4 bad")),
    ([*TRAIN, "--set", "min_demos_per_level=3"], ("need at least 3 demos per labeled level; have 2 good, 2 okay, "
                                                 "2 bad")),
])
def test_a_bad_key_fails_at_once_naming_it_before_any_training(small: Path, no_training: None,
                                                              args: list[str], message: str) -> None:
    # `no_training` fails the test if a method is built: the check comes before any training, whatever the load
    result = run("rank", small, *args, "--top-k", 3)
    assert message in one_error_line(result)
    assert "training" not in result.stderr


def test_a_label_free_method_checks_its_keys_before_scoring(small: Path, tmp_path: Path) -> None:
    assert "unknown filter key 'nope' (--filter)" in one_error_line(run("rank", small, "--method", "sparc",
                                                                          "--filter", "nope"))
    no_eef = tmp_path / "no_eef.hdf5"
    shutil.copyfile(small, no_eef)
    with h5py.File(no_eef, "a") as h:
        del h["data/demo_4/obs/robot0_eef_pos"]
    assert "obs keys robot0_eef_pos are not in the file (demo_4 has" in one_error_line(
        run("rank", no_eef, "--method", "jerk", "--train-filter", "familiar_known"))


def test_an_obs_key_missing_from_one_ranked_demo_is_found_before_training(small: Path, tmp_path: Path,
                                                                         no_training: None) -> None:
    broken = tmp_path / "broken.hdf5"
    shutil.copyfile(small, broken)
    with h5py.File(broken, "a") as h:
        del h["data/demo_7/obs/object"]  # demo_7 is ranked (familiar_unknown), demo_0 is fine
    line = one_error_line(run("rank", broken, *TRAIN))
    assert "obs keys object are not in the file (demo_7 has robot0_eef_pos, robot0_eef_quat" in line
    fitted = run("fit", broken, "--filter", "familiar_unknown", "--out", tmp_path / "m")
    assert "obs keys object are not in the file (demo_7" in one_error_line(fitted)


def test_a_filter_key_naming_a_missing_demo_is_refused_before_training(small: Path, tmp_path: Path,
                                                                      no_training: None) -> None:
    odd = tmp_path / "odd.hdf5"
    shutil.copyfile(small, odd)
    with h5py.File(odd, "a") as h:
        h["mask"].create_dataset("empty", data=np.array([], dtype="S1"))
    assert "filter key 'empty' (--train-filter) names no demos" in one_error_line(
        run("rank", odd, "--train-filter", "empty"))
    with h5py.File(odd, "a") as h:
        h["mask"].create_dataset("ghosts", data=np.array([b"demo_1", b"demo_99"]))
    # the file is validated as an upload is: a filter key naming a demo it lacks is refused, used or not
    assert "mask 'ghosts' names demos not in the file: demo_99" in one_error_line(
        run("rank", odd, "--train-filter", "familiar_known", "--filter", "familiar_unknown"))


# --------------------------------------------------------------------------- --config and --set


@pytest.mark.parametrize(("args", "message"), [
    (["--set", "critic_step=5"], ("critic_step: not a field of L2DConfig; did you mean critic_steps? "
                                 "(from --set critic_step=5)")),
    (["--set", "critic_steps=0"], "critic_steps: must be at least 1, got 0 (from --set critic_steps=0)"),
    (["--set", "device=gpu"], "device: must be one of 'auto', 'cpu', 'cuda', got 'gpu' (from --set device=gpu)"),
    (["--set", "use_s1=maybe"], "use_s1: expected true or false, got 'maybe' (from --set use_s1=maybe)"),
    (["--set", "hidden_size=10"], ("hidden_size (10) must be a multiple of attention_heads (4) "
                                  "(from --set hidden_size=10)")),
    (["--set", "learning_rate"], "--set 'learning_rate': expected FIELD=VALUE"),
    (["--config", '{"batch_size": "big"}'], "batch_size: expected an integer, got 'big' (from --config)"),
    (["--config", '{"batch_size": 8, "labl_noise": 0.2}'], ("labl_noise: not a field of L2DConfig; did you mean "
                                                           "label_noise? (from --config)")),
    (["--config", "{bad json"], "--config: not valid JSON"),
    (["--config", '["critic_steps"]'], "neither a JSON object nor a file"),
    (["--config", "/no/such/config.json"], "--config '/no/such/config.json': neither a JSON object nor a file"),
    (["--set", "obs_keys=[]"], "obs_keys: must name at least one observation key"),
])
def test_a_config_value_refused_is_one_line_naming_the_field_and_its_source(tmp_path: Path, args: list[str],
                                                                            message: str) -> None:
    """Before the file is read (it does not exist), for fit and rank alike."""
    data = tmp_path / "unread.hdf5"
    for command in (["rank", data, "--train-filter", "familiar_known"],
                    ["fit", data, "--filter", "familiar_known", "--out", tmp_path / "m"]):
        assert message in one_error_line(run(*command, *args))
    assert not (tmp_path / "m").exists()


def test_a_config_file_names_itself_in_a_refusal(tmp_path: Path) -> None:
    config = tmp_path / "config.json"
    config.write_text(json.dumps({"triplet_margin": -1}))
    line = one_error_line(run("rank", tmp_path / "unread.hdf5", "--train-filter", "k", "--config", config))
    assert "triplet_margin: must not be negative, got -1 (from --config)" in line


def test_config_then_set_then_the_options_each_override_the_one_before(small: Path, tmp_path: Path,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    built = []

    def capture(method: str, config: Any, **kwargs: Any) -> None:
        built.append(config)
        raise ValueError("captured")

    monkeypatch.setattr(worker.rank_cli, "make_method", capture)
    config = tmp_path / "config.json"
    config.write_text(json.dumps({"critic_steps": 7, "contrastive_steps": 3, "seed": 4, "batch_size": 16}))
    result = run("rank", small, *TRAIN, "--config", config, "--set", "critic_steps=9", "--set", "batch_size=32",
                 "--steps", 30, "--set", "cue_view=spread", "--set", "obs_keys=object,robot0_gripper_qpos")
    assert result.exit_code == 2 and "captured" in result.stderr
    [got] = built
    assert (got.critic_steps, got.contrastive_steps, got.seed, got.batch_size, got.cue_view) == (30, 3, 4, 32, "spread")
    assert got.obs_keys == ("object", "robot0_gripper_qpos")

    built.clear()
    assert run("rank", small, *TRAIN, "--set", "seed=8", "--seed", 2, "--steps", 40).exit_code == 2
    [got] = built
    assert (got.seed, got.critic_steps, got.contrastive_steps) == (2, 40, 20)


def test_a_saved_model_takes_no_config(small: Path, tmp_path: Path) -> None:
    line = one_error_line(run("rank", small, "--model", tmp_path, "--set", "critic_steps=5"))
    assert "--config/--set: a saved model ranks with the config it was trained with" in line


# --------------------------------------------------------------------------- progress, --out and provenance


def test_ranking_into_a_log_prints_plain_progress_lines_and_out_writes_the_top_k_with_provenance(
        small: Path, tmp_path: Path) -> None:
    out = tmp_path / "subset.hdf5"
    result = run("rank", small, *TRAIN, "--top-k", 3, "--json", "--out", out, *TINY)
    assert result.exit_code == 0, result.output
    # Progress: stderr is no terminal here, so lines, not a bar; no carriage return anywhere.
    assert "\r" not in result.stderr and "\x1b" not in result.stderr
    lines = result.stderr.splitlines()
    training = [line for line in lines if line.startswith("training l2d: ")]
    assert training[0] == "training l2d: started" and training[-1].startswith("training l2d: done in ")
    steps = training[1:-1]
    assert len(steps) >= 3 and all("elapsed" in line for line in steps)
    assert any(line.startswith("training l2d: 100%") for line in steps)
    assert any("left" in line for line in steps) and any("contrastive" in line for line in steps)
    assert any("critic" in line for line in steps)
    assert "scoring 6 demos with l2d" in lines
    assert any(line.startswith(f"wrote {out}: the top 3 of 6 demos") for line in lines)

    ranking = json.loads(result.stdout)
    selected = ranking["selected"]
    assert len(selected) == 3
    # The file: a robomimic file with exactly the top K, each carrying its verdict, the file what chose them.
    assert [i.name for i in validate(out)] == sorted(selected, key=lambda n: int(n.split("_")[1]))
    with DemoFile(small) as f:
        unknown = f.mask("familiar_unknown")
    with DemoFile(out) as f:
        assert f.masks["discern_selected"] == selected
        assert f.masks["familiar_unknown"] == [d for d in unknown if d in selected]  # the source's keys, restricted
        for rank, item in enumerate(ranking["ranking"][:3], 1):
            attrs = f.demo_attrs(item["demo"])
            assert (attrs[RANK_ATTR], attrs[SCORE_ATTR], attrs[LABEL_ATTR]) == (rank, item["score"], item["label"])
    with h5py.File(out) as h5:
        record = json.loads(h5.attrs[PROVENANCE_ATTR])
    assert record["written_by"] == "discern rank" and record["method"] == "l2d"
    assert record["export_job"] is None and record["ranking_job"] is None
    assert record["dataset"] == {"name": small.name, "sha256": hashlib.sha256(small.read_bytes()).hexdigest()}
    assert record["trained_on"] == {"filter_key": "familiar_known"}
    assert record["ranked"] == {"filter_key": "familiar_unknown", "demos": 6}
    assert record["selection"] == {"rule": {"top_k": 3}, "mode": "subset", "filter_key": "discern_selected",
                                   "demos": 3}
    config = record["config"]  # the config as trained: --config, --set and the options
    assert (config["critic_steps"], config["contrastive_steps"], config["num_segments"], config["ensemble_size"],
            config["segment_length"], config["device"]) == (20, 10, 400, 1, 16, "cpu")


def test_a_label_free_ranking_writes_its_export_too(small: Path, tmp_path: Path) -> None:
    out = tmp_path / "sparc.hdf5"
    result = run("rank", small, "--method", "sparc", "--top-k", 4, "--json", "--out", out)
    assert result.exit_code == 0, result.output
    ranking = json.loads(result.stdout)
    with DemoFile(out) as f:
        assert sorted(f.demo_names) == sorted(ranking["selected"])
        attrs = f.demo_attrs(ranking["selected"][0])
        assert attrs[RANK_ATTR] == 1 and LABEL_ATTR not in attrs  # sparc predicts no label
    with h5py.File(out) as h5:
        record = json.loads(h5.attrs[PROVENANCE_ATTR])
    assert (record["method"], record["config"], record["trained_on"]) == ("sparc", None, None)
    assert record["ranked"] == {"filter_key": None, "demos": 12}


@pytest.mark.parametrize(("target", "message"), [
    ("small", "is the input file; name another"),
    ("folder", "is a folder; name the .hdf5 file to write"),
    ("nowhere/out.hdf5", "does not exist"),
])
def test_a_bad_out_fails_before_training(small: Path, tmp_path: Path, no_training: None, target: str,
                                         message: str) -> None:
    (tmp_path / "folder").mkdir()
    out = small if target == "small" else tmp_path / target
    assert message in one_error_line(run("rank", small, *TRAIN, "--out", out))


def test_progress_lines_come_every_tenth_and_at_each_new_stage_with_an_eta() -> None:
    now = [100.0]
    console = Console(record=True, width=40, force_terminal=False)
    lines = ProgressLines(console, "training l2d", clock=lambda: now[0])
    for step in range(1, 201):  # 200 reports: 100 contrastive steps, then 100 critic steps
        now[0] += 0.5
        stage = "contrastive" if step <= 100 else "critic"
        lines.update(step / 200, f"{stage} step {(step - 1) % 100 + 1}/100, loss {1 / step:.3f}")
    lines.finish()
    text = console.export_text()
    out = text.splitlines()
    assert "\r" not in text
    assert out[0] == "training l2d: started"
    assert out[1] == "training l2d: 0% contrastive step 1/100, loss 1.000; 0:00 elapsed"  # no guess at 0 %
    assert out[2] == "training l2d: 10% contrastive step 20/100, loss 0.050; 0:10 elapsed, ~1:30 left"
    assert "training l2d: 50% contrastive step 100/100, loss 0.010; 0:50 elapsed, ~0:50 left" in out
    assert "training l2d: 50% critic step 1/100, loss 0.010; 0:50 elapsed, ~0:50 left" in out  # a new stage
    assert out[-2] == "training l2d: 100% critic step 100/100, loss 0.005; 1:40 elapsed, ~0:00 left"
    assert out[-1] == "training l2d: done in 1:40"
    assert len(out) == 14  # started, 0 %, 10 % ... 100 %, the critic stage, done: never more than that
    assert max(len(line) for line in out) > 40  # lines are not wrapped at the console's width


def test_progress_lines_say_they_are_alive_in_a_long_tenth() -> None:
    now = [0.0]
    console = Console(record=True, force_terminal=False)
    lines = ProgressLines(console, "fit", clock=lambda: now[0], every=60)
    lines.update(0.01, "step 1")
    for _ in range(5):
        now[0] += 30
        lines.update(0.02, "step 2")
    lines.update(0.3, "step 3")
    assert console.export_text().splitlines()[1:] == [
        "fit: 1% step 1; 0:00 elapsed", "fit: 2% step 2; 1:00 elapsed", "fit: 2% step 2; 2:00 elapsed",
        "fit: 30% step 3; 2:30 elapsed, ~5:50 left"]
    assert clock_text(3723) == "1:02:03" and clock_text(-1) == "0:00"


# --------------------------------------------------------------------------- discern info


def test_info_prints_what_get_dataset_info_does_and_the_labels(small: Path) -> None:
    result = run("info", small)
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    lengths = [40 + 2 * i for i in range(12)]
    for line in (f"total transitions: {sum(lengths)}", "total trajectories: 12",
                 f"traj length mean: {np.mean(lengths):.2f}", "traj length min: 40", "traj length max: 62",
                 "filter key better with 4 demos", "filter key familiar_unknown with 6 demos",
                 "good 4, okay 4, bad 4, unlabeled 0  (better -> good, okay -> okay, worse -> bad)",
                 "env_name: Lift", "type: 1 (robosuite)", "env_version: 1.5.1", "    control_freq: 20",
                 "episode demo_0 with 40 transitions", "    key: actions with shape (40, 7) float64",
                 "        mod robot0_eef_pos with shape (40, 3) float64",
                 "        mod object with shape (40, 10) float64",
                 "demos with: states 12/12, next_obs 0/12, rewards 0/12, dones 0/12, model_file 0/12"):
        assert line in lines, (line, result.stdout)
    assert max(len(line) for line in lines) <= 100

    subset = run("info", small, "--filter", "worse")
    assert subset.exit_code == 0 and "NOTE: using filter key worse" in subset.stdout
    assert "total trajectories: 4" in subset.stdout and "good 0, okay 0, bad 4, unlabeled 0" in subset.stdout


def test_info_json_holds_the_same_and_the_whole_env_args(small: Path) -> None:
    result = run("info", small, "--json")
    assert result.exit_code == 0, result.output
    info = json.loads(result.stdout)
    with DemoFile(small) as f:
        actions = np.concatenate([f.actions(d) for d in f.demo_names])
    assert (info["demos"], info["total_steps"], info["length"]["min"], info["length"]["max"]) == (
        12, sum(40 + 2 * i for i in range(12)), 40, 62)
    assert (info["action"]["min"], info["action"]["max"], info["action"]["shape"]) == (
        float(actions.min()), float(actions.max()), [7])
    assert info["obs"]["robot0_eef_quat"] == {"shape": [4], "dtype": "float64"}
    assert info["filter_keys"]["familiar_known"] == 6 and info["labels"] == {"good": 4, "okay": 4, "bad": 4,
                                                                            "unlabeled": 0}
    assert info["quality_keys"] == {"better": "good", "okay": "okay", "worse": "bad"}
    assert info["env"] == {"name": "Lift", "type": 1, "version": "1.5.1"} and info["env_args"] == ENV_ARGS


def test_info_says_where_labels_contradict_and_refuses_a_hostile_file(small: Path, tmp_path: Path) -> None:
    both = tmp_path / "both.hdf5"
    shutil.copyfile(small, both)
    with h5py.File(both, "a") as h:
        del h["mask/worse"]
        h["mask"].create_dataset("worse", data=np.array([b"demo_0"]))  # demo_0 is better too
    result = run("info", both)
    assert result.exit_code == 0 and "the quality filter keys contradict each other: demo_0 is in two" in result.stdout
    assert json.loads(run("info", both, "--json").stdout)["labels"] is None

    linked = tmp_path / "linked.hdf5"
    shutil.copyfile(small, linked)
    with h5py.File(linked, "a") as h:
        h["data/demo_3/obs"]["elsewhere"] = h5py.ExternalLink("/etc/passwd", "/x")
    assert "external link" in one_error_line(run("info", linked))
    assert "does not exist" in one_error_line(run("info", tmp_path / "none.hdf5"))
    assert "unknown filter key 'bettr'; known filter keys: better" in one_error_line(
        run("info", small, "--filter", "bettr"))


# --------------------------------------------------------------------------- quickstart


@pytest.fixture
def data_dir(tmp_path: Path, small: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A data directory whose sample is already there (the small file), so quickstart generates nothing."""
    import server.cli
    from server.settings import get_settings

    sample = tmp_path / "samples" / "lift_mh_4x6_seed0.hdf5"
    sample.parent.mkdir(parents=True)
    shutil.copyfile(small, sample)
    monkeypatch.setenv("DISCERN_DATA_DIR", str(tmp_path))
    get_settings.cache_clear()
    # The short demos of the small file need short segments, and a test a short fit.
    monkeypatch.setattr(server.cli, "QUICK_RANK", (*server.cli.QUICK_RANK, "--set", "segment_length=16", "--set",
                                                   "num_segments=400", "--set", "contrastive_steps=10", "--set",
                                                   "critic_steps=20", "--set", "device=cpu"))
    yield tmp_path
    get_settings.cache_clear()


def test_quickstart_ends_with_a_ranking_it_made_and_its_text_fits_80_columns(data_dir: Path) -> None:
    result = run("quickstart")
    assert result.exit_code == 0, result.output
    assert [line[:1] for line in result.stdout.splitlines()] == ["*"] * 6  # familiar_unknown's 6, all chosen
    text = result.stderr
    assert "A first ranking" in text and "--top-k 6 --ensemble-size 1 --set contrastive_steps=200" in text
    assert "training l2d: done in" in text and "Next:" in text
    assert "discern info $DATA" in text and "h5ls" not in text
    assert "--top-k 6   # the full ranking: three models, 500 + 1000 steps each" in text
    said = [line for line in text.splitlines()  # but the progress lines, the file's path and this test's sets
            if not line.startswith(("training l2d", "scor")) and str(data_dir) not in line
            and "segment_length=16" not in line]
    assert max(len(line) for line in said) <= 80, [line for line in said if len(line) > 80]

    quiet = run("quickstart", "--no-rank")
    assert quiet.exit_code == 0 and quiet.stdout == "" and "training" not in quiet.stderr
