"""How well a method's scores or ranking agree with the true quality labels.

The paper judges filters two ways: by what ends up in the top-K selection (how many of the chosen demos are
`good`, Tables 2-3) and by how far apart the score distributions of the quality levels lie (the total
Wasserstein distance of Table 1). Both, plus ROC-AUC as a threshold-free summary, live here so every method
and benchmark table is measured the same way.
"""

from __future__ import annotations

import itertools
import math
from collections import Counter
from collections.abc import Mapping, Sequence

import numpy as np
from scipy.stats import wasserstein_distance
from sklearn.metrics import roc_auc_score

from worker.l2d.data import LABELS, DemoScore, Ranking

PAIRS = tuple(f"{a}/{b}" for a, b in itertools.combinations(LABELS, 2))  # good/okay, good/bad, okay/bad


def _label_of(demo: str, true_labels: Mapping[str, str]) -> str:
    """The true label of one demo; a missing or unknown one would silently skew every count, so it raises."""
    label = true_labels.get(demo)
    if label is None:
        raise ValueError(f"demo {demo!r} has no true label")
    if label not in LABELS:
        raise ValueError(f"demo {demo!r} has label {label!r}; expected one of {', '.join(LABELS)}")
    return label


def composition(selected: Sequence[str], true_labels: Mapping[str, str]) -> dict[str, int]:
    """How many good / okay / bad demos a selection holds (every label present, zero if none)."""
    duplicates = sorted(demo for demo, n in Counter(selected).items() if n > 1)
    if duplicates:
        raise ValueError(f"selection lists demos more than once: {', '.join(duplicates)}")
    counts = dict.fromkeys(LABELS, 0)
    for demo in selected:
        counts[_label_of(demo, true_labels)] += 1
    return counts


def _names(ranking: Ranking | Sequence[str]) -> list[str]:
    """Demo names best first, from a Ranking (its scores' order) or a plain list of names."""
    if isinstance(ranking, Ranking):
        return [s.demo for s in ranking.scores]
    return list(ranking)


def precision_at_k(
    ranking: Ranking | Sequence[str], true_labels: Mapping[str, str], k: int, positive: str = "good"
) -> float:
    """Share of the top k demos whose true label is `positive`.

    A Ranking is read in the order of its `scores` (best first). When k exceeds the ranking's length the
    whole ranking is used, so the denominator is the number of demos actually ranked, not k.
    """
    if k < 1:
        raise ValueError(f"k must be at least 1, got {k}")
    if positive not in LABELS:
        raise ValueError(f"positive label {positive!r} is not one of {', '.join(LABELS)}")
    top = _names(ranking)[:k]
    if not top:
        raise ValueError("the ranking is empty")
    return composition(top, true_labels)[positive] / len(top)


def _good_vs_rest(
    scores: Sequence[DemoScore], true_labels: Mapping[str, str]
) -> tuple[np.ndarray, np.ndarray]:
    is_good = np.array([_label_of(s.demo, true_labels) == "good" for s in scores], dtype=bool)
    return is_good, np.array([s.score for s in scores], dtype=float)


def roc_auc_good_vs_rest(scores: Sequence[DemoScore], true_labels: Mapping[str, str]) -> float:
    """Chance that a random good demo outscores a random okay-or-bad one (ties count half)."""
    is_good, values = _good_vs_rest(scores, true_labels)
    if is_good.all() or not is_good.any():
        raise ValueError("ROC-AUC needs at least one good and one okay-or-bad demo among the scores")
    return float(roc_auc_score(is_good, values))


def wasserstein_distances(scores_by_label: Mapping[str, Sequence[float]]) -> dict[str, float]:
    """Table 1 of the paper: Wasserstein distance between the score distributions of each pair of labels.

    All scores are pooled and z-scored (mean 0, population std 1) first, so methods whose scores live on
    different scales compare. Keys: "good/okay", "good/bad", "okay/bad" and "total" (their sum). A label
    that is absent or has no scores makes its pairs NaN, and "total" is then the sum of the pairs that are
    present (NaN if none is). Constant pooled scores carry no separation: every present pair is 0.
    """
    unknown = set(scores_by_label) - set(LABELS)
    if unknown:
        raise ValueError(f"unknown labels {', '.join(sorted(unknown))}; expected {', '.join(LABELS)}")
    groups = {
        label: np.asarray(values, dtype=float)
        for label, values in scores_by_label.items()
        if len(values) > 0
    }
    if not groups:
        raise ValueError("no scores given")
    pooled = np.concatenate(list(groups.values()))
    if not np.isfinite(pooled).all():
        raise ValueError("scores must be finite")
    mean, std = pooled.mean(), pooled.std()
    standardised = {label: (v - mean) / std if std > 0 else np.zeros_like(v) for label, v in groups.items()}

    result: dict[str, float] = {}
    for a, b in itertools.combinations(LABELS, 2):
        present = a in standardised and b in standardised
        result[f"{a}/{b}"] = (
            float(wasserstein_distance(standardised[a], standardised[b])) if present else math.nan
        )
    present_pairs = [result[p] for p in PAIRS if not math.isnan(result[p])]
    result["total"] = float(sum(present_pairs)) if present_pairs else math.nan
    return result


def summary(ranking: Ranking, true_labels: Mapping[str, str], k: int) -> dict:
    """One benchmark-table row: what the selection holds, precision@k and ROC-AUC.

    The selection is `ranking.selected`, or the top k when the ranking selected nothing. ROC-AUC is NaN
    (not an error) when the scored demos are all good or all not good, so a table can still be printed.
    """
    selected = ranking.selected or _names(ranking)[:k]
    is_good, _ = _good_vs_rest(ranking.scores, true_labels)
    one_class = is_good.all() or not is_good.any()
    return {
        "method": ranking.method,
        "k": k,
        "selected": len(selected),
        "composition": composition(selected, true_labels),
        "precision_at_k": precision_at_k(ranking, true_labels, k),
        "roc_auc": math.nan if one_class else roc_auc_good_vs_rest(ranking.scores, true_labels),
    }
