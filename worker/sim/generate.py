"""Multi-operator datasets in robomimic's MH layout, generated with the scripted operators.

Like robomimic MH, only successful demos are kept: each operator's attempts run in a fixed order of seeds,
and the first `per_operator` successes are kept, so a seed gives the same file whatever the number of worker
processes. Demos of different operators are interleaved, and the filter keys of MH (quality, operator,
train/valid) come with the paper's two splits (familiar and unseen demonstrators).
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from worker.demofile import DemoWriter
from worker.sim.env import env_args_for, make_env
from worker.sim.episode import Episode, run_episode
from worker.sim.operators import OPERATORS, QUALITIES, OperatorStyle
from worker.sim.tasks import TASKS, Task

# Attempts an operator may use per demo asked for before generation gives up on it: a fixed operator that needs
# more has a broken script. A zoo operator may be one who rarely succeeds (its faults drawn at the worst level's
# rates, at Square's precision): Square zoo world 6's first worse operator kept 14 of 20 demos in 90 attempts.
MAX_ATTEMPTS_PER_DEMO = 4
ZOO_ATTEMPTS_PER_DEMO = 12
VALID_FRACTION = 0.1

ProgressCallback = Callable[[str, int, int], None]  # (operator, attempts done, demos kept)
TICK_SECONDS = 0.5


@dataclass
class OperatorTally:
    """How one operator's attempts went."""

    kept: int = 0
    attempts: int = 0
    failed: int = 0


@dataclass
class GenerationReport:
    path: Path
    task: str
    demos: int
    seconds: float
    operators: dict[str, OperatorTally] = field(default_factory=dict)


def sample_file_name(task: str, per_operator: int, seed: int) -> str:
    """The name a generated sample of the fixed six operators goes by: `discern quickstart` and the server's
    sample job write and look for the same file, so either reuses what the other made."""
    return f"{task}_mh_{per_operator}x{len(OPERATORS)}_seed{seed}.hdf5"


def episode_seed(seed: int, operator_index: int, attempt: int) -> int:
    """The seed of one attempt: independent streams per (dataset seed, operator, attempt)."""
    return int(np.random.SeedSequence([seed, operator_index, attempt]).generate_state(1, dtype=np.uint32)[0])


# -- worker processes: one env each, made the same way everywhere so the model (e.g. Lift's cube) is identical
_env = None
_task: Task | None = None
_operators: dict[str, OperatorStyle] = {}


def _start_worker(task: Task, seed: int, operators: Sequence[OperatorStyle]) -> None:
    global _env, _task, _operators
    _task = task
    _operators = {op.name: op for op in operators}
    _env = make_env(_task.env_name, seed=seed)


def _attempt(operator_name: str, episode_seed_: int) -> Episode | None:
    assert _env is not None and _task is not None
    episode = run_episode(_env, _task, _operators[operator_name], episode_seed_)
    return episode if episode.success else None


def _model_xml() -> str:
    assert _env is not None
    return _env.sim.model.get_xml()


def _waiting(future: Future, tick: Callable[[], None] | None) -> Future:
    """The future once it is done, calling `tick` every TICK_SECONDS meanwhile."""
    while tick is not None and not wait([future], timeout=TICK_SECONDS).done:
        tick()
    return future


def _stop_now(pool: ProcessPoolExecutor) -> None:
    """Drop the attempts not started and end the running ones: a generation that stops keeps none of them."""
    processes = list((getattr(pool, "_processes", None) or {}).values())  # shutdown forgets them
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        process.terminate()
    for process in processes:
        process.join(10)
        if process.is_alive():
            process.kill()


