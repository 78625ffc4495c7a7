"""A policy check: train BC-RNN on a selection of a file's demos, roll it out in robosuite, say how it did.

What the curation literature judges a selection by, for the CLI (`discern policy-check`), the job kind `policy`
(server/jobs/kinds/policy.py) and `bench/policy.py` alike: the success rate over seeded episodes with its Wilson
95% interval, the rollouts' mean length, the training curve (mean loss per epoch) and the time of each stage,
and optionally videos of the first few episodes, rendered afterwards from their recorded simulator states with
the renderer the demo videos use (`worker/sim/render.py`, `worker/video.py`).

`simulation_of(...)` says, from a file's attributes alone and before anything trains, whether its demos can be
rolled out: robosuite `env_args`, an environment name, a horizon (the file's own, else that of the generator's task
of that name: files made by `discern sim generate` store none), and obs keys the rollouts compute.
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from worker.policy.config import BCRNNConfig
from worker.policy.rollout import RolloutReport, evaluate_policy, rollout_horizon
from worker.sim.env import OBS_KEYS, ROBOSUITE_ENV_TYPE, UnsafeEnvArgs, check_env_kwargs

ProgressFn = Callable[[float, str], None]
# Shares of the whole check's progress: training, then rollouts, then filming.
_TRAIN, _ROLLOUT = 0.5, 0.95
MAX_VIDEOS = 10


class NotSimulatable(ValueError):
    """The file cannot be rolled out: the message names what it lacks."""


@dataclass(frozen=True)
class Simulation:
    """What rolling a policy out for a file needs: its env_args, the horizon, and where that came from."""

    env_args: dict[str, Any]
    horizon: int
    horizon_from: str  # "request", "file" or "task"


def task_horizon(env_name: str) -> int | None:
    """The horizon of Discern's generator for a robosuite env of that name (worker/sim/tasks.py), else None."""
    from worker.sim.tasks import TASKS  # scipy's spatial module: only when a check needs it

    return next((t.horizon for t in TASKS.values() if t.env_name == env_name), None)


def simulation_of(env_args: Mapping[str, Any] | None, obs_keys: Sequence[str], *, horizon: int | None = None,
                  have_obs: Sequence[str] | None = None) -> Simulation:
    """The environment a file's demos roll out in; NotSimulatable naming what is missing (no env_args, not
    robosuite, no env_name, no horizon, obs keys the policy reads that the file or the rollouts lack)."""
    if env_args is None:
        raise NotSimulatable("the file has no env_args (data attribute), so there is no environment to roll a "
                             "policy out in")
    if env_args.get("type", ROBOSUITE_ENV_TYPE) != ROBOSUITE_ENV_TYPE:
        raise NotSimulatable(f"env_args type {env_args.get('type')!r} is not a robosuite environment "
                             f"(type {ROBOSUITE_ENV_TYPE})")
    name = env_args.get("env_name")
    if not (isinstance(name, str) and name):
        raise NotSimulatable("env_args names no env_name")
    kwargs = env_args.get("env_kwargs")
    if kwargs is not None and not isinstance(kwargs, Mapping):
        raise NotSimulatable("env_args' env_kwargs is not an object")
    try:
        check_env_kwargs(kwargs or {})
    except UnsafeEnvArgs as exc:
        raise NotSimulatable(str(exc)) from exc
    uncomputed = [key for key in obs_keys if key not in OBS_KEYS]
    if uncomputed:
        raise NotSimulatable(f"the policy would read obs {', '.join(uncomputed)}, which rollouts do not compute "
                             f"(they give {', '.join(OBS_KEYS)})")
    if have_obs is not None:
        lacking = [key for key in obs_keys if key not in have_obs]
        if lacking:
            raise NotSimulatable(f"the demos lack obs {', '.join(lacking)}, which the policy reads")
    source = "request"
    if horizon is None:
        source = "file"
        horizon = (kwargs or {}).get("horizon")
    if horizon is None:
        source, horizon = "task", task_horizon(name)
    if horizon is None:
        raise NotSimulatable(f"env_args set no horizon and {name!r} is none of the generator's tasks; give a "
                             "horizon (robomimic uses 400 to 700 steps for its MH tasks)")
    try:
        steps = rollout_horizon({"env_kwargs": {"horizon": horizon}}, None)
    except ValueError as exc:
        raise NotSimulatable(str(exc)) from exc
    return Simulation(dict(env_args), steps, source)


