"""A suggested order of a dataset's demos from a label-free method: something to go by before any label exists.

Reads the stored file one demo at a time through `DemoFile` (only the obs keys the method names, and the
actions), so memory holds one demo however large the dataset; the caller bounds the total it may read.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

from worker.baselines.smoothness import file_control_rate
from worker.demofile import DemoFile
from worker.l2d.data import Demo, DemoScore, Ranking
from worker.methods import LABEL_FREE, make_method, obs_keys_of, score_each

DESCRIPTIONS = {
    "sparc": "smoothest end-effector motion first (spectral arc length of its speed), no labels needed",
    "jerk": "least end-effector jerk first (mean third derivative of its position), no labels needed",
    "psd": "least high-frequency end-effector jitter first (velocity power above 3 Hz), no labels needed",
    "length": "shortest demos first, no labels needed",
    "action_variance": "steadiest actions first (least action variance), no labels needed",
}
"""What each order means, in the words the UI shows beside it."""


@dataclass(frozen=True)
class SuggestedOrder:
    method: str
    scores: list[DemoScore]  # best first
    skipped: dict[str, str]  # demo -> why the method could not score it


def suggest_order(path: str | os.PathLike[str], method_name: str, demos: Sequence[str] | None = None
                  ) -> SuggestedOrder:
    """Score every demo (or those named) with the label-free method `method_name`, best first."""
    if method_name not in LABEL_FREE:
        raise ValueError(f"{method_name!r} is not a label-free method; these are: {', '.join(LABEL_FREE)}")
    scores: list[DemoScore] = []
    skipped: dict[str, str] = {}
    with DemoFile(path) as f:
        method = make_method(method_name, control_rate_hz=file_control_rate(f.env_args))
        keys = obs_keys_of(method)
        for name in f.demo_names if demos is None else demos:
            try:
                demo = Demo(name, f.obs_dict(name, keys), f.actions(name))
            except ValueError as exc:  # DemoFileError: this demo lacks the key, or is malformed
                skipped[name] = str(exc)
                continue
            scores.extend(score_each(method, [demo], skipped))
    return SuggestedOrder(method_name, Ranking.from_scores(method_name, scores).scores, skipped)
