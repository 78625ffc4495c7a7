"""What L2D's ensemble buys: good demos in the top 50 for ensembles of 1 to N members, on one split.

    python bench/l2d_ensemble.py DATA.hdf5 [--split unseen|familiar] [--swap] [--seed 0] [--members 4]
                                 [--config '{}']

Fits the N members of `L2D(seed=S, ensemble_size=N)` one by one, as single models (a member standardises its
own scores, so an ensemble's segment scores are its members' mean: tests/test_l2d_ensemble.py), then ranks the
unknown demos by every subset of K members for K = 1..N. Members 0..K-1 are exactly `L2D(seed=S,
ensemble_size=K)`, the "prefix" column; the mean over all K-subsets shows what K members give whatever the seed.
Prints one JSON line per K and the fit seconds of each member.
"""

from __future__ import annotations

import argparse
import itertools
import json
import time

import numpy as np

from worker.demofile import DemoFile
from worker.l2d.config import L2DConfig
from worker.l2d.data import DemoScore, Ranking, labels_from_masks, load_demos
from worker.l2d.member import member_seed
from worker.l2d.metrics import composition, roc_auc_good_vs_rest
from worker.l2d.pipeline import L2D


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("data")
    parser.add_argument("--split", default="unseen", choices=["unseen", "familiar"])
    parser.add_argument("--swap", action="store_true", help="train on <split>_unknown, rank <split>_known")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--members", type=int, default=4)
    parser.add_argument("--top-k", type=int, default=50)
    parser.add_argument("--config", default="{}", help="other L2DConfig fields as JSON")
    args = parser.parse_args()
    known_key, rank_key = f"{args.split}_known", f"{args.split}_unknown"
    if args.swap:
        known_key, rank_key = rank_key, known_key
    base = L2DConfig.from_json(json.loads(args.config)).replace(ensemble_size=1)
    with DemoFile(args.data) as f:
        truth = labels_from_masks(f.masks)
    known = load_demos(args.data, filter_key=known_key, obs_keys=base.obs_keys, labels=truth)
    unknown = load_demos(args.data, filter_key=rank_key, obs_keys=base.obs_keys)
    # per member: each unknown demo's segment scores (standardised on the known demos' segments)
    segment_scores, seconds = [], []
    for index in range(args.members):
        started = time.monotonic()
        model = L2D(base.replace(seed=member_seed(args.seed, index))).fit(known)
        seconds.append(round(time.monotonic() - started, 1))
        segment_scores.append([line.critic for line in model.timelines(unknown)])

    def measure(members: tuple[int, ...]) -> tuple[int, float]:
        scores = [DemoScore(d.name, float(np.mean(np.mean([segment_scores[m][i] for m in members], axis=0))))
                  for i, d in enumerate(unknown)]
        chosen = Ranking.from_scores("l2d", scores, top_k=args.top_k).selected
        return composition(chosen, truth)["good"], roc_auc_good_vs_rest(scores, truth)

    for size in range(1, args.members + 1):
        subsets = {members: measure(members) for members in itertools.combinations(range(args.members), size)}
        good = [g for g, _ in subsets.values()]
        print(json.dumps({"data": args.data, "split": args.split + (" swapped" if args.swap else ""),
                          "seed": args.seed, "ensemble_size": size,
                          "prefix_good": subsets[tuple(range(size))][0],
                          "prefix_roc_auc": round(subsets[tuple(range(size))][1], 3),
                          "mean_good_over_subsets": round(float(np.mean(good)), 2),
                          "range_good": [min(good), max(good)], "subsets": len(subsets)}))
    print(json.dumps({"fit_seconds_per_member": seconds}))


if __name__ == "__main__":
    main()
