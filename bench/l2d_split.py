"""One method on one of the paper's splits: fit on `<split>_known`, rank `<split>_unknown`.

    python bench/l2d_split.py DATA.hdf5 [--method l2d] [--split unseen|familiar] [--swap]
                              [--config '{"use_actions": true}']

Prints one JSON line: fit seconds, ROC-AUC good vs rest, composition of the top K, and for L2D the same two
figures when demos are ordered by mean critic score alone, each unknown operator's mean fraction-good and
mean critic score, and each known operator's mean critic score (operators from the file's `*_operator_N`
filter keys). This is the quick experiment behind the paper tables (`bench/paper.py` runs the full grid over
seeds; `bench/l2d_budget.py` the step budgets). `--swap` trains on `<split>_unknown` and ranks `<split>_known`:
on the unseen split, the `_2` operators become the known ones, so each unseen level has the other style.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from collections import defaultdict

import numpy as np

from worker.demofile import DemoFile
from worker.l2d.config import L2DConfig
from worker.l2d.data import Ranking, labels_from_masks, load_demos, operators_from_masks
from worker.l2d.metrics import composition, roc_auc_good_vs_rest
from worker.methods import METHODS, make_method


def evaluate(path: str, method_name: str, split: str, config: L2DConfig, top_k: int = 50,
             swap: bool = False) -> dict:
    """Fit `method_name` on `<split>_known` of `path`, rank `<split>_unknown` (the other way round with
    `swap`), and measure the ranking."""
    train_key, rank_key = (f"{split}_unknown", f"{split}_known") if swap else (f"{split}_known", f"{split}_unknown")
    with DemoFile(path) as f:
        truth = labels_from_masks(f.masks)
        operator = operators_from_masks(f.masks)
    known = load_demos(path, filter_key=train_key, obs_keys=config.obs_keys, labels=truth)
    unknown = load_demos(path, filter_key=rank_key, obs_keys=config.obs_keys,
                         labels=truth if method_name == "oracle" else None)
    started = time.monotonic()
    method = make_method(method_name, config)
    method.fit(known)
    seconds = time.monotonic() - started
    scores = method.score(unknown)
    ranking = Ranking.from_scores(method_name, scores, top_k=top_k)
    result = {"method": method_name, "split": split + (" swapped" if swap else ""), "fit_seconds": round(seconds, 1),
              "roc_auc": round(roc_auc_good_vs_rest(scores, truth), 3),
              f"top_{top_k}": composition(ranking.selected, truth)}
    history = getattr(method, "history", {})
    if history.get("critic"):
        result["final_critic_loss"] = round(float(np.mean(history["critic"][-50:])), 4)
    if scores and scores[0].fraction_good is not None:
        by_mean = [dataclasses.replace(s, score=s.mean_critic) for s in scores]
        result["mean_critic"] = {"roc_auc": round(roc_auc_good_vs_rest(by_mean, truth), 3),
                                 f"top_{top_k}": composition(
                                     Ranking.from_scores(method_name, by_mean, top_k=top_k).selected, truth)}
        per_operator = defaultdict(list)
        for s in scores:
            per_operator[operator.get(s.demo, "?")].append((s.fraction_good, s.mean_critic))
        result["per_operator_fraction_good_and_mean_critic"] = {
            name: [round(float(x), 3) for x in np.mean(v, axis=0)] for name, v in sorted(per_operator.items())}
        # the same for the operators it was trained on: where the unseen ones land between them
        known_means = defaultdict(list)
        for s in method.score(known):
            known_means[operator.get(s.demo, "?")].append(s.mean_critic)
        result["known_operator_mean_critic"] = {name: round(float(np.mean(v)), 3)
                                                for name, v in sorted(known_means.items())}
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("data")
    parser.add_argument("--method", default="l2d", choices=METHODS)
    parser.add_argument("--split", default="unseen", choices=["unseen", "familiar"])
    parser.add_argument("--config", default="{}", help="L2DConfig fields as JSON, e.g. '{\"seed\": 1}'")
    parser.add_argument("--top-k", type=int, default=50)
    parser.add_argument("--swap", action="store_true", help="train on <split>_unknown, rank <split>_known")
    args = parser.parse_args()
    overrides = json.loads(args.config)
    result = evaluate(args.data, args.method, args.split, L2DConfig.from_json(overrides), args.top_k, args.swap)
    print(json.dumps({"config": overrides, **result}))


if __name__ == "__main__":
    main()
