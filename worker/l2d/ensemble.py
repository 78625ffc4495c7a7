"""Training L2D's ensemble members, one after another or side by side in processes of their own.

Not in the paper. A single L2D model's selection moves with its seed: on generated Lift's unseen split, the
four members of seed 0 chose 44 to 48 good demos of 50 on their own, any three of them together 47 to 50
(`bench/l2d_ensemble.py`; see L2DConfig.ensemble_size). Members share nothing while they train, so on a CPU
they run in parallel processes (forked from processes.py's fork server, one torch thread each), by default all
at once (`processes_for`): the ensemble costs about one model's time per core's share of the members. Each
member is seeded on its own, so the result does not depend on how many processes trained it.
"""

from __future__ import annotations

import io
from collections.abc import Callable, Sequence
from typing import Any

import torch

from worker.l2d.config import L2DConfig
from worker.l2d.data import Demo
from worker.l2d.features import Normalizer
from worker.l2d.member import Member, build_networks, member_seed, member_work, train_member
from worker.l2d.processes import ProcessDied, processes_at_once, run_side_by_side

StepFn = Callable[[float, str], None]  # (work done over all members, member_work's units; message)


def member_configs(config: L2DConfig) -> list[L2DConfig]:
    return [config.replace(seed=member_seed(config.seed, i)) for i in range(config.ensemble_size)]


def processes_for(config: L2DConfig, device: torch.device, cores: int | None = None) -> int:
    """How many members train at once, on a CPU only: `ensemble_processes`, else all of them while there are at
    most two per core, else one per core (`processes.processes_at_once`, the rule the label check's folds share)."""
    return processes_at_once(config.ensemble_size, device, config.ensemble_processes, cores)


def train_members(config: L2DConfig, labeled: Sequence[Demo], normalizer: Normalizer, device: torch.device,
                  progress: StepFn | None = None) -> list[Member]:
    """Every member of `config`'s ensemble, trained on `labeled`; `progress` gets the steps done over all."""
    configs = member_configs(config)
    processes = processes_for(config, device)
    if processes == 1:
        return _train_here(configs, labeled, normalizer, device, progress)
    return _train_in_processes(configs, labeled, normalizer, processes, progress)


def _label(index: int, count: int, message: str) -> str:
    return f"member {index + 1}/{count}: {message}" if count > 1 else message


def _train_here(configs: list[L2DConfig], labeled: Sequence[Demo], normalizer: Normalizer, device: torch.device,
                progress: StepFn | None) -> list[Member]:
    members: list[Member] = []
    before = 0.0
    for i, cfg in enumerate(configs):
        def report(done: float, message: str, i: int = i, before: float = before) -> None:
            if progress:
                progress(before + done, _label(i, len(configs), message))
        members.append(train_member(cfg, labeled, normalizer, device, report))
        before += member_work(cfg)
    return members


def _train_in_child(job: tuple[L2DConfig, Sequence[Demo], Normalizer], progress: StepFn) -> tuple[bytes, Any]:
    """One member in a process of its own (`run_side_by_side`): its weights as plain bytes across the pipe
    rather than tensors in shared memory, and its loss history."""
    config, labeled, normalizer = job
    if config.cpu_threads:
        torch.set_num_threads(config.cpu_threads)
    member = train_member(config, labeled, normalizer, torch.device("cpu"), progress)
    weights = io.BytesIO()
    torch.save({"encoder": member.encoder.state_dict(), "critic": member.critic.state_dict()}, weights)
    return weights.getvalue(), member.history


MemberDied = ProcessDied  # a member's process ended without a result (killed, out of memory, could not start)


def _train_in_processes(configs: list[L2DConfig], labeled: Sequence[Demo], normalizer: Normalizer, processes: int,
                        progress: StepFn | None) -> list[Member]:
    done = [0.0] * len(configs)

    def report(index: int, steps: float, message: str) -> None:
        done[index] = steps
        if progress:
            progress(sum(done), _label(index, len(configs), message))

    results = run_side_by_side(_train_in_child, [(cfg, list(labeled), normalizer) for cfg in configs], processes,
                               report, what="ensemble member",
                               hint="; ensemble_processes=1 trains the members in this process")
    width = normalizer.mean.shape[0] + configs[0].position_encoding
    members = []
    for index, cfg in enumerate(configs):
        weights, history = results[index]
        encoder, critic = build_networks(cfg, width, torch.device("cpu"))
        state = torch.load(io.BytesIO(weights), weights_only=True)
        encoder.load_state_dict(state["encoder"])
        critic.load_state_dict(state["critic"])
        members.append(Member(encoder, critic, history=history))
    return members
