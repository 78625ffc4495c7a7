"""How well a ranking agrees with labels people gave: ROC-AUC (good against the rest) and precision at a cut,
each with a bootstrap interval.

A model cannot be judged on the demos it was fitted on, so the labelled demos are split into stratified folds
(`fold_splits`); each fold's demos are ranked by a model fitted on the other folds (`cross_validate`, which
takes the fitting as a function, so any method and budget can be judged, and can fit the folds side by side in
processes of their own, as the ensemble's members are). The figures are computed within each
fold and averaged, weighted by fold size: scores of models fitted on different folds need not share a scale,
so pooling them would judge the scales as much as the orders. The same figures judge a ranking against quality
masks a file carries (`agreement` over one group). The cut is a share of the demos ranked (the ranking's
default top K over its size), so a fold of 20 demos is cut at the same share as a ranking of 200.

The interval resamples each group's good demos and other demos separately (a stratified bootstrap, fixed
seed), so every resample can still be scored; it says how much the figure would move with other demos of the
same kinds, not how it would move with another training run.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import partial

import numpy as np
from sklearn.model_selection import StratifiedKFold

from worker.l2d.data import RANK, Demo, DemoScore, NotEnoughLabels, ProgressFn, check_labels
from worker.l2d.processes import run_side_by_side

POSITIVE = "good"
RESAMPLES = 1000
INTERVAL = 0.95

FitAndScore = Callable[[list[Demo], list[Demo], ProgressFn], list[DemoScore]]
"""(training demos, demos to score, progress) -> the scores of the demos to score."""


@dataclass(frozen=True)
class Figure:
    """One agreement figure: the estimate and its bootstrap interval."""

    value: float
    low: float
    high: float

    def to_json(self) -> dict[str, float]:
        return {"value": round(self.value, 4), "low": round(self.low, 4), "high": round(self.high, 4)}


@dataclass(frozen=True)
class Agreement:
    """A ranking's agreement with some labels: what was compared, and the two figures (None where a figure
    cannot be measured, `note` saying why)."""

    demos: int  # demos compared
    good: int  # of them labelled good
    groups: int  # folds (1 for a ranking against masks)
    cut_fraction: float  # precision is of the top cut_fraction of each group
    k: list[int]  # the cut in each group, in demos
    roc_auc: Figure | None
    precision_at_k: Figure | None
    note: str = ""

    def to_json(self) -> dict:
        return {"demos": self.demos, "good": self.good, "groups": self.groups,
                "cut_fraction": round(self.cut_fraction, 4), "k": self.k,
                "roc_auc": self.roc_auc.to_json() if self.roc_auc else None,
                "precision_at_k": self.precision_at_k.to_json() if self.precision_at_k else None,
                "interval": INTERVAL, "note": self.note}


def cut_of(size: int, cut_fraction: float) -> int:
    """The cut, in demos, of a group of `size` demos: the same share as the ranking's, at least one."""
    return max(1, min(size, round(cut_fraction * size)))


def _auc(good: np.ndarray, rest: np.ndarray) -> float:
    """The share of (good, other) pairs whose good demo scores higher, a tie counting a half (Mann-Whitney).

    Counted by binary search in the sorted others, O(n log n): the pairs themselves, a matrix of good x rest
    entries copied once per bootstrap draw, took minutes on a ranking of 9,000 demos (bench/api_load.py).
    """
    ordered = np.sort(rest)
    below = np.searchsorted(ordered, good, side="left")
    not_above = np.searchsorted(ordered, good, side="right")
    return float((below + not_above).sum() / (2 * len(good) * len(rest)))


def _precision(scores: np.ndarray, positive: np.ndarray, k: int) -> float:
    order = np.argsort(-scores, kind="stable")
    return float(positive[order[:k]].mean())


def agreement(groups: Sequence[tuple[Sequence[DemoScore], Mapping[str, str]]], cut_fraction: float, *,
              seed: int = 0, resamples: int = RESAMPLES) -> Agreement:
    """ROC-AUC of good against the rest and precision at `cut_fraction` of each group, averaged over the groups
    (weighted by size), with a stratified bootstrap interval. Each group is (scores, labels of those demos);
    a group without a good demo or without another one has no ROC-AUC and counts only for precision."""
    if not 0 < cut_fraction <= 1:
        raise ValueError(f"the cut must be a share of the demos in (0, 1], got {cut_fraction}")
    prepared = []
    for scores, labels in groups:
        missing = [s.demo for s in scores if s.demo not in labels]
        if missing:
            raise ValueError(f"no label for demos {', '.join(missing[:5])}")
        if scores:
            values = np.array([s.score for s in scores], dtype=float)
            positive = np.array([labels[s.demo] == POSITIVE for s in scores])
            prepared.append((values, positive, cut_of(len(values), cut_fraction)))
    if not prepared:
        raise ValueError("no demos to compare")
    demos = sum(len(v) for v, _, _ in prepared)
    good = int(sum(p.sum() for _, p, _ in prepared))
    ks = [k for _, _, k in prepared]
    scorable = [(v, p) for v, p, _ in prepared if 0 < p.sum() < len(p)]
    note = ""
    if good == 0:
        note = "no demo compared is labelled good"
    elif not scorable:
        note = "every demo compared is labelled good"

    rng = np.random.default_rng(seed)
    weights = np.array([len(v) for v, _ in scorable], dtype=float)
    split = [(v[p], v[~p]) for v, p in scorable]  # each group's good demos' scores and the others'
    roc = None
    if split:
        point = float(np.average([_auc(ones, others) for ones, others in split], weights=weights))
        draws = np.zeros(resamples)
        for (ones, others), w in zip(split, weights):
            rows = rng.integers(0, len(ones), size=(resamples, len(ones)))
            cols = rng.integers(0, len(others), size=(resamples, len(others)))
            draws += w * np.array([_auc(ones[r], others[c]) for r, c in zip(rows, cols)])
        roc = _figure(point, draws / weights.sum())

    precision = None
    if good:
        sizes = np.array([len(v) for v, _, _ in prepared], dtype=float)
        point = float(np.average([_precision(v, p, k) for v, p, k in prepared], weights=sizes))
        draws = np.zeros(resamples)
        for (v, p, k), w in zip(prepared, sizes):
            good_at, rest_at = np.flatnonzero(p), np.flatnonzero(~p)
            for i in range(resamples):
                picked = np.concatenate([rng.choice(good_at, len(good_at)) if len(good_at) else good_at,
                                         rng.choice(rest_at, len(rest_at)) if len(rest_at) else rest_at])
                draws[i] += w * _precision(v[picked], p[picked], k)
        precision = _figure(point, draws / sizes.sum())
    return Agreement(demos, good, len(prepared), cut_fraction, ks, roc, precision, note)


