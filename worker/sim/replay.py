"""Replay of stored simulator states: proves a file's observations are what its states say.

Each stored state is restored in an environment built from the file's own `env_args`, reset to the demo's
model, and the observation computed there is compared with the stored one. This is how robomimic datasets are
checked and re-rendered; the same restore is what renders frames for Rerun later.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from worker.demofile import DemoFile, DemoFileError
from worker.sim.env import localise_model_xml, make_env_from_args, observation, restore_state

DEFAULT_TOLERANCE = 1e-6


@dataclass
class ReplayReport:
    demo: str
    steps: int
    max_error: dict[str, float]  # per obs key: the largest absolute difference over all steps
    tolerance: float
    success_at_end: bool

    @property
    def reproduced(self) -> bool:
        return all(error <= self.tolerance for error in self.max_error.values())


def replay_demos(path: str | os.PathLike, demos: Sequence[str], *,
                 tolerance: float = DEFAULT_TOLERANCE) -> Iterator[ReplayReport]:
    """Restore every stored state of each of `demos` in turn and compare the observation with the stored one.

    One environment replays them all: building it again for every demo cost more than a short demo's replay.
    The file is open only while a demo is read, never across a yield."""
    with DemoFile(path) as f:
        if f.env_args is None:
            raise DemoFileError(f"{path}: data has no env_args, so the environment cannot be rebuilt")
        env_args = f.env_args
    env = None
    try:
        for demo in demos:
            with DemoFile(path) as f:
                info = f.info(demo)
                states = f.states(demo)
                if states is None:
                    raise DemoFileError(f"{demo}: no states stored, nothing to replay")
                model_xml = f.model_file(demo)
                stored = {key: f.obs(demo, key) for key in info.obs}
            if env is None:
                env = make_env_from_args(env_args)
            yield _replay(env, demo, states, model_xml, stored, tolerance)
    finally:
        if env is not None:
            env.close()


def _replay(env: Any, demo: str, states: np.ndarray, model_xml: str | None, stored: dict[str, np.ndarray],
            tolerance: float) -> ReplayReport:
    if model_xml:
        env.reset_from_xml_string(localise_model_xml(model_xml))
    else:
        env.reset()
    errors: dict[str, float] = {}
    for t, state in enumerate(states):
        restore_state(env, state)
        now = observation(env)
        for key in stored.keys() & now.keys():  # keys Discern does not compute are not compared
            error = float(np.max(np.abs(now[key] - stored[key][t])))
            errors[key] = max(errors.get(key, 0.0), error)
    return ReplayReport(demo, len(states), errors, tolerance, bool(env._check_success()))
