"""The operator zoo bench: every method on N zoo worlds per task, both splits, good demos among the top K.

    python bench/zoo.py --task lift [--worlds 8] [--per-operator 20] [--splits unseen familiar]
                        [--entries sparc l2d ...] [--ensemble-size 1] [--jobs 2] [--report-only]
                        [--run-worlds 0 3] [--rescore-saved] [--out FILE.md]

A zoo world (worker/sim/zoo.py) is six operators drawn at random with style independent of quality, so a method
that ranks many worlds well has learnt quality rather than one population's style. For each world and split,
each entry fits on `<split>_known` (label-free ones fit nothing) and ranks `<split>_unknown`; K is the number
of good demos there, so a perfect ranking scores K of K. Entries: the label-free rivals (two also with L2D's
propagation over style neighbours, to show what pooling alone buys), the other baselines, Discern's L2D with
every departure from the paper switched off one at a time, L2D as published, and a ceiling that reads the
ground truth (fewest true faults first). Entries that differ only in L2D's scoring fields share one fit.

A world's cue table (bench/results/zoo_cues/, in git: what scoring reads of its demos, their truth and splits,
and each demo's track) is written the first time a row rescores a fit's saved critic scores, and again, with the
tracks, for a world on disk whose table has none; from then on such rows need neither a fit nor the world's
file, so a change to how the cues are read, or, where the tracks are kept, computed, is judged on every world
with a table in seconds (`--rescore-saved` scores the saved rows again under the code as it is).

Worlds are generated once into bench/data/zoo/ (TASK_zooW_pP.hdf5 and its .operators.json; the seconds each
took go to bench/results/zoo_generation.json); every result is appended to bench/results/zoo_results.jsonl (in
git, so results outlive the worlds), keyed by world, split, method and full config, so a rerun computes only
what is missing (and `--report-only` none). The tables go to
bench/results/zoo_TASK.md: per entry the mean share of good demos in the top K, the worst world, the mean
ROC-AUC (good against the rest) and, for L2D rows, in how many worlds it beat the best rival.
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import multiprocessing
import time
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from worker.l2d.data import CUE_NAMES

HERE = Path(__file__).parent
DATA = HERE / "data" / "zoo"
RESULTS = HERE / "results" / "zoo_results.jsonl"  # kept in git: results outlive the worlds (19 MB each)
GENERATION_TIMES = HERE / "results" / "zoo_generation.json"
SPLITS = ("unseen", "familiar")
LABEL_FREE = ("sparc", "jerk", "psd", "length", "action_variance", "naive")
# Label-free rivals also run with L2D's propagation over style neighbours (worker/l2d/propagation.py, the
# default beta and neighbours), to show what the pooling alone buys and what the labels add to it.
POOLED_RIVALS = ("sparc", "length")
POOLED = "+propagation"  # the method suffix of such a row
TRUE_FAULTS = "fewest faults"  # a ceiling, not a method: ranks by the sidecar's true fault counts
# L2D as published: no derivative channels, a frozen encoder under the critic, no tremor pairs, one model, the
# GMM's most probable component and the share of good segments as the score.
PUBLISHED = {"use_velocities": False, "use_accelerations": False, "train_encoder_with_critic": False,
             "tremor_pairs": 0.0, "gmm_assignment": "most_probable", "scoring": "fraction_good",
             "task_cues": False, "critic_gate": False, "propagation": 0.0, "anchor_labels": False}
# Discern's departures from the paper, each switched off alone (the ensemble is the --ensemble-size budget).
DEPARTURES_OFF = {
    "l2d - velocity channels": {"use_velocities": False},
    "l2d - acceleration channels": {"use_accelerations": False},
    "l2d - mean-critic scoring": {"scoring": "fraction_good"},
    "l2d - task cues": {"task_cues": False},
    "l2d - style propagation": {"propagation": 0.0},
    "l2d - critic gate": {"critic_gate": False},
    "l2d, cues as measured": {"cue_view": "level"},
    "l2d, every cue against the best, checked (the default until 2026-12-23)": {"cue_view": "shortfall",
                                                                               "cue_significance": 0.05},
    # the default until 2026-12-16
    "l2d, cues as measured, unchecked, tremor pairs": {"cue_view": "level", "cue_significance": 1.0,
                                                       "tremor_pairs": 0.5},
    "l2d - task cues - style propagation": {"task_cues": False, "critic_gate": False, "propagation": 0.0,
                                            "anchor_labels": False},
}

# Departures under trial, switched on one at a time over the default.
CANDIDATES = {
    "l2d + cue chance check (the default until 2026-12-24)": {"cue_significance": 0.05},
    "l2d, lifts counted at any height (height swings for relifts, the default until 2026-12-24)": {
        "ignored_cues": ["relifts", "stalls"]},
    "l2d without mid-task stalls (the default until 2026-12-24)": {"ignored_cues": ["height_swings", "stalls"]},
    "l2d + encoder fine-tuning": {"train_encoder_with_critic": True},
    "l2d + tremor pairs": {"tremor_pairs": 0.5},
    "l2d + cue spread": {"cue_view": "spread"},
    "l2d, cues as measured and against the best": {"cue_view": "both"},
    "l2d, cue view chosen on a held-out level": {"cue_view": "validated"},
    "l2d, cues as measured and against the best, averaged": {"cue_view": "blend"},
    "l2d, propagation to its fixed point (the default until 2026-12-24)": {"propagation_steps": 0},
    "l2d, 16 propagation steps": {"propagation_steps": 16},
    "l2d, propagation 0.8": {"propagation": 0.8},
    "l2d, propagation 0.9": {"propagation": 0.9},
    "l2d, 10 style neighbours": {"neighbours": 10},
    "l2d - label anchors": {"anchor_labels": False},
    "l2d + style augmentation": {"style_copies": 2},
    "l2d + per-demo derivatives": {"derivative_scale": "per_demo"},
    "l2d, bfloat16": {"precision": "bfloat16"},
}


def entries() -> dict[str, tuple[str, dict]]:
    """Every row of the tables: name -> (method, L2DConfig overrides)."""
    rows: dict[str, tuple[str, dict]] = {name: (name, {}) for name in LABEL_FREE}
    rows.update({f"{name} + style propagation": (f"{name}{POOLED}", {}) for name in POOLED_RIVALS})
    rows[f"{TRUE_FAULTS} (ground truth)"] = (TRUE_FAULTS, {})
    # the preference critic as published: Discern's scoring departures are L2D's, and rows with them scored the
    # same as L2D's on the unseen split, where the critic gate leaves the critic out
    rows["preference"] = ("preference", {"task_cues": False, "critic_gate": False, "propagation": 0.0,
                                         "anchor_labels": False})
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
    times = json.loads(GENERATION_TIMES.read_text()) if GENERATION_TIMES.exists() else {}
    times[path.name] = {"seconds": round(report.seconds, 1), "demos": report.demos, "workers": workers}
    GENERATION_TIMES.write_text(json.dumps(times, indent=1))
    log(f"  {report.demos} demos in {report.seconds:.0f} s")
    return path


def job_key(task: str, world: int, per_operator: int, split: str, method: str, config: dict) -> str:
    blob = json.dumps([task, world, per_operator, split, method, config], sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def run_one(path: str, split: str, method_name: str, variants: dict[str, dict]) -> dict[str, dict]:
    """Fit on `<split>_known` once, rank `<split>_unknown` under each variant config (they differ only in
    SCORING_FIELDS); the measures of each ranking, by variant key."""
    from worker.demofile import DemoFile
    from worker.l2d.config import L2DConfig
    from worker.l2d.cues import position_key
    from worker.l2d.data import labels_from_masks, load_demos, operators_from_masks
    from worker.l2d.evidence import fit_evidence, novelty
    from worker.l2d.propagation import signatures_of
    from worker.methods import make_method

    configs = {key: L2DConfig.from_json(config_json) for key, config_json in variants.items()}
    config = next(iter(configs.values()))
    with DemoFile(path) as f:
        truth = labels_from_masks(f.masks)
        operator_of = operators_from_masks(f.masks)
    known = load_demos(path, filter_key=f"{split}_known", obs_keys=config.obs_keys, labels=truth)
    unknown = load_demos(path, filter_key=f"{split}_unknown", obs_keys=config.obs_keys)
    started = time.monotonic()
    pooled = method_name.endswith(POOLED)
    method = None if method_name == TRUE_FAULTS else make_method(method_name.removesuffix(POOLED), config)
    if method is not None:
        method.fit(known)
    fit_seconds = time.monotonic() - started
    hand = position_key(config.obs_keys)
    styles = signatures_of(unknown, hand)
    world = {"purity": _style_purity(styles, [operator_of.get(d.name, "?") for d in unknown], config.neighbours),
             "novelty": round(novelty(styles, signatures_of(known, hand)), 4)}
    # the labels' evidence (cue weights under every view, with their chance check) once per fit, not per row
    evidence = fit_evidence(known, config.obs_keys) if method_name == "l2d" else None
    results = {}
    for key, variant in configs.items():
        if method is None:
            scores = _fewest_faults(path, unknown)
        else:
            if method_name == "l2d":  # the variants differ in scoring fields; other methods keep their own config
                method.config = variant
            scores = method.score(unknown)
        if pooled:
            scores = _pooled(scores, dict(zip([d.name for d in unknown], styles)), L2DConfig())
        results[key] = _measures(method_name, scores, truth, operator_of, fit_seconds, world,
                                 _chance(evidence, variant))
    return results


def rescore_one(table_path: str, split: str, variants: dict[str, dict], saved_critic: dict) -> dict[str, dict]:
    """The measures of `<split>_unknown` ranked under each variant config from `saved_critic` (an L2D row of
    the same fit scored with every scoring departure off), by variant key: nothing is fitted, since the fit
    would give those critic scores again (seeded, deterministic on CPU), and what scoring reads of the demos
    comes from the world's cue table (write_cue_table), so the world's file is not needed. Variants that read
    a cue the table has not measured (added since, with no tracks kept to compute it from) are left out."""
    from worker.l2d.config import L2DConfig
    from worker.l2d.data import DemoScore
    from worker.l2d.evidence import DemoCues, LabelledEvidence, combine_cues, novelty

    configs = {key: L2DConfig.from_json(config_json) for key, config_json in variants.items()}
    table = read_cue_table(Path(table_path))
    known, unknown = table[f"{split}_known"], table[f"{split}_unknown"]
    names = [str(n) for n in table["names"]]
    truth = dict(zip(names, map(str, table["truth"])))
    operator_of = dict(zip(names, map(str, table["operators"])))
    labelled = LabelledEvidence(DemoCues(table["cues"][known], table["styles"][known]),
                                [truth[names[i]] for i in known])
    ranked = DemoCues(table["cues"][unknown], table["styles"][unknown])
    ranked_names = [names[i] for i in unknown]
    critic = np.array([saved_critic["scores"][n] for n in ranked_names])
    config = next(iter(configs.values()))
    world = {"purity": _style_purity(ranked.styles, [operator_of[n] for n in ranked_names], config.neighbours),
             "novelty": round(novelty(ranked.styles, table["styles"][known]), 4)}
    results = {}
    for key, variant in configs.items():
        if variant.task_cues and set(map(str, table["missing_cues"])) - set(variant.ignored_cues):
            continue  # it reads a cue the table has not measured
        final = combine_cues(variant, ranked, critic, labelled)
        scores = [DemoScore(n, float(v)) for n, v in zip(ranked_names, final)]
        results[key] = _measures("l2d", scores, truth, operator_of, saved_critic["fit_seconds"], world,
                                 _chance(labelled, variant))
    return results


def _chance(evidence, config) -> dict[str, float] | None:
    """The p-value of the labels' cue weights under each view, the config's ignored cues left out."""
    from worker.l2d.evidence import CUE_VIEWS

    if evidence is None:
        return None
    return {view: weights.p_value for view in CUE_VIEWS
            if (weights := evidence.weights(view, checked=True, ignored=config.ignored_cues))}


def _measures(method_name: str, scores: list, truth: dict[str, str], operator_of: dict[str, str],
              fit_seconds: float, world: dict, chance: dict | None) -> dict:
    """One row's figures: good demos among the top K (K = the good demos ranked), by operator, ROC-AUC."""
    from worker.l2d.data import Ranking
    from worker.l2d.metrics import composition, roc_auc_good_vs_rest

    k = sum(truth[s.demo] == "good" for s in scores)
    ranking = Ranking.from_scores(method_name, scores, top_k=k)
    chosen: dict[str, int] = defaultdict(int)
    for demo in ranking.selected:
        chosen[operator_of.get(demo, "?")] += 1
    return {"k": k, "top_k": composition(ranking.selected, truth), "roc_auc": roc_auc_good_vs_rest(scores, truth),
            "fit_seconds": round(fit_seconds, 1), "chosen_by_operator": dict(sorted(chosen.items())),
            "style_purity": world["purity"], "novelty": world["novelty"],
            **({"cue_p_values": chance} if chance else {}), "scores": {s.demo: round(s.score, 6) for s in scores}}


