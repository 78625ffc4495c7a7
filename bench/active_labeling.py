"""Does labeling what Discern suggests find good demos sooner than labeling at random?

    python bench/active_labeling.py --file /tmp/lift_zoo0.hdf5 [--budgets 8 16 24] [--random-seeds 2]
                                    [--contrastive-steps 100] [--critic-steps 200] [--out bench/results/...]
                                    [--scoring '{"cue_significance": 1.0}']

The file is a generated world with quality masks (`discern sim generate --task lift --zoo 0 --per-operator 10
--out FILE` makes 60 demos from six operators), so a simulated labeler gives each demo its true label. For
each label budget, L2D (one model, a small step budget) is fitted on the labels given so far and ranks every
demo of the file; the figure is how many of the file's K good demos are in the ranking's top K.

Two ways to choose what to label:
- **suggested**: what the labeling page's "label next" gives (server/suggestions/label_next.py): before any
  model, demos spread over the label-free order (sparc: its top, bottom and middle first, `spread_over`, the
  function the server calls); after each fit, the unlabeled demos whose mean segment
  score lies nearest a boundary of that fit's GMM (`boundary_margins`, the function the server calls);
- **random**: a seeded shuffle, one per `--random-seeds`.

Where the labels so far cover fewer than two quality levels (min_demos_per_level each), L2D cannot be fitted:
the row then shows the label-free order's own top K, which is what the user would have. With `--scoring` (L2D
fields read only when scoring), each fit also ranks under those values, and each cell shows both figures: how
a scoring choice does with few labels, at no extra fit. The table goes to bench/results/active_labeling.md and
stdout.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import random
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
OUT = HERE / "results" / "active_labeling.md"
LABEL_FREE_ORDER = "sparc"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--file", required=True, type=Path, help="a robomimic file with quality masks")
    parser.add_argument("--budgets", type=int, nargs="+", default=[8, 16, 24], help="label counts, increasing")
    parser.add_argument("--random-seeds", type=int, default=2)
    parser.add_argument("--contrastive-steps", type=int, default=100)
    parser.add_argument("--critic-steps", type=int, default=200)
    parser.add_argument("--num-segments", type=int, default=2000)
    parser.add_argument("--out", type=Path, default=OUT)
    parser.add_argument("--scoring", type=json.loads, default=None,
                        help="L2DConfig scoring fields, as JSON: every fit also ranks under them")
    args = parser.parse_args()
    if args.budgets != sorted(set(args.budgets)) or args.budgets[0] < 1:
        parser.error("--budgets: distinct positive label counts, increasing")
    from worker.l2d.config import SCORING_FIELDS

    if args.scoring is not None and (not isinstance(args.scoring, dict) or set(args.scoring) - set(SCORING_FIELDS)):
        parser.error(f"--scoring: a JSON object of scoring fields ({', '.join(SCORING_FIELDS)})")

    from server.suggestions.label_next import boundary_margins, spread_over
    from worker.demofile import DemoFile
    from worker.l2d.config import L2DConfig
    from worker.l2d.data import NotEnoughLabels, Ranking, check_labels, labels_from_masks, load_demos
    from worker.l2d.gmm import QualityGMM
    from worker.l2d.metrics import composition
    from worker.methods import make_method
    from worker.suggested_order import suggest_order

    config = L2DConfig.from_json({"ensemble_size": 1, "contrastive_steps": args.contrastive_steps,
                                  "critic_steps": args.critic_steps, "num_segments": args.num_segments,
                                  "device": "cpu"})
    with DemoFile(args.file) as f:
        truth = labels_from_masks(f.masks)
        keys = [k for k in config.obs_keys if k in f.info(f.demo_names[0]).obs]
    config = config.replace(obs_keys=tuple(keys))
    other = config.replace(**args.scoring) if args.scoring else None
    demos = [d for d in load_demos(args.file, obs_keys=config.obs_keys) if d.name in truth and all(
        np.isfinite(a).all() for a in (d.actions, *d.obs.values()))]  # as a ranking job drops non-finite demos
    truth = {d.name: truth[d.name] for d in demos}
    k = sum(label == "good" for label in truth.values())
    if args.budgets[-1] >= len(demos):
        parser.error(f"--budgets: the file has {len(demos)} labeled-by-mask demos; budgets must stay below that")
    order = suggest_order(args.file, LABEL_FREE_ORDER)
    scored = [s.demo for s in order.scores if s.demo in truth]
    label_free = list(scored)
    label_free += [d.name for d in demos if d.name not in set(label_free)]  # unscored ones last, as the server does
    baseline = composition(label_free[:k], truth)["good"]

    figures = 2 if other is not None else 1  # good demos in the top K: under the defaults, then --scoring

    def fit_and_rank(chosen: list[str]) -> tuple[tuple[int, ...], dict[str, float], list[float], str]:
        """Good demos in the top K after fitting on `chosen` (and, with --scoring, after ranking under it too),
        with each demo's mean segment score and the GMM's boundaries (for the next suggestion); the label-free
        order's top K when no fit is possible."""
        labels = {name: truth[name] for name in chosen}
        try:
            check_labels(labels, config.min_demos_per_level)
        except NotEnoughLabels as exc:
            return (baseline,) * figures, {}, [], f"no fit ({exc}): {LABEL_FREE_ORDER}'s top K"
        method = make_method("l2d", config)
        method.fit([dataclasses.replace(d, label=labels[d.name]) for d in demos if d.name in labels])
        scored = method.rank(demos)
        good = (composition(Ranking.from_scores("l2d", scored.scores, top_k=k).selected, truth)["good"],)
        if other is not None:
            method.config = other
            again = Ranking.from_scores("l2d", method.rank(demos).scores, top_k=k)
            good += (composition(again.selected, truth)["good"],)
            method.config = config
        means = {t.demo: float(np.mean(t.critic)) for t in scored.timelines if len(t.critic)}
        gmm = getattr(method, "gmm", None)
        edges = [float(e) for e in gmm.boundaries()[1]] if isinstance(gmm, QualityGMM) else []
        return good, means, edges, "L2D"

    rows: dict[str, list[tuple[tuple[int, ...], str]]] = {}
    seconds: dict[str, float] = {}
    started = time.monotonic()
    chosen: list[str] = []
    means: dict[str, float] = {}
    edges: list[float] = []
    results = []
    for budget in args.budgets:
        while len(chosen) < budget:  # what "label next" suggests, given the latest fit
            unlabeled = [n for n in label_free if n not in set(chosen)]
            if edges and means:
                margins = boundary_margins({n: means[n] for n in unlabeled if n in means}, edges)
                pick = sorted(unlabeled, key=lambda n: (margins.get(n, float("inf")), label_free.index(n)))
            else:  # the cold start: spread over the scored order, the unscored ones after (as the server does)
                pick = spread_over(scored, set(chosen), budget - len(chosen))
                pick += [n for n in unlabeled if n not in set(scored)]
            chosen += pick[:budget - len(chosen)]
        good, means, edges, how = fit_and_rank(chosen)
        results.append((good, how))
        print(f"suggested, {budget} labels: {_figures(good)} of {k} good in the top K ({how})", flush=True)
    rows["suggested"] = results
    seconds["suggested"] = time.monotonic() - started
    for seed in range(args.random_seeds):
        started = time.monotonic()
        shuffled = [d.name for d in demos]
        random.Random(seed).shuffle(shuffled)
        results = []
        for budget in args.budgets:
            good, _, _, how = fit_and_rank(shuffled[:budget])
            results.append((good, how))
            print(f"random (seed {seed}), {budget} labels: {_figures(good)} of {k} good in the top K ({how})",
                  flush=True)
        rows[f"random, seed {seed}"] = results
        seconds[f"random, seed {seed}"] = time.monotonic() - started

    lines = [
        "# Active labeling: good demos in the top K against the number of labels",
        "",
        (f"File `{args.file.name}`: {len(demos)} demos, K = {k} good (its quality masks). Before any label, "
        f"{LABEL_FREE_ORDER}'s top K holds {baseline} of {k}. L2D: ensemble of 1, {args.contrastive_steps} "
        f"contrastive and {args.critic_steps} critic steps, {args.num_segments} segments, CPU. "
        "A row's cell is good demos in the top K after fitting on that many labels; * marks a budget where the "
        "labels had too few levels to fit, so the label-free order's top K stands."
        + (f" With two figures: the defaults' / the same fit ranked under {json.dumps(args.scoring)}."
           if args.scoring else "")),
        "",
        "| labels chosen | " + " | ".join(str(b) for b in args.budgets) + " | seconds |",
        "| --- | " + " | ".join("---:" for _ in args.budgets) + " | ---: |",
    ]
    for name, results in rows.items():
        cells = [f"{_figures(good)}{'' if how == 'L2D' else '*'}" for good, how in results]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {seconds[name]:.0f} |")
    random_rows = [r for n, r in rows.items() if n.startswith("random")]
    if len(random_rows) > 1:
        means = [_figures(np.mean([r[i][0] for r in random_rows], axis=0), "{:.1f}")
                 for i in range(len(args.budgets))]
        lines.append("| random, mean | " + " | ".join(means) + " | |")
    lines += ["", "Command: `python bench/active_labeling.py --file " + str(args.file) + " --budgets "
              + " ".join(map(str, args.budgets)) + f" --random-seeds {args.random_seeds} --contrastive-steps "
              f"{args.contrastive_steps} --critic-steps {args.critic_steps} --num-segments {args.num_segments}"
              + (f" --scoring '{json.dumps(args.scoring)}'" if args.scoring else "") + "`",
              f"({sum(seconds.values()):.0f} s in all on this machine's shared cores)", ""]
    text = "\n".join(lines)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)


def _figures(values, form: str = "{}") -> str:  # type: ignore[no-untyped-def]
    """A cell's figures: the defaults' alone, or theirs / --scoring's."""
    return " / ".join(form.format(v) for v in values)


if __name__ == "__main__":
    main()
