"""Scoring throughput of a saved L2D model: segments a second on this machine's CPU (issue 20, item 2).

    python bench/scoring.py [DATA.hdf5] [--ensemble-size 3] [--threads 1 2] [--segments 20000]
                            [--precisions float32 bfloat16]

Fits a model of the default architecture on the file's `unseen_known` demos with a token budget (how fast a
model scores depends on its shape, not on how long it trained), saves and loads it, then times two things
for each torch thread count: the members' critic over a block of scoring segments (`ensemble_scores`, the
inner loop), and a whole ranking of every demo in the file (`L2D.rank`: features, segments, critic, GMM, task
cues and style propagation), once per L2D `precision`. It also prints the encoder's arithmetic per segment, so a target can be checked
against what the cores can do at all. Writes bench/results/scoring.md.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from worker.demofile import DemoFile
from worker.l2d.config import PRECISIONS, L2DConfig
from worker.l2d.data import labels_from_masks, load_demos
from worker.l2d.encoder import bfloat16_is_fast
from worker.l2d.pipeline import L2D
from worker.l2d.scoring import ensemble_scores, scoring_segments

HERE = Path(__file__).parent
DEFAULT_DATA = HERE / "data" / "lift_mh_50x6_seed0.hdf5"
RESULTS = HERE / "results" / "scoring.md"


def member_flops(member, length: int) -> float:
    """Floating-point operations (2 per multiply-add) of one segment through a member's encoder and critic, read
    off the weights' shapes: the LSTM's once a frame, the attention's keys and values once a token (the CLS token
    and every frame), its CLS query and every other layer once a segment."""
    encoder, critic = member.encoder, member.critic
    lstm = sum(p.numel() for name, p in encoder.lstm.named_parameters() if name.startswith("weight")) * length
    in_projection = encoder.attention.in_proj_weight.numel()
    attention = (in_projection * 2 / 3 * (length + 1) + in_projection / 3 + encoder.attention.out_proj.weight.numel()
                 + 2 * encoder.cls.numel() * (length + 1))  # and the CLS query's scores and weighted sum
    once = [encoder.feed_forward, encoder.head, critic]
    rest = sum(p.numel() for module in once for name, p in module.named_parameters() if name.endswith("weight"))
    return 2.0 * (lstm + attention + rest)


def best_of(repeats: int, run) -> float:
    """The fastest of `repeats` timings: the figure least disturbed by whatever else the machine does."""
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        run()
        times.append(time.perf_counter() - started)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("data", nargs="?", default=str(DEFAULT_DATA))
    parser.add_argument("--ensemble-size", type=int, default=L2DConfig().ensemble_size)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--segments", type=int, default=20000, help="segments in the timed block")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--machine", default="", help="words for the table, e.g. 'idle 2 cores'")
    parser.add_argument("--precisions", nargs="+", default=list(PRECISIONS), choices=PRECISIONS)
    args = parser.parse_args()

    base = L2DConfig(ensemble_size=args.ensemble_size, ensemble_processes=1, contrastive_steps=2, critic_steps=2,
                     num_segments=2000)
    with DemoFile(args.data) as f:
        truth = labels_from_masks(f.masks)
    known = load_demos(args.data, filter_key="unseen_known", obs_keys=base.obs_keys, labels=truth)
    everything = load_demos(args.data, obs_keys=base.obs_keys)
    rows = []
    before = torch.get_num_threads()
    if "bfloat16" in args.precisions and not bfloat16_is_fast(torch.device("cpu")):
        print("this CPU has no bfloat16 units: bfloat16 is left out")
        args.precisions = [p for p in args.precisions if p != "bfloat16"]
    for precision in args.precisions:
        config = base.replace(precision=precision)
        with tempfile.TemporaryDirectory() as folder:
            model = L2D.load(L2D(config).fit(known).save(folder), device="cpu")
        model.config = model.config.replace(cpu_threads=None)  # the bench sets torch's threads itself
        features = [model.spec.build(d, model.normalizer) for d in everything]
        segments, _ = scoring_segments(features, config.segment_length, config.gmm_segments_factor)
        block = segments[np.arange(args.segments) % len(segments)]
        flops = sum(member_flops(m, config.segment_length) for m in model.members)
        for threads in args.threads:
            torch.set_num_threads(threads)
            with torch.inference_mode():
                inner = best_of(args.repeats, lambda m=model, b=block: ensemble_scores(m.members, b, torch.device("cpu")))
                whole = best_of(args.repeats, lambda m=model: m.rank(everything))
            rows.append((precision, threads, args.segments / inner, flops * args.segments / inner / 1e9,
                         len(segments) / whole, whole))
    torch.set_num_threads(before)

    machine = args.machine or f"{len(os.sched_getaffinity(0))} cores"
    title = f"# Scoring throughput (python bench/scoring.py {Path(args.data).name} --ensemble-size {args.ensemble_size})"
    shape = (f"Ensemble of {args.ensemble_size}; {segments.shape[1]} frames x {segments.shape[2]} channels a segment; "
             f"{flops / args.ensemble_size / 1e6:.2f} MFLOP a segment a member, so 100,000 segments a second take "
             f"{flops * 1e5 / 1e9:.0f} GFLOP/s. Whole ranking: all {len(everything)} demos of the file "
             f"({len(segments)} scoring segments), features to style propagation.")
    lines = [
        f"{title}, {machine}",
        "",
        shape,
        "",
        "| precision | torch threads | critic, segments/s | GFLOP/s | whole ranking, segments/s | ranking s |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
        *[f"| {p} | {t} | {rate:,.0f} | {gflops:.1f} | {whole_rate:,.0f} | {whole:.2f} |"
          for p, t, rate, gflops, whole_rate, whole in rows],
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    RESULTS.write_text(text)


if __name__ == "__main__":
    main()
