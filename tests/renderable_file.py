"""A tiny robomimic file robosuite can render: a few short Lift demos of random arm motion, with states, model
XML and low-dim obs, made in a few seconds (the generated zoo's demos take minutes on two shared cores)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from worker.demofile import DemoWriter
from worker.sim.env import env_args_for, flat_state, make_env, observation


def write_renderable_file(path: Path, lengths: tuple[int, ...] = (12, 9), *, seed: int = 0,
                          model_xml: bool = True) -> Path:
    """Demos of `lengths` steps: the state, obs and a random action at each; `model_xml` False leaves it out."""
    rng = np.random.default_rng(seed)
    env = make_env("Lift")
    try:
        with DemoWriter(path, env_args_for("Lift")) as writer:
            for length in lengths:
                env.reset()
                xml = env.sim.model.get_xml()
                states, obs, actions = [], [], []
                for _ in range(length):
                    states.append(flat_state(env))
                    obs.append(observation(env))
                    action = rng.uniform(-1, 1, size=env.action_dim)
                    actions.append(action)
                    env.step(action)
                writer.add_demo({key: np.stack([o[key] for o in obs]) for key in obs[0]}, np.stack(actions),
                                rewards=np.zeros(length), dones=np.r_[np.zeros(length - 1), 1.0],
                                states=np.stack(states), model_file=xml if model_xml else None)
    finally:
        env.close()
    return path