# What scoring reads of each world's demos, kept in git (tens of KB a world against the world's 19 MB), so rows
# that differ only in scoring fields can be judged on every world that has one, its file long gone.
CUE_TABLES = HERE / "results" / "zoo_cues"


def cue_table_path(task: str, world: int, per_operator: int) -> Path:
    return CUE_TABLES / f"{task}_zoo{world}_p{per_operator}.npz"


# A demo's track, per frame: the hand's position, the object's (cues.object_position) and the arm's translation
# and gripper commands, all that the task cues and the style signature read. A table that keeps its demos'
# tracks computes their cues and signatures anew under the code as it is, so a new or changed cue is judged on
# the world with its file gone. Rounded to TRACK_RESOLUTION (positions to a micrometre, commands to 1e-5), a
# test file's cues came back within 4e-5 and its signatures within 3e-4 (they read second differences of
# positions), at about 21 bytes a frame compressed: 1.3 MB for a Square world.
TRACK_COLUMNS = ("eef_x", "eef_y", "eef_z", "object_x", "object_y", "object_z", "arm_x", "arm_y", "arm_z",
                 "gripper")
TRACK_RESOLUTION = np.array([1e-6] * 6 + [1e-5] * 4)


def demo_tracks(demos: list) -> tuple[np.ndarray, np.ndarray]:
    """(frames of every demo, TRACK_COLUMNS) as integers of TRACK_RESOLUTION, each demo's frames differenced
    from its first (small numbers compress), and each demo's length."""
    from worker.l2d.cues import arm_commands, hand_positions, object_position

    blocks = []
    for demo in demos:
        obj = object_position(demo)
        if obj is None:
            raise ValueError(f"{demo.name}: a zoo demo's track needs its object's position, and it has none")
        actions = np.asarray(demo.actions, dtype=float).reshape(demo.length, -1)
        block = np.column_stack([hand_positions(demo), obj, arm_commands(actions), actions[:, -1]])
        steps = np.rint(block / TRACK_RESOLUTION).astype(np.int64)
        blocks.append(np.vstack([steps[:1], np.diff(steps, axis=0)]))
    return np.vstack(blocks).astype(np.int32), np.array([d.length for d in demos])


