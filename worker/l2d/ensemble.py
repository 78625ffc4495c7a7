"""Training L2D's ensemble members, one after another or side by side in processes of their own.

Not in the paper. A single L2D model's selection moves with its seed: on generated Lift's unseen split, the
four members of seed 0 chose 44 to 48 good demos of 50 on their own, any three of them together 47 to 50
(`bench/l2d_ensemble.py`; see L2DConfig.ensemble_size). Members share nothing while they
train, so on a CPU they run in parallel processes (spawned, one torch thread each), by default all at once
(`processes_for`): the ensemble costs about one model's time per core's share of the members. Each member is
seeded on its own, so the result does not depend on how many processes trained it.
"""

from __future__ import annotations

import io
import multiprocessing
import os
import queue as queue_module
from collections.abc import Callable, Sequence
from typing import Any

import torch

from worker.l2d.config import L2DConfig
from worker.l2d.data import Demo
from worker.l2d.features import Normalizer
from worker.l2d.member import Member, build_networks, member_seed, member_work, train_member

StepFn = Callable[[float, str], None]  # (work done over all members, member_work's units; message)


def member_configs(config: L2DConfig) -> list[L2DConfig]:
    return [config.replace(seed=member_seed(config.seed, i)) for i in range(config.ensemble_size)]


# By default every member gets a process of its own while there are at most this many members per core.
MEMBERS_PER_CORE_AT_ONCE = 2


def processes_for(config: L2DConfig, device: torch.device, cores: int | None = None) -> int:
    """How many members train at once, on a CPU only (`ensemble_processes`, else the rule below).

    Members are equal single-threaded jobs, so all at once finishes when the cores have done the work:
    three members on two cores take 1.5 members' time side by side, against 2 in rounds of two. Beyond
    `MEMBERS_PER_CORE_AT_ONCE` per core the processes' memory outweighs that, and they go in rounds of one
    per core.
    """
    if device.type != "cpu" or config.ensemble_size == 1:
        return 1
    if config.ensemble_processes:
        return max(1, min(config.ensemble_processes, config.ensemble_size))
    cores = cores or len(os.sched_getaffinity(0))
    if config.ensemble_size <= MEMBERS_PER_CORE_AT_ONCE * cores:
        return config.ensemble_size
    return cores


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


# -- the processes: each trains one member and reports on a queue: ("progress", steps done, message),
# then ("done", weights, history) or ("error", the exception, None)
def _train_in_child(index: int, config: L2DConfig, labeled: Sequence[Demo], normalizer: Normalizer,
                    messages: Any) -> None:  # a multiprocessing Queue of the spawn context
    if config.cpu_threads:
        torch.set_num_threads(config.cpu_threads)
    try:
        member = train_member(config, labeled, normalizer, torch.device("cpu"),
                              lambda done, message: messages.put((index, "progress", done, message)))
        weights = io.BytesIO()  # plain bytes across the pipe rather than tensors in shared memory
        torch.save({"encoder": member.encoder.state_dict(), "critic": member.critic.state_dict()}, weights)
        messages.put((index, "done", weights.getvalue(), member.history))
    except Exception as error:  # noqa: BLE001 - handed to the parent, which raises it
        messages.put((index, "error", error, None))


class MemberDied(RuntimeError):
    """A member's process ended without a result (killed, out of memory, or it could not start)."""


def _train_in_processes(configs: list[L2DConfig], labeled: Sequence[Demo], normalizer: Normalizer, processes: int,
                        progress: StepFn | None) -> list[Member]:
    context = multiprocessing.get_context("spawn")  # fork would copy torch's thread pools mid-state
    messages = context.Queue()
    waiting = list(range(len(configs)))
    running: dict[int, multiprocessing.process.BaseProcess] = {}
    results: dict[int, tuple[bytes, dict[str, list[float]]]] = {}
    done = [0.0] * len(configs)

    def handle(index: int, kind: str, payload: Any, extra: Any) -> None:
        if kind == "error":
            raise payload
        if kind == "progress":
            done[index] = payload
            if progress:
                progress(sum(done), _label(index, len(configs), extra))
        else:
            results[index] = (payload, extra)
            running.pop(index).join()

    try:
        while waiting or running:
            while waiting and len(running) < processes:
                index = waiting.pop(0)
                process = context.Process(target=_train_in_child, daemon=True,
                                          args=(index, configs[index], list(labeled), normalizer, messages))
                process.start()
                running[index] = process
            try:
                handle(*messages.get(timeout=0.2))
            except queue_module.Empty:
                dead = [i for i, process in running.items() if not process.is_alive()]
                if dead:  # its last words may still be in the pipe: read them before calling it dead
                    try:
                        handle(*messages.get(timeout=2.0))
                        continue
                    except queue_module.Empty:
                        raise MemberDied(
                            f"ensemble member {dead[0] + 1} stopped without a result (exit code "
                            f"{running[dead[0]].exitcode}): killed, out of memory, or started from a script that "
                            "trains without an `if __name__ == '__main__':` guard (see multiprocessing's spawn); "
                            "ensemble_processes=1 trains the members in this process") from None
    finally:  # also when `progress` raises to stop training: no member goes on alone
        for child in running.values():
            child.terminate()
            child.join()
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
