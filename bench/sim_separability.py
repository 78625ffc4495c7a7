"""How hard are the generated datasets? Separability of quality levels by simple statistics alone.

    python bench/sim_separability.py [--per-operator 50] [--tasks lift can square] [--data-dir bench/data]

Generates (or reuses) a 300-demo dataset per task and reports, per statistic, the folded ROC-AUC of better vs
rest and better vs worse (0.5: no information, 1.0: a perfect filter) and between the two operators of one
level. If episode length or action variance alone separated the levels, the data would be too easy.
Pass `--file PATH` to measure an existing robomimic MH file instead. Writes bench/results/sim_separability.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from worker.demo_statistics import file_statistics, separability
from worker.sim.generate import generate

HERE = Path(__file__).parent
TOO_EASY = 0.9


def report_for(path: Path, title: str) -> list[str]:
    stats, operators = file_statistics(path)
    lines = [f"## {title} ({len(stats)} demos)", "",
             "| statistic | better vs rest | better vs worse | operator vs operator, same level | mean better / okay / worse |",
             "| --- | ---: | ---: | ---: | --- |"]
    for row in separability(stats, operators):
        means = " / ".join(f"{row.level_means[q]:.3g}" for q in ("better", "okay", "worse"))
        lines.append(f"| {row.statistic} | {row.better_vs_rest:.2f} | {row.better_vs_worse:.2f} | "
                     f"{row.within_level:.2f} | {means} |")
    easy = [r.statistic for r in separability(stats, operators)
            if r.statistic in ("length", "action_variance") and r.better_vs_rest >= TOO_EASY]
    lines += ["", f"Too easy (length or action variance alone reaches {TOO_EASY} better vs rest): "
              + (", ".join(easy) if easy else "no"), ""]
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--per-operator", type=int, default=50)
    parser.add_argument("--tasks", nargs="+", default=["lift", "can", "square"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--data-dir", type=Path, default=HERE / "data")
    parser.add_argument("--file", type=Path, help="measure this robomimic file instead of generating")
    args = parser.parse_args()
    lines = ["# Separability of quality levels by simple statistics", ""]
    if args.file:
        lines += report_for(args.file, args.file.name)
    else:
        args.data_dir.mkdir(parents=True, exist_ok=True)
        for task in args.tasks:
            path = args.data_dir / f"{task}_mh_{args.per_operator}x6_seed{args.seed}.hdf5"
            if not path.exists():
                report = generate(task, args.per_operator, args.seed, path)
                print(f"generated {path}: {report.demos} demos in {report.seconds:.0f} s", flush=True)
            lines += report_for(path, f"{task}, seed {args.seed}")
    (HERE / "results").mkdir(exist_ok=True)
    (HERE / "results" / "sim_separability.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