def demos_from_tracks(names, tracks: np.ndarray, lengths: np.ndarray) -> list:
    """The demos a table's tracks describe, as the cues and signatures read them."""
    from worker.l2d.cues import EEF_KEY, OBJECT_KEY
    from worker.l2d.data import Demo

    demos, start = [], 0
    for name, length in zip(names, lengths):
        block = np.cumsum(tracks[start:start + length].astype(np.int64), axis=0) * TRACK_RESOLUTION
        demos.append(Demo(str(name), {EEF_KEY: block[:, 0:3], OBJECT_KEY: block[:, 3:6]}, block[:, 6:10]))
        start += length
    return demos


def write_cue_table(world_file: Path, out: Path) -> None:
    """Every demo's task cues and style signature (evidence.DemoCues, read with the default obs keys), its true
    level and operator, each split's known and unknown demos (indices, in the file's filter-key order), and the
    demos' tracks (demo_tracks)."""
    from worker.demofile import DemoFile
    from worker.l2d.config import L2DConfig
    from worker.l2d.cues import CUES
    from worker.l2d.data import labels_from_masks, load_demos, operators_from_masks
    from worker.l2d.evidence import DemoCues

    obs_keys = L2DConfig().obs_keys
    with DemoFile(world_file) as f:
        truth, masks = labels_from_masks(f.masks), f.masks
    demos = load_demos(world_file, obs_keys=obs_keys)
    names = [d.name for d in demos]
    where = {name: i for i, name in enumerate(names)}
    table = DemoCues.of(demos, obs_keys)
    tracks, lengths = demo_tracks(demos)
    operator_of = operators_from_masks(masks)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, names=np.array(names), cue_names=np.array(CUES), obs_keys=np.array(obs_keys),
                        cues=table.cues, styles=table.styles, truth=np.array([truth[n] for n in names]),
                        operators=np.array([operator_of.get(n, "?") for n in names]),
                        tracks=tracks, track_lengths=lengths,
                        **{f"{split}_{part}": np.array([where[n] for n in masks[f"{split}_{part}"]], dtype=int)
                           for split in SPLITS for part in ("known", "unknown")})


