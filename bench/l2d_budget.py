"""How many training steps L2D needs on the CPU: quality and fit time against the step budget.

    python bench/l2d_budget.py [--data bench/data/lift_mh_50x6_seed0.hdf5] [--seeds 0 1]
                               [--budgets 250 500 1000 2000] [--splits familiar unseen] [--config '{}']

A budget B means B critic steps and B/2 contrastive steps. Each budget is fitted on both of the paper's
splits (`familiar_known`, `unseen_known`) and its ranking of the matching `*_unknown` demos is measured:
ROC-AUC good vs rest, good demos in the top 50, the critic's final loss and the fit time. Writes
bench/results/l2d_budget_<file>.md; the default budget in `L2DConfig` is chosen from it.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

import numpy as np
import torch
from l2d_split import evaluate

from worker.l2d.config import L2DConfig

HERE = Path(__file__).parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", type=Path, default=HERE / "data" / "lift_mh_50x6_seed0.hdf5")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--budgets", type=int, nargs="+", default=[250, 500, 1000, 2000])
    parser.add_argument("--splits", nargs="+", default=["familiar", "unseen"], choices=["familiar", "unseen"])
    parser.add_argument("--config", default="{}", help="other L2DConfig fields as JSON")
    args = parser.parse_args()
    base = L2DConfig.from_json(json.loads(args.config))
    rows = []
    for budget in args.budgets:
        config = base.replace(critic_steps=budget, contrastive_steps=max(1, budget // 2))
        for split in args.splits:
            runs = [evaluate(str(args.data), "l2d", split, config.replace(seed=seed)) for seed in args.seeds]
            row = {"budget": budget, "split": split,
                   "auc": [r["roc_auc"] for r in runs], "good": [r["top_50"]["good"] for r in runs],
                   "loss": [r["final_critic_loss"] for r in runs], "seconds": [r["fit_seconds"] for r in runs]}
            rows.append(row)
            print(json.dumps(row), flush=True)
    lines = [f"# L2D step budget on {args.data.name}", "",
             (f"Seeds {args.seeds}; budget B = B critic steps + B/2 contrastive steps; other settings: "
             f"{json.dumps(json.loads(args.config)) if args.config != '{}' else 'L2DConfig defaults'}; "
             f"CPU, {base.cpu_threads or torch.get_num_threads()} torch thread(s) on {os.cpu_count()} cores, "
             f"load average {os.getloadavg()[0]:.1f} at the end (fit seconds grow with the load). "
             "Mean (min-max) over seeds."),
             "", "| budget | split | ROC-AUC good vs rest | good in top 50 | final critic loss | fit seconds |",
             "| ---: | --- | --- | --- | --- | ---: |"]
    for row in rows:
        cell = lambda v, f: f"{np.mean(v):{f}} ({min(v):{f}}-{max(v):{f}})"
        lines.append(f"| {row['budget']} | {row['split']} | {cell(row['auc'], '.3f')} | {cell(row['good'], '.1f')} "
                     f"| {cell(row['loss'], '.3f')} | {np.mean(row['seconds']):.0f} |")
    out = HERE / "results" / f"l2d_budget_{args.data.stem}.md"
    out.parent.mkdir(exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
