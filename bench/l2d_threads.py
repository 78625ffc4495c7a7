"""Why L2D trains on one torch thread: seconds per contrastive step, 1 vs 2 threads, idle and with the cores busy.

    python bench/l2d_threads.py [--steps 10]

A step is what `worker/l2d/contrastive.py` does: the encoder on 384 segments of 48 frames (64 triplets each of
S1 and S2), backward, Adam. "Busy" runs one spinning process per core beside it, as a simulator or a test run
would. Also times the same step as six separate encoder passes of 64 (the code before one pass per step), and
in bfloat16 (`precision`, worker/l2d/encoder.py), with whether this CPU has bfloat16 units.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import time

import torch

from worker.l2d.encoder import SegmentEncoder, bfloat16_is_fast


def spin(stop) -> None:
    while not stop.is_set():
        pass


def seconds_per_step(threads: int, passes: int, steps: int, precision: str = "float32") -> float:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    encoder = SegmentEncoder(58, precision=precision)  # default features of Lift: 19 obs channels x 3 + position
    optimizer = torch.optim.Adam(encoder.parameters(), 1e-3)
    segments = torch.randn(384, 48, 58)
    started = time.perf_counter()
    for _ in range(steps):
        loss = sum(encoder(chunk).pow(2).mean() for chunk in segments.chunk(passes))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return (time.perf_counter() - started) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=10)
    args = parser.parse_args()
    units = bfloat16_is_fast(torch.device("cpu"))
    print(f"bfloat16 units on this CPU: {units}{'' if units else ' (the bfloat16 rows are left out)'}\n")
    print("| machine | threads | passes per step | precision | seconds per step |\n| --- | ---: | ---: | --- | ---: |")
    for busy in (False, True):
        stop = multiprocessing.Event()
        spinners = [multiprocessing.Process(target=spin, args=(stop,)) for _ in range(os.cpu_count() if busy else 0)]
        for p in spinners:
            p.start()
        try:
            runs = [(1, 1, "float32"), (2, 1, "float32"), (1, 6, "float32")] + ([(1, 1, "bfloat16")] if units else [])
            for threads, passes, precision in runs:
                s = seconds_per_step(threads, passes, args.steps, precision)
                print(f"| {'busy' if busy else 'idle'} | {threads} | {passes} | {precision} | {s:.3f} |", flush=True)
        finally:
            stop.set()
            for p in spinners:
                p.join()


if __name__ == "__main__":
    main()