def has_tracks(path: Path) -> bool:
    with np.load(path) as arrays:
        return "tracks" in arrays.files


def read_cue_table(path: Path) -> dict[str, np.ndarray]:
    """A cue table; where it keeps its demos' tracks, their cues and signatures as the code computes them now,
    else as they were saved, refused if those were made with other cues than scoring reads now. Read once a
    process while the file is unchanged: computing a Square world's cues from its tracks takes most of a
    second, and a run scores each world's table for several fits and rows."""
    stat = Path(path).stat()
    return dict(_read_cue_table(str(path), stat.st_mtime_ns, stat.st_size))


@functools.lru_cache(maxsize=4)
def _read_cue_table(path: str, mtime_ns: int, size: int) -> dict[str, np.ndarray]:
    from worker.l2d.config import L2DConfig
    from worker.l2d.cues import CUES
    from worker.l2d.evidence import DemoCues
    from worker.l2d.style import current_signatures

    with np.load(path) as arrays:
        table = {key: arrays[key] for key in arrays.files}
    obs_keys = L2DConfig().obs_keys
    if [str(k) for k in table["obs_keys"]] != list(obs_keys):
        raise SystemExit(f"{path} was made with other obs keys than these: delete it and run again with the "
                         "world's file in bench/data/zoo/ to make it anew")
    if "tracks" in table:
        again = DemoCues.of(demos_from_tracks(table["names"], table["tracks"], table["track_lengths"]), obs_keys)
        table.update(cues=again.cues, styles=again.styles, cue_names=np.array(CUES))
    names = [str(c) for c in table["cue_names"]]
    if names != list(CUES[:len(names)]):
        raise SystemExit(f"{path} was made with other task cues than these and keeps no tracks: delete it and run "
                         "again with the world's file in bench/data/zoo/ to make it anew")
    # cues added since a table without tracks was made: unknown, so rows that read them are not scored here
    table["missing_cues"] = np.array(CUES[len(names):])
    table["cues"] = np.column_stack([table["cues"], np.full((len(table["cues"]), len(CUES) - len(names)), np.nan)])
    table["styles"] = current_signatures(table["styles"])  # a table made before numbers left the signature
    return table


