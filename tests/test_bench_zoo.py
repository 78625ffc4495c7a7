"""`bench/zoo.py`'s bookkeeping: a saved result is found again after L2DConfig gains a field (so a rerun does
not pay for it twice), the table says which row is the best rival and where L2D beat it, and a world's cue
table ranks it again under other scoring fields once its file is gone."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from bench import zoo
from worker.demofile import DemoFile
from worker.l2d.config import L2DConfig
from worker.l2d.data import labels_from_masks, load_demos
from worker.l2d.evidence import combine, fit_evidence


def _row(entry: str, method: str, config: dict, world: int, good: int, k: int = 20) -> dict:
    return {"key": "old", "task": "lift", "world": world, "per_operator": 20, "split": "unseen", "entry": entry,
            "method": method, "config": config, "k": k, "top_k": {"good": good, "okay": k - good, "bad": 0},
            "roc_auc": good / k, "fit_seconds": 1.0, "chosen_by_operator": {}}


@pytest.fixture
def results_file(tmp_path, monkeypatch):
    path = tmp_path / "results.jsonl"
    monkeypatch.setattr(zoo, "RESULTS", path)
    return path


def test_a_result_saved_before_a_new_config_field_keeps_its_key(results_file):
    """A departure added switched off takes its default; one added switched on (ADDED_SINCE) is off in old runs,
    so an old run counts for the config with it off and never for the new default."""
    before = {k: v for k, v in L2DConfig().to_json().items()
              if k not in ("style_copies", "derivative_scale", *zoo.ADDED_SINCE)}
    results_file.write_text(json.dumps(_row("l2d", "l2d", before, 0, 15)) + "\n")
    saved = zoo.load_results()
    assert zoo.job_key("lift", 0, 20, "unseen", "l2d", L2DConfig(**zoo.ADDED_SINCE).to_json()) in saved
    assert zoo.job_key("lift", 0, 20, "unseen", "l2d", L2DConfig().to_json()) not in saved
    switched_on = zoo.job_key("lift", 0, 20, "unseen", "l2d", L2DConfig(style_copies=2, **zoo.ADDED_SINCE).to_json())
    assert switched_on not in saved


def test_a_row_scored_before_a_cue_existed_stands_for_that_cue_left_out_and_the_last_of_a_key_is_kept(
        results_file):
    """A row scored before `stalls` existed never read it: it counts for configs that leave it out and not for
    one that reads it. Rows of one key scored again keep only the last, which is all that is read."""
    reading = L2DConfig(ignored_cues=["height_swings"]).to_json()
    old = _row("l2d", "l2d", reading, 0, 15)
    results_file.write_text(json.dumps(old) + "\n")
    saved = zoo.load_results()
    left_out = L2DConfig(ignored_cues=["height_swings", "stalls"]).to_json()
    assert zoo.job_key("lift", 0, 20, "unseen", "l2d", left_out) in saved
    assert zoo.job_key("lift", 0, 20, "unseen", "l2d", reading) not in saved

    again = {**_row("l2d", "l2d", left_out, 0, 17), "cues": list(zoo.CUES_BEFORE_STALLS) + ["stalls"]}
    other = {**_row("l2d", "l2d", reading, 1, 12), "cues": again["cues"]}
    results_file.write_text("".join(json.dumps(r) + "\n" for r in (old, other, again)))
    zoo.compact_results()
    kept = [json.loads(line) for line in results_file.read_text().splitlines()]
    assert kept == [json.loads(json.dumps(r)) for r in (other, again)]
    assert zoo.load_results()[zoo.job_key("lift", 1, 20, "unseen", "l2d", reading)] == kept[0]


def test_entries_that_differ_only_in_scoring_share_one_fit():
    every = zoo.entries()
    config = {name: L2DConfig(**every[name][1]).to_json() for name in ("l2d", "l2d - style propagation",
                                                                      "l2d - task cues", "l2d as published")}
    fits = {name: zoo.fit_key("l2d", c) for name, c in config.items()}
    assert fits["l2d"] == fits["l2d - style propagation"] == fits["l2d - task cues"] != fits["l2d as published"]


def test_the_table_names_the_best_rival_and_counts_l2d_wins():
    rows = {"length": {("unseen", w): _row("length", "length", {}, w, good) for w, good in enumerate([15, 10])},
            "sparc": {("unseen", w): _row("sparc", "sparc", {}, w, good) for w, good in enumerate([12, 12])},
            "l2d": {("unseen", w): _row("l2d", "l2d", {}, w, good) for w, good in enumerate([16, 9])}}
    text = zoo.markdown("lift", [0, 1], 20, ["unseen"], rows, "test")
    lines = {line.split(" |")[0].strip("| "): line for line in text.splitlines() if line.startswith("| ")}
    assert "length (best rival)" in lines  # 62.5 % against sparc's 60 %
    assert "| 62.5% | 50% |" in lines["length (best rival)"]
    assert "| 1 of 2 |" in lines["l2d"] and lines["l2d"].endswith("| 16 9 |")


def test_a_world_is_ranked_again_under_other_scoring_fields_from_its_cue_table_as_from_its_demos(lift_file, tmp_path):
    """What scoring reads of a world's demos (their cues and styles) is kept in a small table; from it and a
    fit's saved critic scores a ranking under other scoring fields is the one the demos themselves give."""
    table = tmp_path / "world.npz"
    zoo.write_cue_table(lift_file, table)
    config = L2DConfig(ensemble_size=1)
    with DemoFile(lift_file) as f:
        truth = labels_from_masks(f.masks)
    known = load_demos(lift_file, filter_key="unseen_known", obs_keys=config.obs_keys, labels=truth)
    unknown = load_demos(lift_file, filter_key="unseen_unknown", obs_keys=config.obs_keys)
    rng = np.random.default_rng(0)
    critic = {d.name: float(rng.normal()) for d in unknown}
    variants = {"default": config.to_json(), "other": config.replace(cue_view="level", propagation=0.5).to_json(),
                "height swings": config.replace(ignored_cues=["relifts"]).to_json()}
    results = zoo.rescore_one(str(table), "unseen", variants, {"scores": critic, "fit_seconds": 1.0})
    evidence = fit_evidence(known, config.obs_keys)
    for key, variant in variants.items():
        expected = combine(L2DConfig.from_json(variant), unknown, np.array([critic[d.name] for d in unknown]),
                           evidence)
        # the table's cues and signatures come from its tracks, rounded to a micrometre
        assert list(results[key]["scores"]) == [d.name for d in unknown]
        np.testing.assert_allclose(list(results[key]["scores"].values()), expected, atol=1e-3)
        assert results[key]["k"] == sum(truth[d.name] == "good" for d in unknown)


