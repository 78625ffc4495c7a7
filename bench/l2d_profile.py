"""Where an L2D fit's time goes: one fit under cProfile, its stages' shares (issue 20, item 1: profile first).

    python bench/l2d_profile.py [DATA.hdf5] [--split unseen] [--config '{"ensemble_size": 1}']

Fits on `<split>_known` in this process (members in turn, `ensemble_processes` 1, so the profiler sees them)
and prints each stage's seconds and share of the fit: the contrastive stage, the critic's (embedding its
segment pool, then its steps), the labels' cue evidence (the cue weights and their chance check) and the rest
(features, scoring the labelled demos, the GMM); across stages, the backward passes and the encoder's forward
passes. cProfile slows Python-heavy parts more than torch's kernels, so the shares, not the seconds, count.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import pstats
import time
from pathlib import Path

from worker.demofile import DemoFile
from worker.l2d.config import L2DConfig
from worker.l2d.data import labels_from_masks, load_demos
from worker.l2d.pipeline import L2D

DEFAULT_DATA = Path(__file__).parent / "data" / "lift_mh_50x6_seed0.hdf5"
# stage -> (file suffix, function name) whose cumulative time is the stage's
STAGES = {
    "contrastive stage": ("worker/l2d/contrastive.py", "train_encoder"),
    "  backward passes (both stages)": ("torch/autograd/__init__.py", "backward"),
    "  encoder forward passes (training, pool, scoring)": ("worker/l2d/encoder.py", "forward"),
    "critic's pool embedding": ("worker/l2d/member.py", "_embed_all"),
    "critic stage (with the embedding)": ("worker/l2d/member.py", "_train_critic"),
    "cue evidence (weights, chance check)": ("worker/l2d/evidence.py", "fit_evidence"),
}


def stage_seconds(stats: pstats.Stats) -> dict[str, float]:
    """Cumulative seconds of each stage's function (summed where it has several entries)."""
    found = dict.fromkeys(STAGES, 0.0)
    for (path, _, name), (_, _, _, cumulative, _) in stats.stats.items():  # type: ignore[attr-defined]
        for stage, (suffix, function) in STAGES.items():
            if path.endswith(suffix) and name == function:
                found[stage] += cumulative
    return found


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("data", nargs="?", default=str(DEFAULT_DATA))
    parser.add_argument("--split", default="unseen", choices=["unseen", "familiar"])
    parser.add_argument("--config", default="{}", help="L2DConfig fields as JSON")
    args = parser.parse_args()
    config = L2DConfig(**{**json.loads(args.config), "ensemble_processes": 1})
    with DemoFile(args.data) as f:
        truth = labels_from_masks(f.masks)
    known = load_demos(args.data, filter_key=f"{args.split}_known", obs_keys=config.obs_keys, labels=truth)
    profiler = cProfile.Profile()
    started = time.perf_counter()
    profiler.enable()
    L2D(config).fit(known)
    profiler.disable()
    total = time.perf_counter() - started
    stages = stage_seconds(pstats.Stats(profiler))
    accounted = stages["contrastive stage"] + stages["critic stage (with the embedding)"] + stages[
        "cue evidence (weights, chance check)"]
    print(f"L2D fit of {len(known)} labelled demos ({Path(args.data).name}, {args.split}_known), "
          f"ensemble of {config.ensemble_size} in turn, under cProfile: {total:.1f} s")
    print("| stage | seconds | share |")
    print("| --- | ---: | ---: |")
    for stage, seconds in [*stages.items(), ("the rest", total - accounted)]:
        print(f"| {stage} | {seconds:.1f} | {seconds / total:.0%} |")


if __name__ == "__main__":
    main()
