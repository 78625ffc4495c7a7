"""The operator zoo bench: every method on N zoo worlds per task, both splits, good demos among the top K.

    python bench/zoo.py --task lift [--worlds 8] [--per-operator 20] [--splits unseen familiar]
                        [--entries sparc l2d ...] [--ensemble-size 1] [--jobs 2] [--report-only]

A zoo world (worker/sim/zoo.py) is six operators drawn at random with style independent of quality, so a method
that ranks many worlds well has learnt quality rather than one population's style. For each world and split,
each entry fits on `<split>_known` (label-free ones fit nothing) and ranks `<split>_unknown`; K is the number
of good demos there, so a perfect ranking scores K of K. Entries: the label-free rivals, the other baselines,
Discern's L2D with every departure from the paper switched off one at a time, and L2D as published.

Worlds are generated once into bench/data/zoo/ (TASK_zooW_pP.hdf5 and its .operators.json; the seconds each
took go to generation.json); every result is appended to bench/data/zoo/results.jsonl, keyed by world, split,
method and full config, so a rerun computes only what is missing (and `--report-only` none). The tables go to
bench/results/zoo_TASK.md: per entry the mean share of good demos in the top K, the worst world, the mean
ROC-AUC (good against the rest) and, for L2D rows, in how many worlds it beat the best rival.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
DATA = HERE / "data" / "zoo"
RESULTS = DATA / "results.jsonl"
SPLITS = ("unseen", "familiar")
LABEL_FREE = ("sparc", "jerk", "psd", "length", "action_variance", "naive")
# L2D as published: no derivative channels, a frozen encoder under the critic, no tremor pairs, one model, the
# GMM's most probable component and the share of good segments as the score.
PUBLISHED = {"use_velocities": False, "use_accelerations": False, "train_encoder_with_critic": False,
             "tremor_pairs": 0.0, "gmm_assignment": "most_probable", "scoring": "fraction_good"}
# Discern's departures from the paper, each switched off alone (the ensemble is the --ensemble-size budget).
DEPARTURES_OFF = {
    "l2d - velocity channels": {"use_velocities": False},
    "l2d - acceleration channels": {"use_accelerations": False},
    "l2d - encoder fine-tuning": {"train_encoder_with_critic": False},
    "l2d - tremor pairs": {"tremor_pairs": 0.0},
    "l2d - mean-critic scoring": {"scoring": "fraction_good"},
}

# Departures under trial, switched on one at a time over the default.
CANDIDATES = {
    "l2d + style augmentation": {"style_copies": 2},
    "l2d + style augmentation - tremor pairs": {"style_copies": 2, "tremor_pairs": 0.0},
    "l2d + per-demo derivatives": {"derivative_scale": "per_demo"},
    "l2d + per-demo derivatives - tremor pairs": {"derivative_scale": "per_demo", "tremor_pairs": 0.0},
}


def entries() -> dict[str, tuple[str, dict]]:
    """Every row of the tables: name -> (method, L2DConfig overrides)."""
    rows: dict[str, tuple[str, dict]] = {name: (name, {}) for name in LABEL_FREE}
    rows["preference"] = ("preference", {})
    rows["l2d"] = ("l2d", {})
    rows.update({name: ("l2d", change) for name, change in DEPARTURES_OFF.items()})
    rows["l2d as published"] = ("l2d", PUBLISHED)
    rows.update({name: ("l2d", change) for name, change in CANDIDATES.items()})
    return rows


def world_path(task: str, world: int, per_operator: int) -> Path:
    return DATA / f"{task}_zoo{world}_p{per_operator}.hdf5"


def ensure_world(task: str, world: int, per_operator: int, workers: int, log) -> Path:
    """The world's file, generated (and its generation time recorded) if it is not there yet."""
    from worker.sim.generate import generate, sidecar_path

    path = world_path(task, world, per_operator)
    if path.exists():
        return path
    DATA.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.stem + ".partial.hdf5")
    log(f"generating {path.name} ...")
    report = generate(task, per_operator, seed=world, out=partial, workers=workers, zoo=world)
    sidecar_path(partial).rename(sidecar_path(path))
    partial.rename(path)
    times_file = DATA / "generation.json"
    times = json.loads(times_file.read_text()) if times_file.exists() else {}
    times[path.name] = {"seconds": round(report.seconds, 1), "demos": report.demos, "workers": workers}
    times_file.write_text(json.dumps(times, indent=1))
    log(f"  {report.demos} demos in {report.seconds:.0f} s")
    return path