def collect(task: Task, per_operator: int, seed: int, workers: int, progress: ProgressCallback | None = None,
            operators: Sequence[OperatorStyle] = OPERATORS, start_method: str | None = None,
            tick: Callable[[], None] | None = None, attempts_per_demo: int = MAX_ATTEMPTS_PER_DEMO,
            ) -> tuple[dict[str, list[Episode]], str, dict[str, OperatorTally]]:
    """Run attempts until each operator has `per_operator` successes (the first ones in seed order), giving up
    on an operator after `attempts_per_demo` x `per_operator` (+ 10) attempts.

    `progress` is called after each attempt, `tick` at least every TICK_SECONDS while attempts run; either may
    raise to stop the generation, which ends the simulator processes at once. `start_method` (e.g. "spawn")
    starts them that way instead of the platform's default."""
    tallies = {op.name: OperatorTally() for op in operators}
    results: dict[str, dict[int, Episode | None]] = {op.name: {} for op in operators}
    next_attempt = {op.name: 0 for op in operators}
    limit = attempts_per_demo * per_operator + 10

    def kept(name: str) -> list[Episode]:
        """Successes in the completed prefix of attempts: the same whatever finished first."""
        out: list[Episode] = []
        attempt = 0
        while attempt in results[name] and len(out) < per_operator:
            if results[name][attempt] is not None:
                out.append(results[name][attempt])
            attempt += 1
        return out

    context = multiprocessing.get_context(start_method) if start_method else None
    with ProcessPoolExecutor(max_workers=workers, initializer=_start_worker, mp_context=context,
                             initargs=(task, seed, tuple(operators))) as pool:
        try:
            model_xml = _waiting(pool.submit(_model_xml), tick).result()
            running: dict[Future, tuple[str, int]] = {}
            while True:
                for index, op in enumerate(operators):
                    name = op.name
                    pending = sum(1 for n, _ in running.values() if n == name)
                    while len(kept(name)) + pending < per_operator and pending < workers:
                        if next_attempt[name] >= limit:
                            raise RuntimeError(
                                f"{name} kept only {len(kept(name))} of {per_operator} demos in {limit} attempts "
                                f"on {task.name}; the script or the horizon needs a look"
                            )
                        attempt = next_attempt[name]
                        next_attempt[name] += 1
                        future = pool.submit(_attempt, name, episode_seed(seed, index, attempt))
                        running[future] = (name, attempt)
                        pending += 1
                if not running:
                    break
                done, _ = wait(running, timeout=TICK_SECONDS, return_when=FIRST_COMPLETED)
                if tick:
                    tick()
                for future in done:
                    name, attempt = running.pop(future)
                    results[name][attempt] = future.result()
                    tallies[name].attempts += 1
                    tallies[name].failed += results[name][attempt] is None
                    tallies[name].kept = len(kept(name))
                    if progress:
                        progress(name, tallies[name].attempts, tallies[name].kept)
        except BaseException:  # a failed attempt, or a callback that stops the generation
            _stop_now(pool)
            raise
    return {op.name: kept(op.name) for op in operators}, model_xml, tallies


def interleave(kept: dict[str, list[Episode]], rng: np.random.Generator) -> list[Episode]:
    """Round by round, one demo of every operator in a shuffled order, as people took turns."""
    order: list[Episode] = []
    rounds = max(len(v) for v in kept.values())
    names = list(kept)
    for r in range(rounds):
        for name in rng.permutation(names):
            if r < len(kept[name]):
                order.append(kept[name][r])
    return order