# The row whose config is critic_only's: what every L2D fit also stores.
CRITIC_ALONE = "l2d - task cues - style propagation"


def critic_only(config: dict) -> dict:
    """The config of the same fit with every scoring departure off: its scores are the critic's own."""
    return {**config, "task_cues": False, **CUE_READING_OFF, "critic_gate": False, "propagation": 0.0,
            "propagation_steps": 0, "anchor_labels": False}


def _fewest_faults(path: str, demos: list) -> list:
    """Scores from the ground truth: minus each demo's number of faults, from the file's sidecar. A ceiling for
    any method that judges each demo alone (a faultless okay demo cannot be told from a good one)."""
    from worker.l2d.data import DemoScore
    from worker.sim.generate import sidecar_path

    record = json.loads(sidecar_path(path).read_text())["demos"]
    return [DemoScore(d.name, -float(len(record[d.name]["faults"]))) for d in demos]


def _style_purity(styles: np.ndarray, owners: list[str], neighbours: int) -> float:
    """Share of the style-graph edges among the ranked demos (worker/l2d/propagation.py) that join two demos of
    the same operator: how well style signatures tell people apart in this world."""
    from worker.l2d.propagation import neighbour_graph

    graph = neighbour_graph(styles, neighbours).tocoo()
    same = [owners[i] == owners[j] for i, j in zip(graph.row, graph.col)]
    return round(float(np.mean(same)), 4) if same else 0.0


def _pooled(scores: list, styles: dict[str, np.ndarray], config) -> list:
    """A label-free method's scores spread over style neighbours as L2D spreads its own (no labels involved);
    `styles`: each ranked demo's style signature, by name."""
    import dataclasses

    from worker.l2d.propagation import propagate

    spread = propagate(np.array([s.score for s in scores]), np.array([styles[s.demo] for s in scores]),
                       beta=config.propagation, neighbours=config.neighbours)
    return [dataclasses.replace(s, score=float(v)) for s, v in zip(scores, spread)]


def pool_saved(table_path: str, split: str, plain: dict) -> dict:
    """The measures of a `+propagation` row from its plain row's saved scores and the styles in the world's cue
    table: a change to the style signatures reaches these rows without the world's file."""
    from worker.l2d.config import L2DConfig
    from worker.l2d.data import DemoScore
    from worker.l2d.evidence import novelty

    table = read_cue_table(Path(table_path))
    names = [str(n) for n in table["names"]]
    known, unknown = table[f"{split}_known"], table[f"{split}_unknown"]
    truth = dict(zip(names, map(str, table["truth"])))
    operator_of = dict(zip(names, map(str, table["operators"])))
    styles = {names[i]: table["styles"][i] for i in unknown}
    ranked = [names[i] for i in unknown]
    config = L2DConfig()
    world = {"purity": _style_purity(table["styles"][unknown], [operator_of[n] for n in ranked], config.neighbours),
             "novelty": round(novelty(table["styles"][unknown], table["styles"][known]), 4)}
    scores = _pooled([DemoScore(n, float(plain["scores"][n])) for n in ranked], styles, config)
    return _measures("pooled", scores, truth, operator_of, 0.0, world, None)


def fit_key(method: str, config: dict) -> str:
    """What one fit serves: the method and its config with the scoring-only fields left out."""
    from worker.l2d.config import SCORING_FIELDS

    return json.dumps([method, {k: v for k, v in config.items() if k not in SCORING_FIELDS}], sort_keys=True)


# L2DConfig fields added since results were first saved, with the value that gives what L2D did before each
# existed (off, or the old behaviour): a saved run made before a field existed is what that value gives.
ADDED_SINCE = {"task_cues": False, "critic_gate": False, "propagation": 0.0, "anchor_labels": False,
               "cue_view": "level", "cue_significance": 1.0, "ignored_cues": ["relifts"], "propagation_steps": 0}


