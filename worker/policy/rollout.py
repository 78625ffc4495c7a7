"""Rollouts of a saved policy in robosuite, from a file's own `env_args`, in spawned worker processes.

Episode i starts from seed `episode_seed(seed, i)`: robosuite 1.5.1 draws object placements from the global
`np.random`, so it and torch's generator (the policy's mixture draws) are seeded at every reset. What it draws
when the environment is built (Lift's cube size, kept across resets without `hard_reset`, as robomimic's files
have it) is seeded by the evaluation's seed, so every worker builds the same scene, and an episode's outcome is
the same whichever process runs it, whatever ran there before, and from one evaluation to the next. Success is
the env's own `_check_success()`; an episode ends at its first success (robomimic's `terminate_on_success`) or at
the horizon.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections.abc import Callable, Mapping
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from worker.demofile import DemoFile
from worker.sim.env import OBS_KEYS, ROBOSUITE_ENV_TYPE

ProgressFn = Callable[[float, str], None]


@dataclass(frozen=True)
class EpisodeResult:
    index: int
    seed: int
    success: bool
    length: int  # steps taken: up to the first success, else the horizon
    # where asked (`evaluate_policy(record=...)`): the simulator state before each step and after the last, as a
    # file's `states` hold them, and the model XML, so the episode can be filmed afterwards (worker/policy/check.py)
    states: np.ndarray | None = field(default=None, compare=False, repr=False)
    model_xml: str | None = field(default=None, compare=False, repr=False)


@dataclass
class RolloutReport:
    episodes: list[EpisodeResult]
    horizon: int
    seconds: float
    interval: tuple[float, float] = field(init=False)

    def __post_init__(self) -> None:
        self.interval = wilson_interval(self.successes, len(self.episodes))

    @property
    def successes(self) -> int:
        return sum(e.success for e in self.episodes)

    @property
    def success_rate(self) -> float:
        return self.successes / len(self.episodes)

    @property
    def mean_length(self) -> float:
        return float(np.mean([e.length for e in self.episodes]))

    def to_json(self) -> dict[str, Any]:
        return {"episodes": len(self.episodes), "successes": self.successes, "success_rate": self.success_rate,
                "interval_95": list(self.interval), "mean_length": self.mean_length, "horizon": self.horizon,
                "seconds": self.seconds,
                "per_episode": [{"seed": e.seed, "success": e.success, "length": e.length} for e in self.episodes]}


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """The Wilson score interval of a success rate (scipy's binomtest), honest at rates near 0 or 1."""
    from scipy.stats import binomtest

    if trials < 1:
        raise ValueError("a success rate needs at least one episode")
    ci = binomtest(successes, trials).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


# The index whose seed builds the scene: apart from every episode's, whose indices are below the episodes run.
SCENE_DRAW = 0x5CE4E


def episode_seed(seed: int, index: int) -> int:
    """Independent, reproducible seeds per (evaluation seed, episode)."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1, dtype=np.uint32)[0])


def read_env_args(path: str | os.PathLike) -> dict[str, Any]:
    """A file's `env_args`, checked to describe a robosuite environment; ValueError naming what is missing."""
    with DemoFile(path) as f:
        env_args = f.env_args
    if env_args is None:
        raise ValueError(f"{path}: data has no env_args, so there is no environment to roll a policy out in")
    return env_args


def _check_env_args(env_args: Mapping[str, Any]) -> None:
    if env_args.get("type", ROBOSUITE_ENV_TYPE) != ROBOSUITE_ENV_TYPE:
        raise ValueError(f"env_args type {env_args.get('type')!r} is not a robosuite environment")
    name = env_args.get("env_name")
    if not (isinstance(name, str) and name):
        raise ValueError("env_args names no env_name")


def rollout_horizon(env_args: Mapping[str, Any], horizon: int | None) -> int:
    """The given horizon, else the `horizon` of the file's env_kwargs; ValueError when neither says."""
    if horizon is None:
        horizon = (env_args.get("env_kwargs") or {}).get("horizon")
        if horizon is None:
            raise ValueError("the file's env_args set no horizon; give one (robomimic uses 400 to 700 for MH tasks)")
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
        raise ValueError(f"the horizon must be a positive number of steps, got {horizon!r}")
    return horizon


# -- worker processes: each loads the policy and builds one env, once
_policy: Any = None
_env: Any = None


def _start_worker(policy_dir: str, env_args: dict[str, Any], device: str, seed: int) -> None:
    global _policy, _env
    import torch

    from worker.policy.trainer import BCRNNPolicy
    from worker.sim.env import make_env_from_args

    torch.set_num_threads(1)  # one process a core
    _policy = BCRNNPolicy.load(policy_dir, device=device)
    _env = make_env_from_args(env_args, seed=seed)  # every worker builds the same scene
    if _env.action_dim != _policy.action_dim:
        raise ValueError(f"the environment takes {_env.action_dim} action values; the policy gives "
                         f"{_policy.action_dim}")


def _run_episode(index: int, seed: int, horizon: int, record: bool = False) -> EpisodeResult:
    import torch

    from worker.sim.env import flat_state, observation, seed_everything

    seed_everything(seed)
    torch.manual_seed(seed)
    _env.reset()
    _policy.reset()
    states: list[np.ndarray] = []
    success, length = False, horizon
    for step in range(1, horizon + 1):
        _env.sim.forward()  # positions as the stored observations have them (worker/sim/episode.py)
        if record:
            states.append(flat_state(_env))
        _env.step(_policy.act(observation(_env)))
        if bool(_env._check_success()):
            success, length = True, step
            break
    if not record:
        return EpisodeResult(index, seed, success, length)
    _env.sim.forward()
    states.append(flat_state(_env))
    return EpisodeResult(index, seed, success, length, np.stack(states), _env.sim.model.get_xml())


def _report(progress: ProgressFn | None, results: list[EpisodeResult], episodes: int) -> None:
    if progress:
        won = sum(r.success for r in results)
        progress(len(results) / episodes, f"rollout {len(results)}/{episodes}: {won} succeeded")


def _in_this_process(policy_dir: str, env_args: dict[str, Any], device: str, build_seed: int, seeds: list[int],
                     horizon: int, record: int, progress: ProgressFn | None) -> list[EpisodeResult]:
    """The episodes one after another here, with the worker's env and policy, torch's threads restored after."""
    global _policy, _env
    import torch

    threads = torch.get_num_threads()
    try:
        _start_worker(policy_dir, env_args, device, build_seed)
        results: list[EpisodeResult] = []
        for i, seed in enumerate(seeds):
            results.append(_run_episode(i, seed, horizon, i < record))
            _report(progress, results, len(seeds))
        return results
    finally:
        if _env is not None:
            _env.close()
        _policy = _env = None
        torch.set_num_threads(threads)


def evaluate_policy(policy_dir: str | os.PathLike, env_args: Mapping[str, Any], *, episodes: int, seed: int = 0,
                    horizon: int | None = None, workers: int = 2, device: str = "cpu", record: int = 0,
                    progress: ProgressFn | None = None) -> RolloutReport:
    """Roll the saved policy out for `episodes` seeded episodes in `workers` spawned processes.

    The results are in episode order and do not depend on `workers`; `workers=0` runs them in this process
    (for a caller that may not start processes, such as a daemonic one). The first `record` episodes keep their
    simulator states and model XML, to be filmed. An exception raised by `progress` (a cancelled job) stops the
    evaluation once the episodes under way finish.
    """
    from worker.policy.trainer import BCRNNPolicy

    if episodes < 1:
        raise ValueError("episodes must be at least 1")
    if workers < 0:
        raise ValueError("workers must be 0 (this process) or more")
    _check_env_args(env_args)
    steps = rollout_horizon(env_args, horizon)
    policy = BCRNNPolicy.load(policy_dir, device="cpu")  # fails here, not in a worker, on a bad directory
    unknown = [key for key in policy.config.obs_keys if key not in OBS_KEYS]
    if unknown:
        raise ValueError(f"the policy reads obs {', '.join(unknown)}, which rollouts do not compute "
                         f"(they give {', '.join(OBS_KEYS)})")
    started = time.monotonic()
    seeds = [episode_seed(seed, i) for i in range(episodes)]
    build_seed = episode_seed(seed, SCENE_DRAW)
    if workers == 0:
        results = _in_this_process(str(Path(policy_dir)), dict(env_args), device, build_seed, seeds, steps, record,
                                   progress)
        return RolloutReport(results, steps, time.monotonic() - started)
    results = []
    context = multiprocessing.get_context("spawn")  # torch and MuJoCo are not fork-safe
    with ProcessPoolExecutor(max_workers=min(workers, episodes), mp_context=context, initializer=_start_worker,
                             initargs=(str(Path(policy_dir)), dict(env_args), device, build_seed)) as pool:
        waiting = {pool.submit(_run_episode, i, s, steps, i < record) for i, s in enumerate(seeds)}
        try:
            while waiting:
                done, waiting = wait(waiting, return_when=FIRST_COMPLETED)
                for future in done:
                    results.append(future.result())
                _report(progress, results, episodes)
        except BaseException:
            for future in waiting:
                future.cancel()
            raise
    results.sort(key=lambda r: r.index)
    return RolloutReport(results, steps, time.monotonic() - started)


__all__ = ["EpisodeResult", "RolloutReport", "episode_seed", "evaluate_policy", "read_env_args",
           "rollout_horizon", "wilson_interval"]
