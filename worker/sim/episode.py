"""One demonstration attempt: an operator's script run against the simulator, recorded the way robomimic does."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from worker.sim.demonstrator import Demonstrator
from worker.sim.env import OBS_KEYS, flat_state, observation, seed_everything
from worker.sim.operators import OperatorStyle
from worker.sim.tasks import Task

# Steps an operator waits after finishing the script for the success to register (a dropped nut to settle).
SETTLE_AFTER_SCRIPT = 40


@dataclass
class Episode:
    """A recorded attempt. `obs[k][t]` and `states[t]` are what the operator saw before `actions[t]`."""

    operator: str
    seed: int
    success: bool
    obs: dict[str, np.ndarray]
    actions: np.ndarray
    rewards: np.ndarray
    dones: np.ndarray
    states: np.ndarray
    style: dict = field(default_factory=dict)  # the operator as they were on this episode (OperatorStyle.to_json)
    faults: list[dict] = field(default_factory=list)  # the quality faults made, each with its first step

    @property
    def length(self) -> int:
        return len(self.actions)


def run_episode(env, task: Task, operator: OperatorStyle, seed: int) -> Episode:
    """Reset the env for `seed`, let the operator perform the task, and record everything."""
    rng = seed_everything(seed)
    env.reset()
    style = operator.for_episode(rng)
    hand = Demonstrator(env, style, rng)
    script = task.script(hand, env)
    obs_log: dict[str, list[np.ndarray]] = {key: [] for key in OBS_KEYS}
    actions, rewards, states = [], [], []
    succeeded_for = -1
    hold = None
    for _ in range(task.horizon):
        # mj_step leaves positions one substep behind qpos; recompute them so each stored observation is
        # exactly what its stored state gives (as robomimic's states-to-obs conversion makes them).
        env.sim.forward()
        for key, value in observation(env).items():
            obs_log[key].append(value)
        states.append(flat_state(env))
        try:
            action = next(script)
        except StopIteration:  # the script is done; keep still a moment for the success to register
            if hold is None:
                hold = hand.hold(SETTLE_AFTER_SCRIPT, grip=-1.0)
            action = next(hold, None)
            if action is None:
                break
        env.step(action)
        actions.append(action)
        success = bool(env._check_success())
        rewards.append(float(success))
        succeeded_for = succeeded_for + 1 if success else -1
        if succeeded_for >= style.linger_steps:
            break
    success = succeeded_for >= 0
    dones = np.zeros(len(actions), dtype=np.int64)
    dones[-1] = 1
    return Episode(
        operator=operator.name,
        seed=seed,
        success=success,
        obs={key: np.asarray(values) for key, values in obs_log.items()},
        actions=np.asarray(actions, dtype=np.float64),
        rewards=np.asarray(rewards, dtype=np.float64),
        dones=dones,
        states=np.asarray(states),
        style=style.to_json(),
        faults=list(hand.faults),
    )
