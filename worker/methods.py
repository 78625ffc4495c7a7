"""Every ranking method by the name the CLI and the benchmarks use, built from one config.

The method classes (and torch with them) are imported only when one is made: the CLI reads the names at
every start, and torch alone takes seconds to import.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

from worker.l2d.config import L2DConfig
from worker.l2d.data import Demo, DemoScore, ProgressFn, RankingMethod

if TYPE_CHECKING:
    from worker.l2d.pipeline import L2D

METHODS = ("l2d", "preference", "contrastive", "length", "action_variance", "naive", "oracle",
           "sparc", "jerk", "psd")
# Methods whose trained state can be saved with `fit --out` and used later by `rank --model`.
SAVABLE = ("l2d", "preference")
# Methods that learn nothing from labels, so they rank a dataset no one has labeled yet: the smoothness rivals
# (worker/baselines/smoothness.py) and the two one-number heuristics. Not naive (a random order ranks nothing)
# nor the oracle (it reads the true labels). The first is the default of a suggested order.
LABEL_FREE = ("sparc", "jerk", "psd", "length", "action_variance")


def savable_class(name: str) -> type[L2D]:
    """The class that saves and loads models of method `name`."""
    if name == "l2d":
        from worker.l2d.pipeline import L2D

        return L2D
    if name == "preference":
        from worker.baselines.neural import PreferenceRanker

        return PreferenceRanker
    raise ValueError(f"method {name!r} keeps no saved model; these do: {', '.join(SAVABLE)}")


@dataclass(frozen=True)
class FitThenScore:
    """A fresh model of savable `method` fitted on some demos, scoring others: one fold of the label check
    (`worker.l2d.agreement.cross_validate`). A class, not a closure, so it pickles into a fold's own process."""

    method: str
    config: L2DConfig

    def __call__(self, train: list[Demo], test: list[Demo], progress: ProgressFn) -> list[DemoScore]:
        model = savable_class(self.method)(self.config)
        model.fit(train, progress=progress)
        return model.score(test)


def load_saved_model(directory, device: str | None = None):
    """A saved model of any savable method (L2D or the preference baseline), by the method its model.json names.

    The registry, not L2D, knows the savable classes: L2D loading its subclasses would import them back."""
    from worker.l2d.pipeline import L2D

    return savable_class(L2D.read_meta(directory).get("method")).load(directory, device=device)


def make_method(name: str, config: L2DConfig | None = None, *, control_rate_hz: float | None = None
                ) -> RankingMethod:
    """The method `name`; `control_rate_hz` (the file's, for the smoothness methods) defaults to robomimic's."""
    config = config or L2DConfig()
    if name in ("sparc", "jerk", "psd"):
        from worker.baselines.smoothness import CONTROL_RATE_HZ, SMOOTHNESS_METHODS

        return SMOOTHNESS_METHODS[name](control_rate_hz=control_rate_hz or CONTROL_RATE_HZ)
    if name in SAVABLE:
        return savable_class(name)(config)
    if name == "contrastive":
        from worker.baselines.neural import ContrastiveRanker

        return ContrastiveRanker(config)
    from worker.baselines.simple import ActionVarianceRanker, EpisodeLengthRanker, NaiveRanker, OracleRanker

    if name == "length":
        return EpisodeLengthRanker()
    if name == "action_variance":
        return ActionVarianceRanker()
    if name == "naive":
        return NaiveRanker(config.seed)
    if name == "oracle":
        return OracleRanker(config.seed)
    raise ValueError(f"unknown method {name!r}; choose one of: {', '.join(METHODS)}")


def obs_keys_of(method: RankingMethod) -> tuple[str, ...]:
    """The obs keys to load for `method.score`: its config's for the learned methods, else the ones it names
    (none for the heuristics that read only actions or lengths)."""
    config = getattr(method, "config", None)
    return tuple(config.obs_keys) if config is not None else tuple(getattr(method, "obs_keys", ()))


def score_each(method: RankingMethod, demos: Sequence[Demo], skipped: dict[str, str]) -> list[DemoScore]:
    """Score the demos one at a time, for methods that judge each demo alone (the label-free ones): a demo it
    cannot score (too short, a key missing) goes into `skipped` with the reason instead of failing them all."""
    scores: list[DemoScore] = []
    for demo in demos:
        try:
            [found] = method.score([demo])
        except ValueError as exc:
            skipped[demo.name] = str(exc)
            continue
        if math.isfinite(found.score):
            scores.append(found)
        else:  # positions near the float limit overflow a derivative: no number to rank by, nor to send as JSON
            skipped[demo.name] = f"{demo.name}: {method.name} gives no finite score ({found.score})"
    return scores