@dataclass
class RolloutVideo:
    episode: int
    seed: int
    success: bool
    length: int
    path: Path
    frames: int
    bytes: int

    def to_json(self) -> dict[str, Any]:
        return {"episode": self.episode, "seed": self.seed, "success": self.success, "length": self.length,
                "file": self.path.name, "frames": self.frames, "bytes": self.bytes}


@dataclass
class PolicyCheck:
    """One check's result: what trained, how it trained, how it did, and how long each stage took."""

    demos: list[str]
    config: BCRNNConfig
    history: list[float]  # mean training loss of each epoch
    report: RolloutReport
    seconds: dict[str, float]  # load, train, rollouts, videos, total
    horizon_from: str
    videos: list[RolloutVideo] = field(default_factory=list)

    @property
    def final_loss(self) -> float:
        return self.history[-1]

    def to_json(self) -> dict[str, Any]:
        rollout = self.report.to_json()
        return {
            "demos": len(self.demos), "episodes": rollout["episodes"], "successes": rollout["successes"],
            "success_rate": rollout["success_rate"], "interval_95": rollout["interval_95"],
            "mean_length": rollout["mean_length"], "horizon": rollout["horizon"], "horizon_from": self.horizon_from,
            "final_loss": self.final_loss, "training_curve": self.history,
            "seconds": {k: round(v, 3) for k, v in self.seconds.items()},
            "rollout_lengths": [e["length"] for e in rollout["per_episode"]],
            "per_episode": rollout["per_episode"], "config": self.config.to_json(),
            "videos": [v.to_json() for v in self.videos],
        }


def _scaled(progress: ProgressFn | None, low: float, high: float) -> ProgressFn | None:
    if progress is None:
        return None
    return lambda fraction, message: progress(low + (high - low) * fraction, message)


def film_episodes(report: RolloutReport, env_args: Mapping[str, Any], out_dir: Path, *, size: int = 128,
                  stride: int = 1, camera: str | None = None) -> list[RolloutVideo]:
    """An MP4 of each recorded episode of `report`, rendered from its states (one offscreen env for all)."""
    from worker.sim.render import DEFAULT_CAMERA, StateRenderer
    from worker.video import DEFAULT_CONTROL_FREQ, VideoSpec, encode_mp4

    recorded = [e for e in report.episodes if e.states is not None]
    if not recorded:
        return []
    spec = VideoSpec(size=size, stride=stride, camera=camera or DEFAULT_CAMERA)
    rate = (env_args.get("env_kwargs") or {}).get("control_freq", DEFAULT_CONTROL_FREQ)
    fps = float(rate if isinstance(rate, int | float) and not isinstance(rate, bool) and rate > 0
                else DEFAULT_CONTROL_FREQ) / spec.stride
    out_dir.mkdir(parents=True, exist_ok=True)
    renderer = StateRenderer(env_args, spec.camera, spec.size)
    videos = []
    try:
        import numpy as np

        for episode in recorded:
            assert episode.states is not None
            path = out_dir / f"rollout_{episode.index}.mp4"
            at = np.arange(0, len(episode.states), spec.stride)
            frames, _, _ = encode_mp4((image for _, image in renderer.frames(episode.states, episode.model_xml, at)),
                                      path, fps, spec.crf)
            videos.append(RolloutVideo(episode.index, episode.seed, episode.success, episode.length, path, frames,
                                       path.stat().st_size))
    finally:
        renderer.close()
    return videos


