"""`bench/paper.py --rows`: rerunning some Table 1 rows must keep every other saved row, put the fresh ones in
their place, and name the unseen table's entries after today's rows, not the saved file's."""

from __future__ import annotations

import pytest

from bench.paper import ONE_MODEL, TREMOR_ROW, check_mergeable, ensemble_row, merge
from worker.l2d.config import L2DConfig

# tremor pairs (off by default since 2026-12-16) and an ensemble of 3: the "+ ensemble of 3" row is `l2d`
BASE = L2DConfig(tremor_pairs=0.5)
ENSEMBLE = ensemble_row(BASE)


def chosen(good: int) -> dict:
    return {"composition": {"good": good, "okay": 50 - good, "bad": 0}, "auc": good / 50}


def results(rows: dict[str, int], unseen: dict[str, int], familiar: dict[str, int]) -> dict:
    return {"seeds": [0], "config": {"seed": 0},
            "ablation": {row: [{"total": good / 10}] for row, good in rows.items()},
            "ablation_selection": {row: [chosen(good)] for row, good in rows.items()},
            "seconds": {row: [1.0] for row in rows},
            "unseen": {m: [chosen(good)] for m, good in unseen.items()},
            "familiar": {m: [chosen(good)] for m, good in familiar.items()}}


def test_rerun_rows_replace_theirs_and_the_rest_are_kept_in_table_order():
    # Saved before the ensemble existed: then the tremor row was `l2d`.
    saved = results({"Preference": 44, "+ S1 contrastive": 40, TREMOR_ROW: 46},
                    {"preference": 44, "l2d": 46, "naive": 18}, {"l2d": 45, "naive": 30})
    fresh = results({ENSEMBLE: 48, "Preference": 44}, {"preference": 44, "l2d": 48, "naive": 17}, {"l2d": 47})
    merged = merge(saved, fresh, BASE)
    assert list(merged["ablation"]) == ["Preference", "+ S1 contrastive", TREMOR_ROW, ENSEMBLE]
    assert merged["ablation_selection"]["+ S1 contrastive"] == [chosen(40)]
    assert merged["ablation_selection"][ENSEMBLE] == [chosen(48)]
    assert merged["unseen"]["l2d"] == [chosen(48)]  # the ensemble, not the saved one-model entry
    assert merged["unseen"][ONE_MODEL] == [chosen(46)]  # the saved tremor row, under today's name
    assert merged["unseen"]["naive"] == [chosen(17)] and merged["unseen"]["preference"] == [chosen(44)]
    assert merged["familiar"] == {"l2d": [chosen(47)], "naive": [chosen(30)]}


def test_saved_results_of_other_seeds_another_config_or_unknown_rows_are_refused():
    saved = results({"Preference": 44}, {}, {})
    rows = ["Preference", ENSEMBLE]
    check_mergeable(saved, [0], {"seed": 0}, rows)
    with pytest.raises(SystemExit, match=r"saved results are for seeds \[0\], not \[0, 1, 2\]"):
        check_mergeable(saved, [0, 1, 2], {"seed": 0}, rows)
    with pytest.raises(SystemExit, match=r"another config \(seed differ\)"):
        check_mergeable(saved, [0], {"seed": 1}, rows)
    renamed = results({"Preference": 44, "+ tremor pairs (an older name)": 46}, {}, {})
    with pytest.raises(SystemExit, match=r"rows this table does not have: '\+ tremor pairs \(an older name\)'"):
        check_mergeable(renamed, [0], {"seed": 0}, rows)  # merging would silently drop it
