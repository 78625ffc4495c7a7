"""Generation throughput: successful demos per minute per task, all cores of this machine.

    python bench/sim_throughput.py [--per-operator 3] [--tasks lift can square]

Writes bench/results/sim_throughput.md.
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

from worker.sim.generate import generate

RESULTS = Path(__file__).parent / "results"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--per-operator", type=int, default=3)
    parser.add_argument("--tasks", nargs="+", default=["lift", "can", "square"])
    parser.add_argument("--seed", type=int, default=100)
    args = parser.parse_args()
    workers = os.cpu_count() or 1
    lines = [
        f"# Generation throughput ({workers} cores, {args.per_operator} demos per operator, seed {args.seed})",
        "",
        "| task | demos | attempts | failed | seconds | demos per minute |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    with tempfile.TemporaryDirectory() as tmp:
        for task in args.tasks:
            report = generate(task, args.per_operator, args.seed, Path(tmp) / f"{task}.hdf5", workers=workers)
            attempts = sum(t.attempts for t in report.operators.values())
            failed = sum(t.failed for t in report.operators.values())
            rate = 60 * report.demos / report.seconds
            lines.append(f"| {task} | {report.demos} | {attempts} | {failed} | {report.seconds:.1f} | {rate:.1f} |")
            print(lines[-1], flush=True)
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "sim_throughput.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
