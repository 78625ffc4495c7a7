"""What starting the processes of a fit's members and folds costs: spawned, or forked from the fork server.

    python bench/process_start.py [--processes 3] [--rounds 3]

Each round runs `processes` side by side (`worker.l2d.processes.run_side_by_side`), each building an L2D
encoder and its Adam optimizer and taking one step on a batch of one segment (what a member's process does
before its real work), and prints the round's wall time. The first fork-server round includes starting the
server, which loads the preloads once; later rounds fork from it. A job of `discern serve` runs three members and
three folds, so its processes start in two such rounds.
"""

from __future__ import annotations

import argparse
import time

from worker.l2d.data import ProgressFn
from worker.l2d.processes import run_side_by_side


def first_step(seed: int, progress: ProgressFn) -> float:
    """An encoder, an optimizer and one step: the imports and set-up a member's process pays before training."""
    import torch

    from worker.l2d.encoder import SegmentEncoder

    torch.manual_seed(seed)
    encoder = SegmentEncoder(30)
    optimizer = torch.optim.Adam(encoder.parameters(), lr=1e-3)
    loss = encoder(torch.randn(1, 48, 30)).square().sum()
    loss.backward()
    optimizer.step()
    return float(loss.detach())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--processes", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    print(f"| start method | {' | '.join(f'round {r + 1} s' for r in range(args.rounds))} |")
    print(f"| --- | {' | '.join('---:' for _ in range(args.rounds))} |")
    for method in ("spawn", "forkserver"):
        seconds = []
        for _ in range(args.rounds):
            started = time.perf_counter()
            run_side_by_side(first_step, list(range(args.processes)), args.processes, start_method=method)
            seconds.append(time.perf_counter() - started)
        print(f"| {method} | {' | '.join(f'{s:.2f}' for s in seconds)} |")


if __name__ == "__main__":
    main()
