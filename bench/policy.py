"""Does the selection make a better robot? BC-RNN success on generated Lift and Can, by how its demos were chosen.

    python bench/policy.py --tasks lift can --per-operator 4 --seeds 0 --epochs 20 --episodes 20

For each task and seed, a file of six scripted operators is generated (`discern sim generate --task T
--per-operator N --seed S`, cached in --data-dir). As in the paper's unseen-operator table (L2D, table 2), the
candidates are the `unseen_unknown` demos (operators `_2`), K is how many of them are good (`better`), and BC-RNN
trains only on the chosen demos:

- **all**: every candidate;
- **L2D top-K**: the default L2D (what `discern rank` fits; --l2d-config changes fields) on the labels of
  `unseen_known` (operators `_1`);
- **SPARC top-K**: the best label-free rival (README's zoo table), no labels;
- **random K**: a seeded draw, the paper's "naive";
- **oracle**: the good candidates themselves.

Each selection gets one policy check (worker/policy/check.py, what `discern policy-check` and the policy job run):
BC-RNN with robomimic's low-dim MH settings except --epochs (and what --set changes), seeded by the seed, rolled
out for --episodes episodes from the file's env_args (the horizon of the generator's task), success from the env's
own check, with the Wilson 95% interval. Every stage's time is printed. Results go to bench/results/policy.json
(one row per check, written after each) and bench/results/policy.md, with the paper's figures beside them: those
are Square on robomimic's human MH data after 2000 epochs, not these files, so they say what a full budget gives
there, not what this one should.
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).parent
RESULTS = HERE / "results" / "policy.json"
TABLE = HERE / "results" / "policy.md"
SELECTIONS = ("all", "l2d", "sparc", "random", "oracle")
TASKS = ("lift", "can", "square")  # the order of the table's columns, whichever run measured a task last
NAMES = {"all": "all candidates", "l2d": "L2D top-K", "sparc": "SPARC top-K (label-free)", "random": "random K",
         "oracle": "oracle (the good ones)"}
# L2D paper, table 2 (Square MH, unseen operators, top 50 of 150; BC-RNN success): naive 0.20, contrastive 0.36,
# preference 0.38, ELICIT 0.38, L2D 0.44, oracle 0.46. No row for all demos or a label-free rival.
PAPER = {"all": None, "l2d": 0.44, "sparc": None, "random": 0.20, "oracle": 0.46}


def say(message: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {message}", flush=True)


def ensure_file(data_dir: Path, task: str, per_operator: int, seed: int, workers: int) -> tuple[Path, float]:
    from worker.sim.generate import generate

    path = data_dir / f"{task}_mh_{per_operator}x6_seed{seed}.hdf5"
    if path.exists():
        return path, 0.0
    data_dir.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    partial = path.with_suffix(".partial.hdf5")
    generate(task, per_operator, seed, partial, workers=workers)
    partial.replace(path)
    return path, time.monotonic() - started


def selections(path: Path, seed: int, l2d_fields: dict[str, Any]) -> tuple[dict[str, list[str]], dict[str, float], int,
                                                                           set[str]]:
    """The demos each selection trains on, the seconds each ranking took, K, and the good candidates."""
    from worker.baselines.smoothness import file_control_rate
    from worker.demofile import DemoFile
    from worker.l2d.config import L2DConfig
    from worker.l2d.data import Ranking, labels_from_masks, load_demos
    from worker.methods import make_method, obs_keys_of

    with DemoFile(path) as f:
        truth = labels_from_masks(f.masks)
        candidates = f.mask("unseen_unknown")
        rate = file_control_rate(f.env_args)
    good = {d for d in candidates if truth.get(d) == "good"}
    k = len(good)
    chosen: dict[str, list[str]] = {"all": list(candidates), "oracle": [d for d in candidates if d in good]}
    chosen["random"] = sorted(random.Random(seed).sample(list(candidates), k))
    seconds: dict[str, float] = {}

    started = time.monotonic()
    config = L2DConfig.from_json({**l2d_fields, "seed": seed})
    l2d = make_method("l2d", config)
    l2d.fit(load_demos(path, filter_key="unseen_known", obs_keys=config.obs_keys, labels=truth))
    ranking = Ranking.from_scores("l2d", l2d.score(load_demos(path, filter_key="unseen_unknown",
                                                              obs_keys=config.obs_keys)), top_k=k)
    chosen["l2d"], seconds["l2d"] = list(ranking.selected), time.monotonic() - started

    started = time.monotonic()
    sparc = make_method("sparc", control_rate_hz=rate)
    ranking = Ranking.from_scores("sparc", sparc.score(load_demos(path, filter_key="unseen_unknown",
                                                                  obs_keys=obs_keys_of(sparc))), top_k=k)
    chosen["sparc"], seconds["sparc"] = list(ranking.selected), time.monotonic() - started
    return chosen, seconds, k, good


def pct(value: float) -> str:
    return f"{100 * value:.0f} %"


def markdown(rows: list[dict[str, Any]], commands: dict[str, str]) -> str:
    """The table of every task's rows; each task's budget is read off its rows, its command from `commands`."""
    tasks = sorted({r["task"] for r in rows}, key=lambda t: (TASKS.index(t) if t in TASKS else len(TASKS), t))
    lines = [
        "# Policy success by selection (bench/policy.py)",
        "",
        "BC-RNN trained only on the chosen `unseen_unknown` demos of a generated file (K = the good ones among them).",
        "Each cell: mean success over the seeds, and per seed the successes with the Wilson 95 % interval; `good` is",
        "how many of the chosen demos are good. The paper's column is Square on robomimic's human data at the full",
        "budget (table 2), for scale, not for comparison with these cells.",
        "",
    ]
    for task in tasks:
        mine = [r for r in rows if r["task"] == task]
        epochs = sorted({r["config"]["epochs"] for r in mine if "config" in r})
        episodes = sorted({r["episodes"] for r in mine})
        seeds = sorted({r["seed"] for r in mine})
        lines.append(f"- {task}: `{commands.get(task, 'python bench/policy.py')}`: "
                     f"{'/'.join(map(str, epochs)) or '?'} epochs of 100 steps (robomimic: 2000), "
                     f"{'/'.join(map(str, episodes))} rollouts per check, seeds {', '.join(map(str, seeds))}")
    lines += [
        "",
        "| selection | " + " | ".join(f"{t}: success | {t}: good/chosen" for t in tasks) + " | paper (Square) |",
        "| --- | " + " | ".join("--- | ---" for _ in tasks) + " | --- |",
    ]
    for selection in SELECTIONS:
        cells = []
        for task in tasks:
            mine = [r for r in rows if r["task"] == task and r["selection"] == selection]
            if not mine:
                cells += ["not run", ""]
                continue
            mean = sum(r["success_rate"] for r in mine) / len(mine)
            per_seed = "; ".join(f"{r['successes']}/{r['episodes']} [{pct(r['interval_95'][0])}, "
                                 f"{pct(r['interval_95'][1])}]" for r in mine)
            cells += [f"{pct(mean)} ({per_seed})", "; ".join(f"{r['good']}/{r['demos']}" for r in mine)]
        paper = PAPER[selection]
        lines.append(f"| {NAMES[selection]} | " + " | ".join(cells) + f" | {'—' if paper is None else paper} |")
    lines += ["", ("Time of each stage (s) of each check; generating each file and ranking it are in policy.json "
                   "(`files`)."), ""]
    lines += ["| task | seed | selection | demos | train | rollouts | mean length | final loss |",
              "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: |"]
    for r in rows:
        lines.append(f"| {r['task']} | {r['seed']} | {r['selection']} | {r['demos']} | {r['seconds']['train']:.0f} "
                     f"| {r['seconds']['rollouts']:.0f} | {r['mean_length']:.0f} | {r['final_loss']:.2f} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["lift", "can"], choices=list(TASKS))
    parser.add_argument("--per-operator", type=int, default=4, help="demos per operator in each generated file")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="file, L2D, draw, training and rollouts")
    parser.add_argument("--epochs", type=int, default=20, help="BC-RNN epochs of 100 steps (robomimic: 2000)")
    parser.add_argument("--episodes", type=int, default=20, help="rollouts per check")
    parser.add_argument("--set", dest="sets", action="append", default=[], help="FIELD=JSON for BCRNNConfig")
    parser.add_argument("--workers", type=int, default=2, help="rollout and generation processes")
    parser.add_argument("--l2d-config", type=json.loads, default={}, help="L2DConfig fields over the default")
    parser.add_argument("--data-dir", type=Path, default=Path("/tmp/discern-policy-bench"))
    parser.add_argument("--keep-other-tasks", action="store_true",
                        help="keep the rows of tasks this run does not measure from --results (one table, runs with "
                             "budgets of their own per task)")
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--table", type=Path, default=TABLE)
    args = parser.parse_args()
    command = "python bench/policy.py " + " ".join(sys.argv[1:])

    from worker.policy.check import run_policy_check, simulation_of
    from worker.policy.config import BCRNNConfig, check_field

    overrides = {}
    for item in args.sets:
        name, _, raw = item.partition("=")
        overrides[name] = check_field(name, json.loads(raw))
    rows: list[dict[str, Any]] = []
    files: list[dict[str, Any]] = []
    commands: dict[str, str] = {}
    if args.keep_other_tasks and args.results.exists():  # another run's tasks stay in the table
        previous = json.loads(args.results.read_text())
        rows = [r for r in previous["rows"] if r["task"] not in args.tasks]
        files = [f for f in previous["files"] if f["task"] not in args.tasks]
        commands = {t: c for t, c in previous.get("commands", {}).items() if t not in args.tasks}
        if "command" in previous:  # written before runs kept each other's tasks: one command for all its rows
            commands.update({r["task"]: previous["command"] for r in rows})
    commands.update(dict.fromkeys(args.tasks, command))
    began = time.monotonic()

    def save() -> None:
        args.results.write_text(json.dumps({"commands": commands, "files": files, "rows": rows}, indent=1) + "\n")
        args.table.write_text(markdown(rows, commands))

    for task in args.tasks:
        for seed in args.seeds:
            path, generated = ensure_file(args.data_dir, task, args.per_operator, seed, args.workers)
            say(f"{task} seed {seed}: {path.name}, generated in {generated:.0f} s" if generated
                else f"{task} seed {seed}: {path.name} (cached)")
            chosen, ranked, k, good = selections(path, seed, args.l2d_config)
            say(f"{task} seed {seed}: K = {k} of {len(chosen['all'])} candidates; L2D fit and rank "
                f"{ranked['l2d']:.0f} s ({len(good & set(chosen['l2d']))} good), SPARC {ranked['sparc']:.1f} s "
                f"({len(good & set(chosen['sparc']))} good)")
            files.append({"task": task, "seed": seed, "file": path.name, "k": k, "candidates": len(chosen["all"]),
                          "generate_seconds": round(generated, 1),
                          "rank_seconds": {m: round(s, 1) for m, s in ranked.items()}})
            config = BCRNNConfig(epochs=args.epochs, seed=seed, **overrides)
            from worker.demofile import DemoFile

            with DemoFile(path) as f:
                simulation = simulation_of(f.env_args, config.obs_keys)
            for selection in SELECTIONS:
                demos = chosen[selection]
                check = run_policy_check(path, demos, config, simulation=simulation, episodes=args.episodes,
                                         seed=seed, workers=args.workers)
                out = check.to_json()
                rows.append({"task": task, "seed": seed, "selection": selection, "demos": len(demos),
                             "good": len(good & set(demos)), "k": k, "successes": out["successes"],
                             "episodes": out["episodes"], "success_rate": out["success_rate"],
                             "interval_95": out["interval_95"], "mean_length": out["mean_length"],
                             "horizon": out["horizon"], "final_loss": out["final_loss"],
                             "training_curve": out["training_curve"], "seconds": out["seconds"],
                             "config": out["config"]})
                low, high = out["interval_95"]
                say(f"{task} seed {seed} {selection}: {out['successes']}/{out['episodes']} succeeded "
                    f"[{pct(low)}, {pct(high)}], mean length {out['mean_length']:.0f}/{out['horizon']}, final loss "
                    f"{out['final_loss']:.3f}; load {out['seconds']['load']:.1f} s, train "
                    f"{out['seconds']['train']:.0f} s, rollouts {out['seconds']['rollouts']:.0f} s; "
                    f"{time.monotonic() - began:.0f} s so far")
                save()
    say(f"done in {time.monotonic() - began:.0f} s: {args.results}, {args.table}")


if __name__ == "__main__":
    main()
