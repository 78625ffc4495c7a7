"""How well a dataset's labelers agree: Cohen's kappa per pair, Fleiss' kappa for all, the demos they disagree on.

Kappa is agreement corrected for chance: 1 is perfect, 0 what labelers guessing with the same label shares would
reach. Cohen's comes from scikit-learn (already a dependency); Fleiss' is its short textbook formula (Fleiss 1971),
not worth a new dependency. Each labeler's label is theirs (`server.labeler_labels.by_labeler`).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from itertools import combinations

import numpy as np
from sklearn.metrics import cohen_kappa_score
from sqlalchemy import select
from sqlalchemy.orm import Session

from server.datasets.service import get_dataset
from server.labeler_labels import by_labeler, consensus_of
from server.models import IndexedDemo, Label
from worker.demofile import demo_sort_key

LEVELS = [label.value for label in Label]


@dataclass
class Pair:
    labelers: tuple[str, str]
    demos: int
    agreement: float | None
    cohen_kappa: float | None


@dataclass
class Agreement:
    labelers: dict[str, int]  # name -> demos labeled
    pairs: list[Pair]
    group: tuple[list[str], int, float | None] | None  # labelers, demos all labeled, Fleiss' kappa
    rule: str
    training_demos: int
    disagreements: list[tuple[str, dict[str, Label], Label | None]]  # demo, labels, consensus


def _finite(value: float) -> float | None:
    return None if math.isnan(value) else round(float(value), 6)


def cohen_kappa(a: list[str], b: list[str]) -> float | None:
    """Cohen's kappa of two labelers over the same demos; None when chance agreement is already total."""
    if len(a) < 2 or len(set(a) | set(b)) < 2:
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # 0/0 when both used one label: NaN, reported as None
        return _finite(cohen_kappa_score(a, b, labels=LEVELS))


def fleiss_kappa(rows: list[list[str]]) -> float | None:
    """Fleiss' kappa: each row one demo's labels, every row from the same number (two or more) of labelers."""
    if len(rows) < 2 or len(rows[0]) < 2:
        return None
    raters = len(rows[0])
    counts = np.array([[row.count(level) for level in LEVELS] for row in rows], dtype=float)
    shares = counts.sum(axis=0) / counts.sum()
    per_demo = ((counts ** 2).sum(axis=1) - raters) / (raters * (raters - 1))
    chance = float((shares ** 2).sum())
    if chance >= 1.0:
        return None
    return _finite((float(per_demo.mean()) - chance) / (1.0 - chance))


def agreement(session: Session, dataset_id: int) -> Agreement:
    dataset = get_dataset(session, dataset_id)
    labels = by_labeler(session, dataset_id)
    names = sorted({labeler for given in labels.values() for labeler in given})
    labeled = {name: sum(name in given for given in labels.values()) for name in names}
    pairs = []
    for a, b in combinations(names, 2):
        both = [(given[a].value, given[b].value) for given in labels.values() if a in given and b in given]
        pairs.append(Pair((a, b), len(both), round(sum(x == y for x, y in both) / len(both), 6) if both else None,
                          cohen_kappa([x for x, _ in both], [y for _, y in both])))
    group = None
    if len(names) >= 2:
        rows = [[given[n].value for n in names] for given in labels.values() if len(given) == len(names)]
        group = (names, len(rows), fleiss_kappa(rows))
    rule = dataset.label_consensus
    disagreeing = sorted((demo for demo, given in labels.items() if len(set(given.values())) > 1), key=demo_sort_key)
    if rule == "latest":  # the demo's own label column: the latest act of anyone
        current = dict(session.execute(select(IndexedDemo.name, IndexedDemo.label).where(
            IndexedDemo.dataset_id == dataset_id, IndexedDemo.label.is_not(None))).all())
        training = len(current)  # every labeled demo
        chosen = {demo: current.get(demo) for demo in disagreeing}
    else:
        training = sum(consensus_of(given, rule) is not None for given in labels.values())
        chosen = {demo: consensus_of(labels[demo], rule) for demo in disagreeing}
    return Agreement(labeled, pairs, group, rule, training, [(d, labels[d], chosen[d]) for d in disagreeing])
