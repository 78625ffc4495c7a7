"""`discern fit` / `discern rank`: the JSON contract other tools rely on, and one-line errors."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from server.cli import app

pytestmark = pytest.mark.slow
runner = CliRunner()
# One model keeps these contract tests fast; the ensemble test below asks for two (a later flag wins).
QUICK = ["--steps", "20", "--seed", "1", "--ensemble-size", "1"]


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_rank_in_one_go_prints_the_json_contract(lift_file):
    result = run("rank", lift_file, "--train-filter", "familiar_known", "--filter", "familiar_unknown",
                 "--top-k", 5, "--json", *QUICK)
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["method"] == "l2d"
    assert len(out["ranking"]) == 18
    assert set(out["ranking"][0]) == {"demo", "score", "fraction_good", "label"}
    assert out["selected"] == [r["demo"] for r in out["ranking"][:5]]
    scores = [r["score"] for r in out["ranking"]]
    assert scores == sorted(scores, reverse=True)


def test_fit_then_rank_with_the_saved_model_matches_ranking_in_one_go(lift_file, tmp_path):
    fitted = run("fit", lift_file, "--filter", "familiar_known", "--out", tmp_path / "m", *QUICK)
    assert fitted.exit_code == 0, fitted.output
    later = run("rank", lift_file, "--model", tmp_path / "m", "--filter", "familiar_unknown", "--top-k", 5, "--json")
    at_once = run("rank", lift_file, "--train-filter", "familiar_known", "--filter", "familiar_unknown",
                  "--top-k", 5, "--json", *QUICK)
    assert later.exit_code == 0 and at_once.exit_code == 0
    assert json.loads(later.stdout) == json.loads(at_once.stdout)


@pytest.mark.parametrize("method", ["naive", "length", "action_variance", "oracle", "contrastive", "preference",
                                    "sparc"])
def test_every_baseline_ranks_through_the_same_contract(lift_file, method):
    result = run("rank", lift_file, "--train-filter", "familiar_known", "--filter", "familiar_unknown",
                 "--top-k", 6, "--json", "--method", method, *QUICK)
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    assert out["method"] == method and len(out["selected"]) == 6
    if method == "oracle":
        assert all(r["label"] == "good" for r in out["ranking"][:6])


@pytest.mark.parametrize("args, message", [
    (["--train-filter", "no_such_key", "--filter", "familiar_unknown"], "unknown filter key 'no_such_key'"),
    (["--train-filter", "better", "--filter", "familiar_unknown"], "at least two quality levels"),
    (["--train-filter", "familiar_known", "--filter", "familiar_unknown", "--obs-key", "robot0_nose"],
     "obs keys robot0_nose are not in the file"),
    (["--filter", "familiar_unknown"], "either --model MODEL_DIR or --train-filter KEY"),
    (["--train-filter", "familiar_known", "--filter", "familiar_unknown", "--method", "magic"], "unknown method"),
    (["--filter", "familiar_unknown", "--method", "preference"], "or a label-free --method: sparc, jerk, psd"),
    (["--model", "/nowhere", "--method", "sparc"], "--model: sparc needs no labels and keeps no model"),
    (["--method", "jerk", "--filter", "no_such_key"], "unknown filter key 'no_such_key'"),
])
def test_errors_are_one_clear_line_and_a_nonzero_exit(lift_file, args, message):
    result = run("rank", lift_file, *args, *QUICK)
    assert result.exit_code == 2
    assert message in result.stderr
    assert result.stdout == ""


@pytest.mark.parametrize("method", ["sparc", "jerk", "psd", "length"])
def test_label_free_methods_rank_a_file_without_labels_or_training(lift_file, method):
    from worker.l2d.data import Ranking, load_demos
    from worker.methods import make_method

    result = run("rank", lift_file, "--method", method, "--top-k", 5, "--json")
    assert result.exit_code == 0, result.output
    assert "training" not in result.stderr  # nothing was fitted
    out = json.loads(result.stdout)
    assert out["method"] == method and len(out["ranking"]) == 36  # every demo: no --filter
    scores = [r["score"] for r in out["ranking"]]
    assert scores == sorted(scores, reverse=True) and out["selected"] == [r["demo"] for r in out["ranking"][:5]]
    # The same numbers as the library's, at the file's 20 Hz.
    model = make_method(method)
    expected = Ranking.from_scores(method, model.score(load_demos(lift_file, obs_keys=model.obs_keys)))
    assert [(r["demo"], r["score"]) for r in out["ranking"]] == [(s.demo, s.score) for s in expected.scores]

    subset = run("rank", lift_file, "--method", method, "--filter", "familiar_unknown", "--json")
    assert subset.exit_code == 0 and len(json.loads(subset.stdout)["ranking"]) == 18


def test_fit_refuses_methods_that_keep_no_model(lift_file, tmp_path):
    result = run("fit", lift_file, "--filter", "familiar_known", "--out", tmp_path / "m", "--method", "naive")
    assert result.exit_code == 2 and "keeps no trained model" in result.stderr
    assert not (tmp_path / "m").exists()
    label_free = run("fit", lift_file, "--filter", "familiar_known", "--out", tmp_path / "m", "--method", "sparc")
    assert label_free.exit_code == 2 and "`discern rank DATA --filter KEY2 --method sparc`" in label_free.stderr


def test_obs_keys_without_the_hand_train_and_tremor_pairs_on_them_are_refused(lift_file):
    """Tremor pairs are off by default, so any obs keys train; asked for on a key not read, they are refused
    before any training, naming the fields."""
    result = run("rank", lift_file, "--train-filter", "familiar_known", "--filter", "familiar_unknown",
                 "--top-k", 5, "--json", "--obs-key", "object", *QUICK)
    assert result.exit_code == 0, result.output
    assert len(json.loads(result.stdout)["selected"]) == 5
    refused = run("rank", lift_file, "--train-filter", "familiar_known", "--filter", "familiar_unknown",
                  "--obs-key", "object", "--set", "tremor_pairs=0.5", *QUICK)
    assert refused.exit_code == 2 and "tremor_key 'robot0_eef_pos' must be one of obs_keys" in refused.stderr


def test_ensemble_size_sets_how_many_models_fit_trains(lift_file, tmp_path):
    fitted = run("fit", lift_file, "--filter", "familiar_known", "--out", tmp_path / "m", *QUICK, "--ensemble-size", 2)
    assert fitted.exit_code == 0, fitted.output
    assert json.loads((tmp_path / "m" / "model.json").read_text())["config"]["ensemble_size"] == 2
    ranked = run("rank", lift_file, "--model", tmp_path / "m", "--filter", "familiar_unknown", "--top-k", 5, "--json")
    assert ranked.exit_code == 0 and len(json.loads(ranked.stdout)["selected"]) == 5
    baseline = run("fit", lift_file, "--filter", "familiar_known", "--out", tmp_path / "p", "--method", "preference",
                   *QUICK, "--ensemble-size", 2)
    assert baseline.exit_code == 0 and "--ensemble-size applies to l2d only: preference trains one model" in baseline.stderr
    refused = run("fit", lift_file, "--filter", "familiar_known", "--out", tmp_path / "n", "--ensemble-size", 0)
    assert refused.exit_code == 2 and "--ensemble-size" in refused.stderr
    assert not (tmp_path / "n").exists()


@pytest.mark.parametrize("args, message", [
    (["--seed", -1], "seed: must not be negative, got -1 (from --seed)"),
    (["--device", "gpu"], "device: must be one of 'auto', 'cpu', 'cuda', got 'gpu' (from --device)"),
    (["--steps", 10**9], "critic_steps: must be at most 100000000, got 1000000000 (from --steps)"),
    (["--ensemble-size", 1000], "ensemble_size: must be at most 100, got 1000 (from --ensemble-size)"),
])
def test_a_value_the_config_refuses_is_one_line_naming_the_option(tmp_path, args, message):
    """L2DConfig checks itself; fit and rank say which option it refused, before reading the file."""
    data = tmp_path / "unread.hdf5"
    for command in (["rank", data, "--train-filter", "familiar_known"],
                    ["fit", data, "--filter", "familiar_known", "--out", tmp_path / "m"]):
        result = run(*command, *args)
        assert result.exit_code == 2, result.output
        assert message in result.stderr and len(result.stderr.strip().splitlines()) == 1, result.stderr
        assert result.stdout == ""
    assert not (tmp_path / "m").exists()