# The task cues of rows saved before each row named the cues it was scored with (`cues`).
CUES_BEFORE_STALLS = CUE_NAMES[:CUE_NAMES.index("stalls")]


# How the task cues are read, at the values a row without task cues is keyed on (they change nothing there).
CUE_READING_OFF = {name: ADDED_SINCE[name] for name in ("cue_view", "cue_significance", "ignored_cues")}


def _passed_check(config: dict, p_values: dict[str, float], level: float) -> bool:
    """Whether every view a score under `config` may read (evidence.candidate_views) had its weights pass the
    check at `level`."""
    from worker.l2d.evidence import candidate_views

    return all(v in p_values and p_values[v] <= level for v in candidate_views(config.get("cue_view", "level")))


def load_results() -> dict[str, dict]:
    """Saved results by key, the key recomputed with fields added to L2DConfig since: those in ADDED_SINCE at
    their off value, the rest (new departures that came switched off) at their defaults."""
    saved = {}
    for row in _saved_rows():
        config = _row_config(row)
        saved[job_key(row["task"], row["world"], row["per_operator"], row["split"], row["method"], config)] = row
        # Where the cue weights the row scores with passed the chance check, its ranking is the one the
        # unchecked cues give (evidence.combine drops only weights above cue_significance), so the row also
        # stands for that config.
        checked = config.get("cue_significance", 1.0)
        if checked < 1.0 and _passed_check(config, row.get("cue_p_values") or {}, checked):
            unchecked = job_key(row["task"], row["world"], row["per_operator"], row["split"], row["method"],
                                {**config, "cue_significance": 1.0})
            saved.setdefault(unchecked, row)
    return saved


def _saved_rows() -> list[dict]:
    return [json.loads(line) for line in RESULTS.read_text().splitlines() if line.strip()] if RESULTS.exists() else []


def _row_config(row: dict) -> dict:
    """The config a saved row is keyed on now (load_results)."""
    config = entry_config(row["method"], {**ADDED_SINCE, **row["config"]})
    if config.get("task_cues"):  # a cue added since the row was scored was not read: as if left out
        unread = [c for c in CUE_NAMES if c not in row.get("cues", CUES_BEFORE_STALLS)]
        config = entry_config(row["method"], {**config, "ignored_cues": [*config["ignored_cues"], *unread]})
    return config


def compact_results() -> None:
    """Keep only the last saved row of each key, in their order: load_results reads no other, and rows scored
    again under new code (`--rescore-saved`) would otherwise pile up in git."""
    rows = _saved_rows()
    last = {job_key(r["task"], r["world"], r["per_operator"], r["split"], r["method"], _row_config(r)): i
            for i, r in enumerate(rows)}
    kept = sorted(last.values())
    if len(kept) < len(rows):
        RESULTS.write_text("".join(json.dumps(rows[i]) + "\n" for i in kept))


def is_label_free(method: str) -> bool:
    return method.removesuffix(POOLED) in LABEL_FREE or method == TRUE_FAULTS


def entry_config(method: str, overrides: dict) -> dict:
    """The config a row is keyed on: the full L2DConfig for learned methods, none for label-free ones (they
    read none, so a change of L2D's defaults must not make them run again)."""
    from worker.l2d.config import L2DConfig

    if is_label_free(method):
        return {}
    config = L2DConfig.from_json(overrides).to_json()
    if not config["task_cues"]:  # how the cues are read and checked changes nothing then
        config.update(CUE_READING_OFF)
    if not config["propagation"]:  # nor how scores would spread, where they do not
        config["propagation_steps"] = ADDED_SINCE["propagation_steps"]
    return config


def precision(row: dict) -> float:
    return row["top_k"]["good"] / row["k"]


