"""Demos as the method sees them, quality labels, and what every ranking method returns.

Labels are the user's words: `good`, `okay`, `bad`. robomimic's MH filter keys use `better` / `okay` /
`worse`; both spellings are read from a file's masks.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from worker.demofile import DemoFile, DemoFileError

LABELS = ("good", "okay", "bad")  # best first
RANK = {label: i for i, label in enumerate(LABELS)}  # 0 is best
# The quality filter keys and the label each stands for: the one table the CLI, the API and the UI read files by.
MASK_LABELS = {"better": "good", "okay": "okay", "worse": "bad", "good": "good", "bad": "bad"}
DEFAULT_OBS_KEYS = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos", "object")
# The task cues' names (cues.py computes them), here so that a config can be checked without loading scipy.
CUE_NAMES = ("length", "regrasps", "reach_backtrack", "carry_backtrack", "height_swings", "path_ratio", "long_stops",
             "sparc", "relifts", "stalls")


@dataclass
class Demo:
    """One demonstration: its observation arrays over time, actions, and (if known) its quality label."""

    name: str
    obs: dict[str, np.ndarray]
    actions: np.ndarray
    label: str | None = None

    @property
    def length(self) -> int:
        return len(self.actions)

    def non_finite_keys(self, keys: Sequence[str] | None = None) -> list[str]:
        """The obs keys (of `keys`, else all) whose numbers hold a NaN or an infinity: a gap in a recording."""
        arrays = {key: np.asarray(self.obs[key]) for key in (self.obs if keys is None else keys)}
        return [key for key, values in arrays.items() if values.dtype.kind in "fc" and not np.isfinite(values).all()]


@dataclass(frozen=True)
class DemoScore:
    """A method's verdict on one demo. Higher `score` is better."""

    demo: str
    score: float
    fraction_good: float | None = None  # share of segments the GMM assigns to `good` (L2D)
    label: str | None = None  # predicted label, where the method predicts one
    tiebreak: float = 0.0  # orders demos of equal score (L2D: the mean critic score, or the share of good)
    mean_critic: float | None = None  # mean critic score of the demo's segments (L2D)


@dataclass
class SegmentScores:
    """One demo's score timeline: segment [start, end) frames, critic score and GMM label per segment."""

    demo: str
    starts: np.ndarray
    ends: np.ndarray
    critic: np.ndarray
    labels: list[str]


@dataclass(frozen=True)
class Scored:
    """What `rank` returns: each demo's score and, where the method scores segments (L2D and the preference
    baseline), each demo's timeline, from one pass, so a caller that stores both runs the critic once."""

    scores: list[DemoScore]
    timelines: list[SegmentScores] = field(default_factory=list)


@dataclass
class Ranking:
    """Scores of a set of demos, best first, and the top-K selection."""

    method: str
    scores: list[DemoScore]
    selected: list[str] = field(default_factory=list)

    @classmethod
    def from_scores(cls, method: str, scores: Sequence[DemoScore], top_k: int | None = None) -> Ranking:
        # Ties on score fall to `tiebreak`, then keep the given order (sorted is stable): reproducible.
        ordered = sorted(scores, key=lambda s: (-s.score, -s.tiebreak))
        k = len(ordered) if top_k is None else min(top_k, len(ordered))
        return cls(method, ordered, [s.demo for s in ordered[:k]])

    def to_json(self) -> dict:
        return {
            "method": self.method,
            "ranking": [
                {"demo": s.demo, "score": s.score, "fraction_good": s.fraction_good, "label": s.label}
                for s in self.scores
            ],
            "selected": self.selected,
        }


def labels_from_masks(masks: Mapping[str, Sequence[str]]) -> dict[str, str]:
    """Per-demo labels from quality filter keys (`better`/`okay`/`worse` or `good`/`okay`/`bad`).

    A demo under two different quality keys is an error: the file contradicts itself.
    """
    labels: dict[str, str] = {}
    for key, label in MASK_LABELS.items():
        for demo in masks.get(key, ()):
            if labels.get(demo, label) != label:
                raise DemoFileError(f"{demo} is in two quality filter keys ({labels[demo]} and {label})")
            labels[demo] = label
    return labels


