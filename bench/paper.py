"""The paper's tables on generated Lift and Square (and, unchanged, on a real robomimic MH file).

    python bench/paper.py [--seeds 0 1 2] [--tasks lift square] [--mh PATH/TO/square_mh.hdf5] [--steps N]
                          [--config '{"use_velocities": false}'] [--rows "Preference" "+ ensemble of 3"]

- Table 1, ablation (unseen demonstrators): Wasserstein distances between the critic's segment-score
  distributions of the unknown demos' true labels, and the good demos among the 50 chosen, for Preference, +S1,
  +position encoding, +S2 (= L2D as published), + synthetic tremor pairs, + the ensemble (= Discern's L2D, its
  default), and the preference baseline with tremor pairs.
- Familiar demonstrators: composition of the 50 demos chosen from `familiar_unknown`.
- Unseen demonstrators: composition of the 50 chosen from `unseen_unknown`, for every method, and for L2D as
  published, L2D as one model and the preference baseline with tremor pairs, so each departure's share of the
  lead shows.
`--config '{"tremor_pairs": 0, "ensemble_size": 1}'` leaves Discern's rows out; L2D is then the paper's.
`--rows` reruns only the named Table 1 rows (the baselines and the familiar table always run) and keeps the
other rows from the saved bench/results/paper_<task>.json, which must hold the same seeds, config and rows: every
row is seeded and deterministic on CPU, so a row that did not change need not be paid for again.
Means and spreads (standard deviation) over the seeds, beside the paper's figures. Datasets are generated into
bench/data/ when missing (`bench/sim_separability.py` makes the same files). Writes bench/results/paper_*.md.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from worker.demofile import DemoFile
from worker.l2d.config import L2DConfig
from worker.l2d.data import LABELS, Demo, Ranking, is_operator_key, labels_from_masks, load_demos
from worker.l2d.metrics import composition, roc_auc_good_vs_rest, wasserstein_distances
from worker.l2d.pipeline import L2D
from worker.methods import METHODS, make_method

HERE = Path(__file__).parent
TOP_K = 50
PAPER_ABLATION = {"Preference": (0.130, 0.143, 0.147, 0.420), "+ S1 contrastive": (0.337, 0.213, 0.414, 0.964),
                  "+ position encoding": (0.535, 0.649, 0.589, 1.773), "+ S2 contrastive (L2D)": (0.604, 0.848, 0.417, 1.869)}
PAPER_UNSEEN = {"naive": (18, 16, 16), "contrastive": (23, 20, 7), "preference": (27, 20, 3), "l2d": (39, 8, 3),
                "l2d as published (no tremor pairs)": (39, 8, 3), "oracle": (50, 0, 0)}
PUBLISHED_ROW, TREMOR_ROW = "+ S2 contrastive (L2D)", "+ tremor pairs"
PUBLISHED, ONE_MODEL = "l2d as published (no tremor pairs)", "l2d, one model (no ensemble)"
PAPER_FAMILIAR = {"naive": (68, 16, 16), "l2d": (93, 4, 3), "oracle": (100, 0, 0)}  # percent of the chosen
FAMILIAR_METHODS = ("l2d", "naive", "length", "action_variance", "oracle")


def ensemble_row(base: L2DConfig) -> str:
    return f"+ ensemble of {base.ensemble_size}"


def ablation_configs(base: L2DConfig) -> dict[str, Callable[[int], L2D]]:
    """Table 1's rows, each adding one part of L2D to the one above: the paper's four, then Discern's tremor
    pairs and ensemble where `base` has them (and the preference baseline with tremor pairs)."""
    from worker.baselines.neural import PreferenceRanker, preference_config

    single = base.replace(ensemble_size=1)
    published = single.replace(tremor_pairs=0.0)
    s1 = published.replace(use_s1=True, use_s2=False, position_encoding=False)
    rows = {
        "Preference": lambda seed: PreferenceRanker(base.replace(seed=seed)),
        "+ S1 contrastive": lambda seed: L2D(s1.replace(seed=seed)),
        "+ position encoding": lambda seed: L2D(s1.replace(position_encoding=True, seed=seed)),
        PUBLISHED_ROW: lambda seed: L2D(published.replace(seed=seed)),
    }
    if base.tremor_pairs > 0:
        rows[TREMOR_ROW] = lambda seed: L2D(single.replace(seed=seed))
    if base.ensemble_size > 1:
        rows[ensemble_row(base)] = lambda seed: L2D(base.replace(seed=seed))
    if base.tremor_pairs > 0:
        shaky_preference = preference_config(base).replace(tremor_pairs=base.tremor_pairs)
        rows["Preference + tremor pairs"] = lambda seed: L2D(shaky_preference.replace(seed=seed))
    return rows


def unseen_names(rows: Sequence[str], base: L2DConfig) -> dict[str, str]:
    """The unseen table's name of each ablation row it takes its models from: the last L2D row is `l2d`
    (Discern's default), the ones before it keep what they leave out."""
    last = ensemble_row(base) if base.ensemble_size > 1 else TREMOR_ROW if base.tremor_pairs > 0 else PUBLISHED_ROW
    names = {"Preference": "preference", PUBLISHED_ROW: PUBLISHED, TREMOR_ROW: ONE_MODEL,
             "Preference + tremor pairs": "preference + tremor pairs"}
    return {row: "l2d" if row == last else names[row] for row in rows if row == last or row in names}


def segment_scores_by_label(model: L2D, demos: list[Demo], truth: dict[str, str]) -> dict[str, np.ndarray]:
    lines = model.timelines(demos)
    return {label: np.concatenate([l.critic for l in lines if truth[l.demo] == label])
            for label in LABELS if any(truth[l.demo] == label for l in lines)}


def mean_spread(values) -> str:
    values = np.asarray(values, dtype=float)
    return f"{values.mean():.3f} ± {values.std():.3f}" if len(values) > 1 else f"{values.mean():.3f}"


def counts(values) -> str:
    values = np.asarray(values, dtype=float)
    return f"{values.mean():.1f} ± {values.std():.1f}" if len(values) > 1 else f"{values.mean():.0f}"


SPLITS = ("unseen_known", "unseen_unknown", "familiar_known", "familiar_unknown")


def paper_splits(masks: dict[str, list[str]]) -> dict[str, list[str]]:
    """The paper's two splits: the file's own filter keys where it has them (generated data), else derived
    from robomimic MH's operator keys (`better_operator_1` ...): operators `_1` known and `_2` unseen, and
    for the familiar split half of every operator's demos, drawn with a fixed seed."""
    if all(name in masks for name in SPLITS):
        return {name: masks[name] for name in SPLITS}
    operators = {key: demos for key, demos in masks.items() if is_operator_key(key)}
    if not operators:
        raise SystemExit("the file has neither the paper's split filter keys nor robomimic's *_operator_N keys")
    rng = np.random.default_rng(0)
    known = {d for key in sorted(operators) for d in rng.permutation(operators[key])[: len(operators[key]) // 2]}
    everything = sorted({d for demos in operators.values() for d in demos}, key=lambda d: int(d.split("_")[-1]))
    return {"unseen_known": [d for key, demos in operators.items() if key.endswith("_1") for d in demos],
            "unseen_unknown": [d for key, demos in operators.items() if key.endswith("_2") for d in demos],
            "familiar_known": [d for d in everything if d in known],
            "familiar_unknown": [d for d in everything if d not in known]}


def run(path: Path, seeds: list[int], base: L2DConfig, log, only: Sequence[str] | None = None) -> dict:
    with DemoFile(path) as f:
        truth = labels_from_masks(f.masks)
        names = paper_splits(f.masks)
    split = {name: load_demos(path, demos=names[name], obs_keys=base.obs_keys, labels=truth) for name in SPLITS}
    # The methods see the unknown demos without labels; only the oracle is handed them.
    blind = {name: [Demo(d.name, d.obs, d.actions) for d in demos] for name, demos in split.items()}
    result = {"ablation": {}, "unseen": {}, "familiar": {}, "seconds": {}}
    rows = {row: build for row, build in ablation_configs(base).items() if only is None or row in only}
    names = unseen_names(list(rows), base)
    for seed in seeds:
        for row, build in rows.items():
            started = time.monotonic()
            model = build(seed).fit(split["unseen_known"])
            distances = wasserstein_distances(segment_scores_by_label(model, blind["unseen_unknown"], truth))
            result["ablation"].setdefault(row, []).append(distances)
            result["seconds"].setdefault(row, []).append(time.monotonic() - started)
            chosen = _selection(model, blind["unseen_unknown"], truth)
            result.setdefault("ablation_selection", {}).setdefault(row, []).append(chosen)
            name = names.get(row)
            if name:
                result["unseen"].setdefault(name, []).append(chosen)
            log(f"seed {seed} {row}: total {distances['total']:.3f}, {chosen['composition']} "
                f"({time.monotonic() - started:.0f} s)")
        for method in METHODS:
            if method in ("l2d", "preference"):
                continue
            model = make_method(method, base.replace(seed=seed))
            model.fit(split["unseen_known"])
            demos = split["unseen_unknown"] if method == "oracle" else blind["unseen_unknown"]
            result["unseen"].setdefault(method, []).append(_selection(model, demos, truth))
            log(f"seed {seed} unseen {method}: {result['unseen'][method][-1]['composition']}")
        for method in FAMILIAR_METHODS:
            model = make_method(method, base.replace(seed=seed))
            model.fit(split["familiar_known"])
            demos = split["familiar_unknown"] if method == "oracle" else blind["familiar_unknown"]
            result["familiar"].setdefault(method, []).append(_selection(model, demos, truth))
            log(f"seed {seed} familiar {method}: {result['familiar'][method][-1]['composition']}")
    return result


def check_mergeable(saved: dict, seeds: list[int], config: dict, rows: Sequence[str]) -> None:
    """Refuse, before any training, to mix rows of other seeds or another config into one table, or to drop
    saved rows this version of the table does not have (a renamed row, say)."""
    if saved.get("seeds") != seeds:
        raise SystemExit(f"--rows: the saved results are for seeds {saved.get('seeds')}, not {seeds}; "
                         "pass those seeds or run every row")
    if "config" in saved and saved["config"] != config:
        changed = sorted(k for k in config if saved["config"].get(k) != config[k])
        raise SystemExit(f"--rows: the saved results were made with another config ({', '.join(changed)} "
                         "differ); run every row")
    unknown = [row for row in saved.get("ablation", {}) if row not in rows]
    if unknown:
        raise SystemExit(f"--rows: the saved results hold rows this table does not have: "
                         f"{', '.join(map(repr, unknown))}; run every row")


def merge(saved: dict, fresh: dict, base: L2DConfig) -> dict:
    """`saved` with the rows and methods that `fresh` reran replaced, in Table 1's order; the unseen table's
    L2D-row entries are derived again from the rows, since which row is called `l2d` depends on `base`."""
    order = list(ablation_configs(base))
    merged = {"seeds": fresh["seeds"], "config": fresh["config"]}
    for table in ("ablation", "ablation_selection", "seconds"):
        both = {**saved.get(table, {}), **fresh[table]}
        merged[table] = {row: both[row] for row in order if row in both}
    row_names = set(unseen_names(order, base).values()) | {"l2d", PUBLISHED, ONE_MODEL}
    for table in ("unseen", "familiar"):
        merged[table] = {**saved.get(table, {}), **fresh[table]}
    merged["unseen"] = {m: runs for m, runs in merged["unseen"].items() if m not in row_names}
    for row, name in unseen_names(list(merged["ablation_selection"]), base).items():
        merged["unseen"][name] = merged["ablation_selection"][row]
    return merged


def _selection(model, demos: list[Demo], truth: dict[str, str]) -> dict:
    scores = model.score(demos)
    ranking = Ranking.from_scores(model.name, scores, top_k=TOP_K)
    return {"composition": composition(ranking.selected, truth), "auc": roc_auc_good_vs_rest(scores, truth)}


def markdown(title: str, result: dict, seeds: list[int], base: L2DConfig) -> str:
    lines = [f"# {title}", "", (f"Seeds {seeds}; top {TOP_K}; steps: contrastive {base.contrastive_steps}, "
             f"critic {base.critic_steps}; features: {', '.join(base.obs_keys)}"
             f"{' + velocities' if base.use_velocities else ''}{' + accelerations' if base.use_accelerations else ''}"
             f"{' + actions' if base.use_actions else ''}; "
             f"encoder {'fine-tuned with' if base.train_encoder_with_critic else 'frozen for'} the critic; "
             f"synthetic tremor pairs: {f'{base.tremor_pairs:g} per labelled pair' if base.tremor_pairs else 'none'}; "
             f"ensemble of {base.ensemble_size}; "
             "mean ± standard deviation over seeds. Paper's figures (robomimic Square MH) in brackets."), "",
             "## Table 1: ablation, unseen demonstrators (Wasserstein distances, standardised scores)", "",
             "| method | good vs okay | good vs bad | okay vs bad | total | good of 50 | fit seconds |",
             "| --- | --- | --- | --- | --- | --- | ---: |"]
    for row, runs in result["ablation"].items():
        paper = PAPER_ABLATION.get(row, (None,) * 4)
        cells = [mean_spread([r[k] for r in runs]) + (f" [{p}]" if p is not None else "")
                 for k, p in zip(("good/okay", "good/bad", "okay/bad", "total"), paper)]
        chosen = result.get("ablation_selection", {}).get(row)
        cells.append(counts([r["composition"]["good"] for r in chosen]) if chosen else "-")
        lines.append(f"| {row} | " + " | ".join(cells) + f" | {np.mean(result['seconds'][row]):.0f} |")
    for name, key, paper in (("Unseen demonstrators", "unseen", PAPER_UNSEEN),
                             ("Familiar demonstrators", "familiar", PAPER_FAMILIAR)):
        unit = "of 50" if key == "unseen" else "% of the chosen in the paper"
        lines += ["", f"## {name}: composition of the top {TOP_K} chosen from {key}_unknown ({unit})", "",
                  "| method | good | okay | bad | ROC-AUC good vs rest | paper good / okay / bad |",
                  "| --- | --- | --- | --- | --- | --- |"]
        first = [m for m in ("l2d", ONE_MODEL, PUBLISHED, "preference", "preference + tremor pairs")
                 if m in result[key]]
        for method in first + [m for m in result[key] if m not in first]:
            runs = result[key][method]
            cells = [counts([r["composition"][label] for r in runs]) for label in LABELS]
            ref = "/".join(str(x) for x in paper[method]) if method in paper else "-"
            lines.append(f"| {method} | " + " | ".join(cells) + f" | {mean_spread([r['auc'] for r in runs])} | {ref} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--tasks", nargs="+", default=["lift", "square"])
    parser.add_argument("--mh", type=Path, help="a real robomimic MH file; splits come from its *_operator_N filter keys")
    parser.add_argument("--steps", type=int, help="critic steps (contrastive gets half); default: L2DConfig's")
    parser.add_argument("--data-dir", type=Path, default=HERE / "data")
    parser.add_argument("--render", action="store_true",
                        help="rewrite bench/results/paper_<task>.md from its .json instead of running")
    parser.add_argument("--rows", nargs="+", metavar="ROW",
                        help="rerun only these Table 1 rows and keep the others from the saved results")
    parser.add_argument("--config", default="{}", help="L2DConfig fields as JSON, for every method, e.g. "
                        "'{\"use_velocities\": false}'")
    args = parser.parse_args()
    base = L2DConfig.from_json({"device": "auto", **json.loads(args.config)})
    if args.steps:
        base = base.replace(critic_steps=args.steps, contrastive_steps=max(1, args.steps // 2))
    unknown_rows = sorted(set(args.rows or ()) - set(ablation_configs(base)))
    if unknown_rows:
        parser.error(f"--rows: no such row {', '.join(map(repr, unknown_rows))}; "
                     f"rows: {', '.join(map(repr, ablation_configs(base)))}")
    config = json.loads(json.dumps(base.to_json()))  # as the saved file holds it: lists, not tuples
    earlier: dict[str, dict] = {}  # with --rows, each dataset's saved results, checked before any work
    for name in ([args.mh.stem] if args.mh else args.tasks) if args.rows else []:
        saved = HERE / "results" / f"paper_{name}.json"
        if not saved.exists():
            raise SystemExit(f"--rows: no saved results in {saved} to keep the other rows from")
        earlier[name] = json.loads(saved.read_text())
        check_mergeable(earlier[name], args.seeds, config, list(ablation_configs(base)))
    datasets = [(args.mh.stem, args.mh)] if args.mh else []
    for task in [] if args.mh else args.tasks:
        path = args.data_dir / f"{task}_mh_50x6_seed0.hdf5"
        if not path.exists():
            from worker.sim.generate import generate

            args.data_dir.mkdir(parents=True, exist_ok=True)
            generate(task, 50, 0, path)
        datasets.append((task, path))
    (HERE / "results").mkdir(exist_ok=True)
    for name, path in datasets:
        saved = HERE / "results" / f"paper_{name}.json"
        if args.render:  # only rewrite the markdown from the figures of an earlier run
            result = json.loads(saved.read_text())
            seeds = result.get("seeds", args.seeds)
            (HERE / "results" / f"paper_{name}.md").write_text(
                markdown(f"Paper tables on {name} ({path.name})", result, seeds, base))
            continue
        result: dict = {}
        for done, seed in enumerate(args.seeds, 1):  # the tables are rewritten after every seed
            one = run(path, [seed], base, log=lambda m, n=name: print(f"[{n}] {m}", flush=True), only=args.rows)
            for table, rows in one.items():
                for row, runs in rows.items():
                    result.setdefault(table, {}).setdefault(row, []).extend(runs)
            result["seeds"], result["config"] = args.seeds[:done], config
            if name in earlier and done < len(args.seeds):
                continue  # rows of some seeds cannot sit beside the saved rows of all of them
            whole = merge(earlier[name], result, base) if name in earlier else result
            text = markdown(f"Paper tables on {name} ({path.name})", whole, whole["seeds"], base)
            (HERE / "results" / f"paper_{name}.md").write_text(text)
            saved.write_text(json.dumps(whole, indent=1))
        print(text)


if __name__ == "__main__":
    main()