def markdown(task: str, worlds: list[int], per_operator: int, splits: list[str], rows: dict[str, dict],
             budget: str) -> str:
    """The tables: one per split, entries as rows."""
    from worker.l2d.evidence import FAMILIAR_NOVELTY, NEW_NOVELTY

    title = (f"# Operator zoo, {task}: {len(worlds)} worlds (zoo seeds {worlds[0]}-{worlds[-1]}), "
             f"{per_operator} demos per operator")
    lines = [title, "",
             "Generated by `python bench/zoo.py --task " + task + f" --worlds {len(worlds)} --per-operator "
             f"{per_operator}` ({budget}). Each world: six operators drawn from the zoo (worker/sim/zoo.py), "
             "fit on `<split>_known`, rank `<split>_unknown`; K = the good demos there "
             f"({per_operator} per world). "
             "Top K: share of the K chosen that are good, mean over worlds and worst world; "
             "ROC-AUC good vs rest, mean. For L2D rows: worlds where it chose more good demos than the best "
             "rival (the best label-free or baseline row by mean; a rival given L2D's style propagation and the "
             "ground-truth ceiling are shown, not counted as rivals).", ""]
    for split in splits:
        table = {name: by_world for name, by_world in rows.items()
                 if all((split, w) in by_world for w in worlds)}
        if not table:
            continue
        means = {name: np.mean([precision(table[name][(split, w)]) for w in worlds]) for name in table}
        # the rivals as published: not L2D, not a rival given L2D's own pooling, not the ground truth
        rivals = [name for name in table if not name.startswith("l2d") and not name.endswith("style propagation")
                  and not name.startswith(TRUE_FAULTS)]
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
        # the world's measures as the default row computed them: rows saved under an older signature differ
        measured = {"l2d": table["l2d"]} if "l2d" in table else table
        purity = [row["style_purity"] for by_world in measured.values() for row in by_world.values()
                  if "style_purity" in row and row["split"] == split]
        if purity:
            lines += ["", (f"Style neighbours (the graph of `worker/l2d/propagation.py` over the ranked demos) "
                           f"that join two demos of one operator: {np.mean(purity):.1%} (lowest world "
                           f"{min(purity):.1%}).")]
        novelty = {row["world"]: row["novelty"] for by_world in measured.values() for row in by_world.values()
                   if "novelty" in row and row["split"] == split}  # one a world (rows computed apart differ by 1e-4)
        if novelty:
            lines += ["", "Novelty of the ranked people (`worker/l2d/evidence.py`; the critic counts fully below "
                          f"{FAMILIAR_NOVELTY}, not at all above {NEW_NOVELTY}), per world: "
                          + ", ".join(f"{novelty[w]:.2f}" for w in sorted(novelty)) + "."]
        chance = {(row["world"], view): p for by_world in table.values() for row in by_world.values()
                  if row["split"] == split for view, p in row.get("cue_p_values", {}).items()}
        if chance:
            views = sorted({view for _, view in chance})
            lines += ["", "Permutation p-value of the labels' cue weights (`worker/l2d/cues.py`; with the chance "
                          "check, `cue_significance` 0.05, they count at 0.05 or below), largest over the worlds "
                          "measured: "
                          + ", ".join(f"{view} {max(p for (_, v), p in chance.items() if v == view):.2f}"
                                      for view in views) + "."]
        lines.append("")
    return "\n".join(lines)