def filter_keys(operator_of: Sequence[str], rng: np.random.Generator) -> dict[str, list[str]]:
    """robomimic MH filter keys plus the paper's splits, for demos `demo_i` made by `operator_of[i]`."""
    masks: dict[str, list[str]] = {}
    by_operator: dict[str, list[str]] = {}
    for i, name in enumerate(operator_of):
        by_operator.setdefault(name, []).append(f"demo_{i}")
    for quality in QUALITIES:
        masks[quality] = [d for name, demos in by_operator.items() if name.startswith(quality) for d in demos]
    masks.update(by_operator)
    train: set[str] = set()
    familiar_known: set[str] = set()
    for demos in by_operator.values():
        shuffled = list(rng.permutation(demos))
        n_valid = max(1, round(VALID_FRACTION * len(demos))) if len(demos) > 1 else 0
        train.update(shuffled[n_valid:])
        familiar_known.update(list(rng.permutation(demos))[: len(demos) // 2])
    everything = [f"demo_{i}" for i in range(len(operator_of))]
    masks["train"] = [d for d in everything if d in train]
    masks["valid"] = [d for d in everything if d not in train]
    for key in [*QUALITIES, *by_operator]:
        masks[f"{key}_train"] = [d for d in masks[key] if d in train]
        masks[f"{key}_valid"] = [d for d in masks[key] if d not in train]
    masks["familiar_known"] = [d for d in everything if d in familiar_known]
    masks["familiar_unknown"] = [d for d in everything if d not in familiar_known]
    masks["unseen_known"] = [d for d, name in zip(everything, operator_of) if name.endswith("_1")]
    masks["unseen_unknown"] = [d for d, name in zip(everything, operator_of) if name.endswith("_2")]
    return masks


def sidecar_path(out: str | os.PathLike) -> Path:
    """Where the record of a generated file's operators and faults is written: `NAME.operators.json`."""
    out = Path(out)
    return out.with_name(out.stem + ".operators.json")


def write_sidecar(out: str | os.PathLike, task: str, seed: int, zoo: int | None, operators: Sequence[OperatorStyle],
                  episodes: Sequence[Episode], tallies: dict[str, OperatorTally] | None = None) -> Path:
    """Each operator's parameters and each demo's operator, episode style and fault events, as JSON beside the
    file; with `tallies`, how many attempts each operator took for its demos (its success rate).

    Kept out of the HDF5 so the file is exactly what a robomimic user would upload; every figure over generated
    data can be explained from it (which faults the top-ranked demos made, which style a level had).
    """
    record = {
        "task": task, "seed": seed, "world": "fixed" if zoo is None else f"zoo {zoo}", "zoo_seed": zoo,
        "operators": {op.name: op.to_json() for op in operators},
        "attempts": {name: dataclasses.asdict(t) for name, t in (tallies or {}).items()},
        "demos": {f"demo_{i}": {"operator": e.operator, "episode_seed": e.seed, "length": e.length,
                                "faults": e.faults, "style": e.style} for i, e in enumerate(episodes)},
    }
    path = sidecar_path(out)
    path.write_text(json.dumps(record, indent=1))
    return path


def generate(task_name: str, per_operator: int, seed: int, out: str | os.PathLike, *, workers: int | None = None,
             progress: ProgressCallback | None = None, zoo: int | None = None,
             start_method: str | None = None, tick: Callable[[], None] | None = None) -> GenerationReport:
    """Generate a dataset of `per_operator` successful demos for each of six operators into `out`.

    The operators are the six fixed ones, or with `zoo` the six drawn for that zoo world (worker/sim/zoo.py).
    A caller with threads of its own, or torch loaded, passes `start_method="spawn"`: neither survives a fork.
    `progress` and `tick` are `collect`'s: either may raise to stop, and then no file is written.
    """
    import time

    from worker.sim.zoo import HORIZON_FACTOR, draw_world

    if task_name not in TASKS:
        raise ValueError(f"unknown task {task_name!r}; choose one of {', '.join(TASKS)}")
    if per_operator < 1:
        raise ValueError("per_operator must be at least 1")
    if zoo is not None and zoo < 0:
        raise ValueError(f"a zoo world is a non-negative seed, got {zoo}")
    task = TASKS[task_name]
    operators = OPERATORS if zoo is None else draw_world(zoo)
    if zoo is not None:
        task = dataclasses.replace(task, horizon=int(task.horizon * HORIZON_FACTOR))
    workers = workers or max(1, min(os.cpu_count() or 1, 6))
    started = time.monotonic()
    kept, model_xml, tallies = collect(task, per_operator, seed, workers, progress, operators, start_method, tick,
                                       MAX_ATTEMPTS_PER_DEMO if zoo is None else ZOO_ATTEMPTS_PER_DEMO)
    rng = np.random.default_rng([seed, 1])
    episodes = interleave(kept, rng)
    path = Path(out)
    with DemoWriter(path, env_args_for(task.env_name)) as writer:
        for episode in episodes:
            writer.add_demo(
                episode.obs, episode.actions, rewards=episode.rewards, dones=episode.dones, states=episode.states,
                model_file=model_xml, attrs={"discern_seed": episode.seed},
            )
        for key, demos in filter_keys([e.operator for e in episodes], rng).items():
            writer.set_mask(key, demos)
    write_sidecar(path, task_name, seed, zoo, operators, episodes, tallies)
    return GenerationReport(path, task_name, len(episodes), time.monotonic() - started, tallies)
