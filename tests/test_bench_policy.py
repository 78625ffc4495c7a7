"""bench/policy.py's table: the mean success over seeds with each seed's count and Wilson interval, how many of
the chosen demos are good, rows not run said so, and the paper's figures only where the paper has a row."""

from __future__ import annotations

from bench.policy import markdown


def _row(selection: str, seed: int, successes: int, good: int, demos: int, task: str = "lift",
         episodes: int = 4) -> dict:
    return {"task": task, "seed": seed, "selection": selection, "demos": demos, "good": good,
            "successes": successes, "episodes": episodes, "success_rate": successes / episodes,
            "interval_95": [0.1, 0.9], "mean_length": 300.0, "final_loss": -1.5,
            "seconds": {"train": 10.0, "rollouts": 20.0}, "config": {"epochs": 5}}


def test_the_table_averages_seeds_and_keeps_each_seeds_count_and_interval() -> None:
    rows = [_row("all", 0, 2, 2, 6), _row("all", 1, 1, 2, 6), _row("oracle", 0, 4, 2, 2)]
    text = markdown(rows, {"lift": "python bench/policy.py --seeds 0 1"})
    lines = text.splitlines()
    assert "- lift: `python bench/policy.py --seeds 0 1`: 5 epochs of 100 steps (robomimic: 2000), 4 rollouts per " \
           "check, seeds 0, 1" in lines
    assert "| all candidates | 38 % (2/4 [10 %, 90 %]; 1/4 [10 %, 90 %]) | 2/6; 2/6 | — |" in lines
    assert "| oracle (the good ones) | 100 % (4/4 [10 %, 90 %]) | 2/2 | 0.46 |" in lines
    assert "| L2D top-K | not run |  | 0.44 |" in lines
    assert "| lift | 1 | all | 6 | 10 | 20 | 300 | -1.50 |" in lines


def test_each_task_has_its_own_command_and_budget_in_one_table() -> None:
    rows = [_row("all", 0, 2, 2, 6), _row("all", 0, 5, 3, 9, task="can", episodes=20)]
    text = markdown(rows, {"lift": "python bench/policy.py --tasks lift", "can": "python bench/policy.py --tasks can"})
    lines = text.splitlines()
    assert any(line.startswith("- lift: `python bench/policy.py --tasks lift`") and "4 rollouts" in line
               for line in lines)
    assert any(line.startswith("- can: `python bench/policy.py --tasks can`") and "20 rollouts" in line
               for line in lines)
    assert "| all candidates | 50 % (2/4 [10 %, 90 %]) | 2/6 | 25 % (5/20 [10 %, 90 %]) | 3/9 | — |" in lines


def test_tasks_keep_their_columns_whichever_run_measured_them_last() -> None:
    # a run of --tasks lift --keep-other-tasks puts the kept can rows first in the results
    rows = [_row("all", 0, 5, 3, 9, task="can", episodes=20), _row("all", 0, 2, 2, 6)]
    header = next(line for line in markdown(rows, {}).splitlines() if line.startswith("| selection"))
    assert header == ("| selection | lift: success | lift: good/chosen | can: success | can: good/chosen "
                      "| paper (Square) |")