def job_key(task: str, world: int, per_operator: int, split: str, method: str, config: dict) -> str:
    blob = json.dumps([task, world, per_operator, split, method, config], sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def run_one(path: str, split: str, method_name: str, config_json: dict) -> dict:
    """Fit on `<split>_known`, rank `<split>_unknown`; the measures of that ranking."""
    from worker.demofile import DemoFile
    from worker.l2d.config import L2DConfig
    from worker.l2d.data import Ranking, labels_from_masks, load_demos
    from worker.l2d.metrics import composition, roc_auc_good_vs_rest
    from worker.methods import make_method

    config = L2DConfig.from_json(config_json)
    with DemoFile(path) as f:
        truth = labels_from_masks(f.masks)
        operator_of = {d: key for key, demos in f.masks.items()
                       if "_operator_" in key and not key.endswith(("_train", "_valid")) for d in demos}
    known = load_demos(path, filter_key=f"{split}_known", obs_keys=config.obs_keys, labels=truth)
    unknown = load_demos(path, filter_key=f"{split}_unknown", obs_keys=config.obs_keys)
    started = time.monotonic()
    method = make_method(method_name, config)
    method.fit(known)
    fit_seconds = time.monotonic() - started
    scores = method.score(unknown)
    k = sum(truth[d.name] == "good" for d in unknown)
    ranking = Ranking.from_scores(method_name, scores, top_k=k)
    chosen = defaultdict(int)
    for demo in ranking.selected:
        chosen[operator_of.get(demo, "?")] += 1
    return {"k": k, "top_k": composition(ranking.selected, truth), "roc_auc": roc_auc_good_vs_rest(scores, truth),
            "fit_seconds": round(fit_seconds, 1), "chosen_by_operator": dict(sorted(chosen.items()))}


def load_results() -> dict[str, dict]:
    """Saved results by key, the key recomputed with fields added to L2DConfig since at their defaults (a new
    departure comes switched off, so a saved run is what the new config with it off would give)."""
    from worker.l2d.config import L2DConfig

    if not RESULTS.exists():
        return {}
    rows = [json.loads(line) for line in RESULTS.read_text().splitlines() if line.strip()]
    return {job_key(row["task"], row["world"], row["per_operator"], row["split"], row["method"],
                    L2DConfig.from_json(row["config"]).to_json()): row for row in rows}


def precision(row: dict) -> float:
    return row["top_k"]["good"] / row["k"]


def markdown(task: str, worlds: list[int], per_operator: int, splits: list[str], rows: dict[str, dict],
             budget: str) -> str:
    """The tables: one per split, entries as rows."""
    lines = [f"# Operator zoo, {task}: {len(worlds)} worlds (zoo seeds {worlds[0]}-{worlds[-1]}), "
             f"{per_operator} demos per operator", "",
             "Generated by `python bench/zoo.py --task " + task + f" --worlds {len(worlds)} --per-operator "
             f"{per_operator}` ({budget}). Each world: six operators drawn from the zoo (worker/sim/zoo.py), "
             "fit on `<split>_known`, rank `<split>_unknown`; K = the good demos there "
             f"({per_operator} per world). "
             "Top K: share of the K chosen that are good, mean over worlds and worst world; "
             "ROC-AUC good vs rest, mean. For L2D rows: worlds where it chose more good demos than the best "
             "rival (the best label-free or baseline row by mean).", ""]
    for split in splits:
        table = {name: by_world for name, by_world in rows.items()
                 if all((split, w) in by_world for w in worlds)}
        if not table:
            continue
        means = {name: np.mean([precision(table[name][(split, w)]) for w in worlds]) for name in table}
        rivals = [name for name in table if not name.startswith("l2d")]
        best_rival = max(rivals, key=lambda name: means[name]) if rivals else None
        lines += [f"## {split} demonstrators", "",
                  "| method | top K good, mean | worst world | ROC-AUC | beats best rival | fit s | per world |",
                  "| --- | ---: | ---: | ---: | ---: | ---: | --- |"]
        for name, by_world in table.items():
            shares = [precision(by_world[(split, w)]) for w in worlds]
            aucs = [by_world[(split, w)]["roc_auc"] for w in worlds]
            fit = np.mean([by_world[(split, w)]["fit_seconds"] for w in worlds])
            wins = ""
            if name.startswith("l2d") and best_rival:
                won = sum(by_world[(split, w)]["top_k"]["good"] > table[best_rival][(split, w)]["top_k"]["good"]
                          for w in worlds)
                wins = f"{won} of {len(worlds)}"
            per_world = " ".join(str(by_world[(split, w)]["top_k"]["good"]) for w in worlds)
            mark = " (best rival)" if name == best_rival else ""
            lines.append(f"| {name}{mark} | {np.mean(shares):.1%} | {min(shares):.0%} | {np.mean(aucs):.3f} | "
                         f"{wins} | {fit:.0f} | {per_world} |")
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    from worker.l2d.config import L2DConfig
    from worker.methods import METHODS

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="lift", choices=["lift", "can", "square"])
    parser.add_argument("--worlds", type=int, default=8, help="zoo worlds 0 .. N-1")
    parser.add_argument("--per-operator", type=int, default=20)
    parser.add_argument("--splits", nargs="+", default=list(SPLITS), choices=SPLITS)
    parser.add_argument("--entries", nargs="+", default=None, help="rows to run (default: all)")
    parser.add_argument("--ensemble-size", type=int, default=1, help="the L2D rows' ensemble (default 1: budget)")
    parser.add_argument("--config", default="{}", help="L2DConfig overrides for every learned row, as JSON")
    parser.add_argument("--jobs", type=int, default=2, help="fits run side by side, one thread each")
    parser.add_argument("--report-only", action="store_true", help="write the tables from saved results only")
    args = parser.parse_args()

    def log(message: str) -> None:
        print(message, flush=True)

    every = entries()
    chosen = args.entries or list(every)
    unknown = [name for name in chosen if name not in every or every[name][0] not in METHODS]
    if unknown:
        parser.error(f"unknown or unavailable entries: {', '.join(unknown)}; choose from {', '.join(every)}")
    worlds = list(range(args.worlds))
    base = {**json.loads(args.config), "ensemble_size": args.ensemble_size, "ensemble_processes": 1,
            "cpu_threads": 1}
    # label-free rows read no config beyond the obs keys: keyed on the defaults, so they run once
    configs = {name: L2DConfig().to_json() if name in LABEL_FREE
               else L2DConfig.from_json({**base, **every[name][1]}).to_json() for name in chosen}
    if not args.report_only:
        paths = {w: ensure_world(args.task, w, args.per_operator, args.jobs, log) for w in worlds}
        done = load_results()
        todo = []
        for w in worlds:
            for split in args.splits:
                for name in chosen:
                    key = job_key(args.task, w, args.per_operator, split, every[name][0], configs[name])
                    if key not in done:
                        todo.append((key, w, split, name))
        log(f"{len(todo)} runs to do")
        started = time.monotonic()
        with ProcessPoolExecutor(max_workers=args.jobs) as pool:
            futures = {pool.submit(run_one, str(paths[w]), split, every[name][0], configs[name]): (key, w, split, name)
                       for key, w, split, name in todo}
            for number, future in enumerate(as_completed(futures), 1):
                key, w, split, name = futures[future]
                result = future.result()
                row = {"key": key, "task": args.task, "world": w, "per_operator": args.per_operator, "split": split,
                       "entry": name, "method": every[name][0], "config": configs[name], **result}
                with RESULTS.open("a") as out:
                    out.write(json.dumps(row) + "\n")
                log(f"[{number}/{len(todo)} {time.monotonic() - started:.0f} s] world {w} {split} {name}: "
                    f"{result['top_k']['good']} of {result['k']} good, ROC-AUC {result['roc_auc']:.3f}")
    saved = load_results()
    rows: dict[str, dict] = {}
    for name in chosen:
        for w in worlds:
            for split in args.splits:
                key = job_key(args.task, w, args.per_operator, split, every[name][0], configs[name])
                if key in saved:
                    rows.setdefault(name, {})[(split, w)] = saved[key]
    budget = f"L2D rows: ensemble of {args.ensemble_size}" + (f", config {args.config}" if args.config != "{}" else "")
    text = markdown(args.task, worlds, args.per_operator, args.splits, rows, budget)
    out = HERE / "results" / f"zoo_{args.task}.md"
    out.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