def run_policy_check(path: str | os.PathLike, demos: Sequence[str] | None, config: BCRNNConfig, *,
                     simulation: Simulation, episodes: int, seed: int, workers: int = 2, videos: int = 0,
                     video_size: int = 128, video_stride: int = 1, work_dir: str | os.PathLike | None = None,
                     progress: ProgressFn | None = None) -> PolicyCheck:
    """Train on `demos` of the file (None: all), roll out `episodes` episodes seeded from `seed`, and film the
    first `videos` of them into `work_dir/videos` (videos need a `work_dir`; the trained policy is saved to a
    temporary folder for the rollout processes, removed afterwards).

    The training's seed is the config's. `progress` gets (fraction of the whole check, message); an exception it
    raises (a cancelled job) stops the check at the next epoch or episode.
    """
    from worker.policy.trainer import load_training_demos, train_policy
    from worker.sim.env import default_mujoco_gl

    default_mujoco_gl()  # before robosuite loads here (rollouts with workers=0, the videos) or in a rollout process
    if not 0 <= videos <= min(MAX_VIDEOS, episodes):
        raise ValueError(f"videos: from 0 to {min(MAX_VIDEOS, episodes)} (the episodes), got {videos}")
    if videos and work_dir is None:
        raise ValueError("videos need a work_dir to be written to")
    seconds: dict[str, float] = {}
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="discern-policy-") as scratch:
        folder = Path(work_dir) if work_dir is not None else Path(scratch)
        folder.mkdir(parents=True, exist_ok=True)
        if progress:
            progress(0.0, f"loading {len(demos) if demos is not None else 'all'} demos")
        chosen = load_training_demos(path, demos=demos, obs_keys=config.obs_keys)
        seconds["load"] = time.monotonic() - started
        mark = time.monotonic()
        policy = train_policy(chosen, config, progress=_scaled(progress, 0.0, _TRAIN))
        seconds["train"] = time.monotonic() - mark
        policy_dir = policy.save(Path(scratch) / "policy")
        mark = time.monotonic()
        report = evaluate_policy(policy_dir, simulation.env_args, episodes=episodes, seed=seed,
                                 horizon=simulation.horizon, workers=workers, record=videos,
                                 progress=_scaled(progress, _TRAIN, _ROLLOUT if videos else 1.0))
        seconds["rollouts"] = time.monotonic() - mark
        filmed: list[RolloutVideo] = []
        if videos:
            mark = time.monotonic()
            if progress:
                progress(_ROLLOUT, f"filming {videos} rollout(s)")
            filmed = film_episodes(report, simulation.env_args, folder / "videos", size=video_size,
                                   stride=video_stride)
            seconds["videos"] = time.monotonic() - mark
        for episode in report.episodes:  # the states were for the videos; a report to keep is small
            object.__setattr__(episode, "states", None)
            object.__setattr__(episode, "model_xml", None)
        seconds["total"] = time.monotonic() - started
        if progress:
            progress(1.0, f"{report.successes}/{episodes} episodes succeeded")
        return PolicyCheck([d.name for d in chosen], config, list(policy.history), report, seconds,
                           simulation.horizon_from, filmed)


def interval_text(check: PolicyCheck) -> str:
    low, high = check.report.interval
    return (f"{check.report.successes}/{len(check.report.episodes)} = {check.report.success_rate:.1%} "
            f"(95 % interval {low:.1%} to {high:.1%})")


def stage_text(seconds: Mapping[str, float]) -> str:
    return ", ".join(f"{name} {value:.1f} s" for name, value in seconds.items())


__all__ = ["MAX_VIDEOS", "NotSimulatable", "PolicyCheck", "RolloutVideo", "Simulation", "film_episodes",
           "interval_text", "run_policy_check", "simulation_of", "stage_text", "task_horizon"]
