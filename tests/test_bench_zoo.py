"""`bench/zoo.py`'s bookkeeping: a saved result is found again after L2DConfig gains a field (so a rerun does
not pay for it twice), and the table says which row is the best rival and where L2D beat it."""

from __future__ import annotations

import json

import pytest

from bench import zoo
from worker.l2d.config import L2DConfig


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
