"""Equal, independent fits side by side in processes of their own, with their progress.

The label check's folds (`agreement.cross_validate`) are fits that share nothing while they run, each on one
torch thread by default (`L2DConfig.cpu_threads`); on a CPU they finish sooner side by side, as the ensemble's
members do (`ensemble.py`, whose rule `processes_at_once` is). What each process runs must be picklable (a
module-level function, or an instance of a module-level class), and so must its input and result. Each
process's work is what it would be in this one, so the results do not depend on how many processes ran them.

Not forked from this process, whose torch may have thread pools mid-state, but from multiprocessing's fork
server: a fresh process that loads torch (with torch._dynamo, which torch.optim loads) and L2D's modules once
per parent process and runs nothing. A spawned process spent seconds on those imports alone, more than a small
fit's training, and a job starts six (three members, three folds); `python bench/process_start.py` times
both. The fork server stays while the process that started it lives (about 400 MB resident, its pages shared
with the processes forked from it). Where there is no fork server (not POSIX) they are spawned.
"""

from __future__ import annotations

import multiprocessing
import os
import queue as queue_module
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:  # the API loads the label check's module, and must start without torch
    from multiprocessing.context import ForkServerContext, SpawnContext  # no ForkServerContext off POSIX

    import torch

from worker.l2d.data import ProgressFn

T = TypeVar("T")
R = TypeVar("R")

# Everything at once while there are at most this many per core; beyond that, rounds of one per core.
PER_CORE_AT_ONCE = 2
# What the fork server loads before it forks: what every fit and fold needs (bench/process_start.py times it).
PRELOAD = ("torch", "torch._dynamo", "torch.optim", "worker.l2d.pipeline", "worker.l2d.ensemble",
           "worker.l2d.agreement")


def processes_at_once(tasks: int, device: torch.device, asked: int | None = None, cores: int | None = None) -> int:
    """How many of `tasks` equal single-threaded fits run at once, on a CPU only (`asked`, else the rule below).

    All at once finishes when the cores have done the work: three fits on two cores take 1.5 fits' time side by
    side, against 2 in rounds of two. Beyond `PER_CORE_AT_ONCE` per core the processes' memory outweighs that,
    and they go in rounds of one per core.
    """
    if device.type != "cpu" or tasks <= 1:
        return 1
    if asked:
        return max(1, min(asked, tasks))
    cores = cores or len(os.sched_getaffinity(0))
    return tasks if tasks <= PER_CORE_AT_ONCE * cores else cores


def process_context(start_method: str | None = None) -> SpawnContext | ForkServerContext:
    """The fork server's context with its preloads (loaded when it starts, once per parent process), else
    spawn's; `start_method` picks one (bench/process_start.py compares them)."""
    if start_method == "spawn" or "forkserver" not in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("spawn")
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(list(PRELOAD))
    return context


class ProcessDied(RuntimeError):
    """A process ended without a result (killed, out of memory, or it could not start)."""


def _run_in_child(index: int, task: Callable[[Any, ProgressFn], Any], argument: Any,
                  messages: Any) -> None:  # a multiprocessing Queue of process_context()
    # reports on the queue: ("progress", fraction, message), then ("done", result) or ("error", the exception)
    try:
        result = task(argument, lambda fraction, message: messages.put((index, "progress", fraction, message)))
        messages.put((index, "done", result, None))
    except Exception as error:  # noqa: BLE001 - handed to the parent, which raises it
        messages.put((index, "error", error, None))


def run_side_by_side(task: Callable[[T, ProgressFn], R], inputs: Sequence[T], processes: int,
                     progress: Callable[[int, float, str], None] | None = None, *, what: str = "fit",
                     hint: str = "", start_method: str | None = None) -> list[R]:
    """`task(input, progress)` for every input, `processes` at a time, each in a process of its own (of
    `process_context(start_method)`); the results in the order of `inputs`. `progress(index, done, message)`
    gets each one's reports. A task's exception is raised here; so is one from `progress` (to stop), and either
    way no process goes on alone. A process that dies without a result is a ProcessDied naming `what` (and
    `hint`, what the caller can do instead)."""
    context = process_context(start_method)
    messages = context.Queue()
    waiting = list(range(len(inputs)))
    running: dict[int, multiprocessing.process.BaseProcess] = {}
    results: dict[int, R] = {}

    def handle(index: int, kind: str, payload: Any, extra: Any) -> None:
        if kind == "error":
            raise payload
        if kind == "progress":
            if progress:
                progress(index, payload, extra)
        else:
            results[index] = payload
            running.pop(index).join()

    try:
        while waiting or running:
            while waiting and len(running) < processes:
                index = waiting.pop(0)
                process = context.Process(target=_run_in_child, daemon=True,
                                          args=(index, task, inputs[index], messages))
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
                        raise ProcessDied(
                            f"{what} {dead[0] + 1} stopped without a result (exit code {running[dead[0]].exitcode}):"
                            " killed, out of memory, or started from a script without an `if __name__ == "
                            f"'__main__':` guard (see multiprocessing's spawn){hint}") from None
    finally:
        for child in running.values():
            child.terminate()
            child.join()
    return [results[index] for index in range(len(inputs))]