def test_rows_that_only_rescore_a_saved_fit_need_no_world_file(lift_file, tmp_path, results_file, monkeypatch):
    """The world's file is gone (as between sessions), its cue table and a fit's critic-alone row are kept: a
    scoring-only row is computed from them, and nothing is generated."""
    tables = tmp_path / "zoo_cues"
    monkeypatch.setattr(zoo, "CUE_TABLES", tables)
    monkeypatch.setattr(zoo, "DATA", tmp_path / "no_worlds")
    monkeypatch.setattr(zoo, "ensure_world", lambda *a, **k: pytest.fail("a world was asked for"))
    monkeypatch.setattr(zoo, "HERE", tmp_path)  # the tables' markdown goes here
    (tmp_path / "results").mkdir()
    zoo.write_cue_table(lift_file, zoo.cue_table_path("lift", 0, 20))
    config = zoo.entry_config("l2d", {"ensemble_size": 1, "ensemble_processes": 1, "cpu_threads": 1})
    alone = zoo.critic_only(config)
    with DemoFile(lift_file) as f:
        unknown = list(f.masks["unseen_unknown"])
    row = {**_row(zoo.CRITIC_ALONE, "l2d", alone, 0, 3), "scores": {n: float(i) for i, n in enumerate(unknown)}}
    results_file.write_text(json.dumps(row) + "\n")
    monkeypatch.setattr(sys, "argv", ["zoo.py", "--task", "lift", "--worlds", "1", "--splits", "unseen",
                                      "--entries", "l2d", "--jobs", "1"])
    zoo.main()
    rows = [json.loads(line) for line in results_file.read_text().splitlines()]
    assert [r["entry"] for r in rows] == [zoo.CRITIC_ALONE, "l2d"]
    assert sorted(rows[1]["scores"]) == sorted(unknown) and rows[1]["fit_seconds"] == 1.0


def test_a_label_free_row_pooled_over_style_neighbours_is_rescored_from_its_plain_row(lift_file, tmp_path):
    """A `+propagation` row computed from the world's file equals one computed from its plain row's saved
    scores and the world's cue table, so a change to the style signatures reaches it with the file gone."""
    table = tmp_path / "world.npz"
    zoo.write_cue_table(lift_file, table)
    plain = zoo.run_one(str(lift_file), "unseen", "sparc", {"x": {}})["x"]
    pooled = zoo.run_one(str(lift_file), "unseen", "sparc" + zoo.POOLED, {"x": {}})["x"]
    again = zoo.pool_saved(str(table), "unseen", plain)
    assert again["top_k"] == pooled["top_k"] and again["style_purity"] == pooled["style_purity"]
    np.testing.assert_allclose([again["scores"][n] for n in pooled["scores"]], list(pooled["scores"].values()),
                               atol=2e-6)
    assert again["scores"] != plain["scores"]


def test_a_table_that_keeps_its_demos_tracks_reads_their_cues_as_the_code_computes_them(lift_file, tmp_path,
                                                                                         monkeypatch):
    """A world's table keeps each demo's track (hand, object, commands): read back, the cues and signatures
    are the demos' own, and a change to how a cue is computed reaches the table with the world's file gone."""
    from worker.l2d import evidence

    table = tmp_path / "world.npz"
    zoo.write_cue_table(lift_file, table)
    demos = load_demos(lift_file, obs_keys=L2DConfig().obs_keys)
    expected = evidence.DemoCues.of(demos, L2DConfig().obs_keys)
    read = zoo.read_cue_table(table)
    np.testing.assert_allclose(read["cues"], expected.cues, atol=1e-4)
    np.testing.assert_allclose(read["styles"], expected.styles, atol=1e-3)
    assert table.stat().st_size < 40 * sum(d.length for d in demos)  # bytes a frame

    # a new reading of the demos: every cue the hand's lowest point
    monkeypatch.setattr(evidence, "task_cues", lambda demo, hand: np.full(len(expected.cues[0]),
                                                                         float(demo.obs[hand][:, 2].min())))
    zoo._read_cue_table.cache_clear()  # read once a process while the file is unchanged; the code changed here
    changed = zoo.read_cue_table(table)["cues"]
    np.testing.assert_allclose(changed[:, 0], [d.obs["robot0_eef_pos"][:, 2].min() for d in demos], atol=1e-4)
