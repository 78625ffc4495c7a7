"""Replay of stored simulator states: proves a file's observations are what its states say.

Each stored state is restored in a fresh environment built from the file's own `env_args` and model, and the
observation computed there is compared with the stored one. This is how robomimic datasets are checked and
re-rendered; the same restore is what renders frames for Rerun later.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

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


def replay_states(path: str | os.PathLike, demo: str, *, tolerance: float = DEFAULT_TOLERANCE) -> ReplayReport:
    """Restore every stored state of `demo` and compare the observation with the stored one."""
    with DemoFile(path) as f:
        if f.env_args is None:
            raise DemoFileError(f"{path}: data has no env_args, so the environment cannot be rebuilt")
        info = f.info(demo)
        states = f.states(demo)
        if states is None:
            raise DemoFileError(f"{demo}: no states stored, nothing to replay")
        model_xml = f.model_file(demo)
        stored = {key: f.obs(demo, key) for key in info.obs}
        env = make_env_from_args(f.env_args)
    try:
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
        success = bool(env._check_success())
    finally:
        env.close()
    return ReplayReport(demo, len(states), errors, tolerance, success)