def main() -> None:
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
    parser.add_argument("--rescore-saved", action="store_true",
                        help="score saved L2D rows again from their fit's critic scores and the world's cue table "
                             "(rows saved before a change to the cues or their reading are then today's)")
    parser.add_argument("--out", type=Path, default=None,
                        help="where the tables go (default bench/results/zoo_TASK.md)")
    parser.add_argument("--run-worlds", type=int, nargs="+", default=None,
                        help="compute only these worlds (the tables still cover 0 .. N-1 where results exist)")
    args = parser.parse_args()

    def log(message: str) -> None:
        print(message, flush=True)

    every = entries()
    chosen = args.entries or list(every)
    if not args.report_only:  # a bfloat16 row cannot be fitted without the units (L2D.fit refuses it)
        import torch

        from worker.l2d.encoder import bfloat16_is_fast

        if not bfloat16_is_fast(torch.device("cpu")):
            skipped = [n for n in chosen if n in every and every[n][1].get("precision") == "bfloat16"]
            chosen = [n for n in chosen if n not in skipped]
            if skipped:
                log(f"left out, this CPU has no bfloat16 units: {', '.join(skipped)}")
    unknown = [name for name in chosen if name not in every
               or every[name][0].removesuffix(POOLED) not in (*METHODS, TRUE_FAULTS)]
    if unknown:
        parser.error(f"unknown or unavailable entries: {', '.join(unknown)}; choose from {', '.join(every)}")
    worlds = list(range(args.worlds))
    base = {**json.loads(args.config), "ensemble_size": args.ensemble_size, "ensemble_processes": 1,
            "cpu_threads": 1}
    configs = {name: entry_config(every[name][0], {**base, **every[name][1]}) for name in chosen}
    if not args.report_only:
        running = [w for w in worlds if args.run_worlds is None or w in args.run_worlds]
        done = load_results()
        # (world, split, method, fit) -> key -> (entry, config)
        groups: dict[tuple, dict[str, tuple[str, dict]]] = defaultdict(dict)
        for w in running:
            for split in args.splits:
                for name in chosen:
                    method = every[name][0]
                    key = job_key(args.task, w, args.per_operator, split, method, configs[name])
                    alone = critic_only(configs[name]) if method == "l2d" else None
                    again = (args.rescore_saved and alone is not None and configs[name] != alone
                             and job_key(args.task, w, args.per_operator, split, method, alone) in done
                             and cue_table_path(args.task, w, args.per_operator).exists())
                    if key not in done or again:
                        groups[(w, split, method, fit_key(method, configs[name]))][key] = (name, configs[name])
        for (w, split, method, _), members in groups.items():
            if method == "l2d":  # every L2D fit also keeps its critic's own scores, so later rows rescore them
                alone = critic_only(next(iter(members.values()))[1])
                key = job_key(args.task, w, args.per_operator, split, method, alone)
                if key not in done:
                    members.setdefault(key, (CRITIC_ALONE, alone))

        def saved_critic(w: int, split: str, method: str, members: dict) -> dict | None:
            if method != "l2d":
                return None
            config = next(iter(members.values()))[1]
            return done.get(job_key(args.task, w, args.per_operator, split, method, critic_only(config)))

        # a world's file is needed to fit, or to make its cue table; rescoring saved critic scores needs the table
        critics = {group: saved_critic(group[0], group[1], group[2], members) for group, members in groups.items()}
        if args.rescore_saved:  # scoring again, not fitting what was never fitted
            groups = {group: members for group, members in groups.items() if critics[group] is not None}
            critics = {group: critics[group] for group in groups}
        tables = {w: cue_table_path(args.task, w, args.per_operator) for w in running}
        rescoring = {w for (w, *_), critic in critics.items() if critic is not None}
        needed = {w for (w, *_), critic in critics.items() if critic is None} | {
            w for w in rescoring if not tables[w].exists()}
        log(f"{sum(map(len, groups.values()))} runs to do in {len(groups)} fits "
            f"({sum(critic is not None for critic in critics.values())} of them from saved critic scores)")
        paths = {w: ensure_world(args.task, w, args.per_operator, args.jobs, log) for w in sorted(needed)}
        for w in rescoring:
            if not tables[w].exists():
                write_cue_table(paths[w], tables[w])
        for w in running:  # a world on disk whose table keeps no tracks yet gets them
            if world_path(args.task, w, args.per_operator).exists() and tables[w].exists() and not has_tracks(
                    tables[w]):
                write_cue_table(world_path(args.task, w, args.per_operator), tables[w])
                log(f"world {w}: its cue table now keeps its demos' tracks")
        started = time.monotonic()
        # forkserver: a forked child of a process whose OpenMP pool has started (scikit-learn's neighbours do)
        # can hang in it
        with ProcessPoolExecutor(max_workers=args.jobs, mp_context=multiprocessing.get_context("forkserver")) as pool:
            futures = {(pool.submit(rescore_one, str(tables[w]), split, variants, critic) if critic is not None
                        else pool.submit(run_one, str(paths[w]), split, method, variants)): (w, split, method, members)
                       for (w, split, method, fit), members in groups.items()
                       for variants, critic in [({key: config for key, (_, config) in members.items()},
                                                 critics[(w, split, method, fit)])]}
            for number, future in enumerate(as_completed(futures), 1):
                w, split, method, members = futures[future]
                for key, result in future.result().items():
                    name, config = members[key]
                    row = {"key": key, "task": args.task, "world": w, "per_operator": args.per_operator,
                           "split": split, "entry": name, "method": method, "config": config, "cues": list(CUE_NAMES),
                           **result}
                    with RESULTS.open("a") as out:
                        out.write(json.dumps(row) + "\n")
                    log(f"[{number}/{len(groups)} {time.monotonic() - started:.0f} s] world {w} {split} {name}: "
                        f"{result['top_k']['good']} of {result['k']} good, ROC-AUC {result['roc_auc']:.3f}")
        if args.rescore_saved:  # the label-free rows pooled over style neighbours, from their plain rows
            for w in running:
                for split in args.splits:
                    for name in chosen:
                        method = every[name][0]
                        plain = done.get(job_key(args.task, w, args.per_operator, split, method.removesuffix(POOLED),
                                                 {}))
                        if not method.endswith(POOLED) or plain is None or not tables[w].exists():
                            continue
                        result = pool_saved(str(tables[w]), split, plain)
                        row = {"key": job_key(args.task, w, args.per_operator, split, method, configs[name]),
                               "task": args.task, "world": w, "per_operator": args.per_operator, "split": split,
                               "entry": name, "method": method, "config": configs[name], **result}
                        with RESULTS.open("a") as out:
                            out.write(json.dumps(row) + "\n")
                        log(f"world {w} {split} {name}: {result['top_k']['good']} of {result['k']} good (rescored)")
        compact_results()  # rows scored again replace their older selves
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
    out = args.out or HERE / "results" / f"zoo_{args.task}.md"
    out.write_text(text + "\n")
    print(text)


if __name__ == "__main__":
    main()