def operators_from_masks(masks: Mapping[str, Sequence[str]]) -> dict[str, str]:
    """Each demo's operator, from robomimic MH's per-operator filter keys (`better_operator_1`, ...; not their
    `_train`/`_valid` halves)."""
    return {demo: key for key, demos in masks.items() if is_operator_key(key) for demo in demos}


def is_operator_key(key: str) -> bool:
    """Whether `key` names one operator's demos: a quality level, `_operator_`, a number."""
    head, _, tail = key.partition("_operator_")
    return head in ("better", "okay", "worse") and tail.isdigit()


def load_demos(
    path: str | os.PathLike,
    *,
    filter_key: str | None = None,
    demos: Sequence[str] | None = None,
    obs_keys: Sequence[str] = DEFAULT_OBS_KEYS,
    labels: Mapping[str, str] | None = None,
) -> list[Demo]:
    """Read demos (all, those of a filter key, or a list) with the chosen obs keys; labels attached if given."""
    with DemoFile(path) as f:
        if filter_key is not None and demos is not None:
            raise ValueError("give a filter key or a demo list, not both")
        names = f.mask(filter_key) if filter_key is not None else list(demos or f.demo_names)
        if not names:
            raise DemoFileError(f"filter key {filter_key!r} names no demos")
        available = f.obs_keys()
        missing = [key for key in obs_keys if key not in available]
        if missing:
            raise DemoFileError(
                f"obs keys {', '.join(missing)} are not in the file; it has: {', '.join(sorted(available))}"
            )
        labels = labels or {}
        return [
            Demo(name, f.obs_dict(name, obs_keys), f.actions(name), labels.get(name)) for name in names
        ]


class NotEnoughLabels(ValueError):
    """The labeled demos cannot train a quality model; the message says what is missing.

    Here, beside the demos and away from torch, so the API can check a job's labels without importing torch.
    """


def labels_of(demos: Sequence[Demo]) -> dict[str, str | None]:
    """Each demo's label by its name: what `check_labels` judges."""
    return {demo.name: demo.label for demo in demos}


def known_labels(demos: Sequence[Demo]) -> list[str]:
    """The labels of demos that must all have one (the training set, after `check_labels`), in their order."""
    labels = []
    for demo in demos:
        if demo.label is None:
            raise NotEnoughLabels(f"{demo.name} has no quality label")
        labels.append(demo.label)
    return labels


def check_labels(labels: Mapping[str, str | None], min_per_level: int) -> dict[str, int]:
    """Counts per label of the demos named in `labels` (demo name -> label); NotEnoughLabels unless two levels
    have at least `min_per_level` demos each. It takes labels, not demos, so the API checks a job's label
    snapshot by the same rule before any demo is loaded."""
    counts = {label: 0 for label in RANK}
    for name, label in labels.items():
        if label not in RANK:
            raise NotEnoughLabels(f"{name} has no quality label (got {label!r})")
        counts[label] += 1
    usable = {label: n for label, n in counts.items() if n > 0}
    if len(usable) < 2:
        have = ", ".join(f"{n} {label}" for label, n in usable.items()) or "none"
        raise NotEnoughLabels(f"need labeled demos of at least two quality levels; have {have}")
    short = {label: n for label, n in usable.items() if n < min_per_level}
    if short:
        raise NotEnoughLabels(
            f"need at least {min_per_level} demos per labeled level; have "
            + ", ".join(f"{n} {label}" for label, n in short.items())
        )
    return usable


ProgressFn = Callable[[float, str], None]  # (fraction done 0..1, message)


class RankingMethod(Protocol):
    """What L2D and every baseline offer: fit on labeled demos, score any demos (higher is better); `rank`
    gives the scores with the timelines behind them, `score` the scores alone."""

    name: str

    def fit(self, labeled: Sequence[Demo], *, progress: ProgressFn | None = None) -> object: ...

    def score(self, demos: Sequence[Demo]) -> list[DemoScore]: ...

    def rank(self, demos: Sequence[Demo]) -> Scored: ...


class WholeDemoScores:
    """For methods that judge each demo whole: no segments, so `rank` is their scores without timelines."""

    def score(self, demos: Sequence[Demo]) -> list[DemoScore]:
        raise NotImplementedError

    def rank(self, demos: Sequence[Demo]) -> Scored:
        return Scored(self.score(demos))