def _figure(point: float, draws: np.ndarray) -> Figure:
    tail = (1 - INTERVAL) / 2
    low, high = np.quantile(draws, [tail, 1 - tail])
    return Figure(point, float(min(low, point)), float(max(high, point)))


def fold_splits(labels: Mapping[str, str], folds: int, *, min_per_level: int, seed: int
                ) -> list[tuple[list[str], list[str]]]:
    """Stratified folds of the labelled demos: (training names, held-out names) each, every training part
    passing the label rule (`check_labels`); NotEnoughLabels saying why when the labels cannot be split so."""
    if folds < 2:
        raise ValueError(f"cross-validation needs at least 2 folds, got {folds}")
    names = sorted(labels)
    levels = np.array([RANK[labels[n]] for n in names])
    counts = {label: int((levels == RANK[label]).sum()) for label in set(labels.values())}
    smallest = min(counts.values()) if counts else 0
    if smallest < folds:
        raise NotEnoughLabels(f"{folds} folds need at least {folds} demos of every label used; the fewest are "
                              f"{smallest} ({', '.join(f'{n} {label}' for label, n in sorted(counts.items()))})")
    splitter = StratifiedKFold(n_splits=folds, shuffle=True, random_state=seed)
    splits = []
    for train, test in splitter.split(np.zeros(len(names)), levels):
        train_names = [names[i] for i in train]
        try:
            check_labels({n: labels[n] for n in train_names}, min_per_level)
        except NotEnoughLabels as exc:
            raise NotEnoughLabels(f"a training part of {folds} folds has too few labels: {exc}") from None
        splits.append((train_names, [names[i] for i in test]))
    return splits


def _fit_fold(fold: tuple[FitAndScore, list[Demo], list[Demo]], progress: ProgressFn) -> list[DemoScore]:
    """One fold in a process of its own (`processes.run_side_by_side`): fit on its training part, score the rest."""
    fit_and_score, train, test = fold
    return fit_and_score(train, test, progress)


def cross_validate(labeled: Sequence[Demo], fit_and_score: FitAndScore, *, folds: int, min_per_level: int,
                   seed: int, progress: ProgressFn | None = None, processes: int = 1
                   ) -> list[tuple[list[DemoScore], dict[str, str]]]:
    """Each fold's held-out demos scored by a model fitted on the other folds, with their labels: the groups
    `agreement` takes. Raises NotEnoughLabels when the labels cannot be split into `folds` (fold_splits).

    With `processes` above 1 the folds are fitted side by side in processes of their own (`processes_at_once`
    says how many suit a device), so `fit_and_score` must be picklable; each fold's fit is what it would be
    here, so the groups are the same."""
    by_name = {d.name: d for d in labeled}
    labels = {d.name: d.label for d in labeled if d.label is not None}
    splits = fold_splits(labels, folds, min_per_level=min_per_level, seed=seed)
    parts = [([by_name[n] for n in train], [by_name[n] for n in test]) for train, test in splits]
    done = [0.0] * len(splits)

    def fold_progress(i: int, fraction: float, message: str) -> None:
        done[i] = fraction
        if progress:
            progress(sum(done) / len(splits), f"agreement fold {i + 1} of {len(splits)}: {message}")

    if processes > 1:
        scores = run_side_by_side(_fit_fold, [(fit_and_score, train, test) for train, test in parts],
                                  min(processes, len(parts)), fold_progress, what="label check fold")
    else:
        scores = []
        for i, (train, test) in enumerate(parts):
            scores.append(fit_and_score(train, test, partial(fold_progress, i)))
            done[i] = 1.0
    if progress:
        progress(1.0, f"agreement: {len(splits)} folds fitted")
    return [(fold, {n: labels[n] for n in test}) for fold, (_, test) in zip(scores, splits, strict=True)]
