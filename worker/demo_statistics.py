"""Simple per-demo statistics, and how well each one alone tells quality levels apart.

These are what an unsupervised filter would look at (episode length; action variance, the premise of ILEED).
If any of them alone separated good from bad demos, a dataset would be too easy to test Discern on, so the
generator's report and the benchmarks measure exactly that.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from sklearn.metrics import roc_auc_score

STATISTICS = ("length", "action_variance", "arm_action_variance", "path_length", "jerk", "idle_fraction",
              "gripper_switches")


def demo_statistics(actions: np.ndarray, eef_pos: np.ndarray) -> dict[str, float]:
    """The statistics of one demo from its (T, A) actions and (T, 3) end-effector positions."""
    steps = np.diff(eef_pos, axis=0)
    speed = np.linalg.norm(steps, axis=1)
    jerk = np.linalg.norm(np.diff(eef_pos, n=3, axis=0), axis=1) if len(eef_pos) > 3 else np.zeros(1)
    gripper = np.sign(actions[:, -1])
    return {
        "length": float(len(actions)),
        "action_variance": float(actions.var(axis=0).sum()),
        "arm_action_variance": float(actions[:, :-1].var(axis=0).sum()),
        "path_length": float(speed.sum()),
        "jerk": float(jerk.mean()),
        "idle_fraction": float((speed < 1e-3).mean()) if len(speed) else 0.0,
        "gripper_switches": float(np.count_nonzero(np.diff(gripper))),
    }


def separation(values: Sequence[float], positive: Sequence[bool]) -> float:
    """How well one number alone splits two groups: ROC-AUC folded to [0.5, 1] (either direction counts)."""
    positive = np.asarray(positive, dtype=bool)
    if positive.all() or not positive.any():
        raise ValueError("both groups need at least one demo")
    auc = float(roc_auc_score(positive, np.asarray(values, dtype=float)))
    return max(auc, 1.0 - auc)


@dataclass(frozen=True)
class SeparabilityRow:
    statistic: str
    better_vs_rest: float  # folded ROC-AUC: 0.5 is no information, 1.0 a perfect filter
    better_vs_worse: float
    within_level: float  # mean folded AUC between the two operators of one level
    level_means: dict[str, float]


def separability(stats: Sequence[Mapping[str, float]], operators: Sequence[str]) -> list[SeparabilityRow]:
    """For each statistic: separation between quality levels, and between operators of the same level.

    `operators[i]` is the operator of demo i, named like robomimic's filter keys (`better_operator_1`, ...).
    """
    quality = np.array([name.split("_operator_")[0] for name in operators])
    names = np.asarray(operators)
    rows = []
    for statistic in STATISTICS:
        values = np.array([s[statistic] for s in stats])
        pair = np.isin(quality, ["better", "worse"])
        within = []
        for level in ("better", "okay", "worse"):
            ops = sorted(set(names[quality == level]))
            if len(ops) == 2:
                mask = np.isin(names, ops)
                within.append(separation(values[mask], names[mask] == ops[0]))
        rows.append(SeparabilityRow(
            statistic=statistic,
            better_vs_rest=separation(values, quality == "better"),
            better_vs_worse=separation(values[pair], quality[pair] == "better"),
            within_level=float(np.mean(within)) if within else float("nan"),
            level_means={level: float(values[quality == level].mean()) for level in ("better", "okay", "worse")
                         if (quality == level).any()},
        ))
    return rows


def file_statistics(path) -> tuple[list[dict[str, float]], list[str]]:
    """Statistics of every demo of a robomimic file, with each demo's operator from its `*_operator_N` masks."""
    from worker.demofile import DemoFile
    from worker.l2d.data import operators_from_masks

    with DemoFile(path) as f:
        operator_of = operators_from_masks(f.masks)
        stats, operators = [], []
        for demo in f.demo_names:
            if demo not in operator_of:
                continue
            stats.append(demo_statistics(f.actions(demo), f.obs(demo, "robot0_eef_pos")))
            operators.append(operator_of[demo])
    return stats, operators
