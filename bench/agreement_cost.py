"""What the label check adds to a train job: one fit of the job's config on a small generated Lift file's labelled
demos, then the cross-validation the job runs (server/jobs/kinds/train.py: the default DISCERN_AGREEMENT_FOLDS folds, each fitted
with fold_config), timed on the same machine, and the figures it gives.

    python bench/agreement_cost.py [--per-operator 5] [--seed 0]
    python bench/agreement_cost.py --file small_mh.hdf5 --obs-keys robot0_eef_pos object

`--file`: a robomimic file with quality masks instead of a generated one (no simulation: quicker where the cores
are busy); `--obs-keys`: the keys to read where the file lacks L2D's defaults.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from server.jobs.kinds.train import fold_config
from server.settings import Settings
from worker.demofile import DemoFile
from worker.l2d.agreement import agreement, cross_validate
from worker.l2d.config import L2DConfig
from worker.l2d.data import labels_from_masks, load_demos
from worker.l2d.pipeline import L2D
from worker.sim.generate import generate

FOLDS = Settings.model_fields["agreement_folds"].default  # what a job runs unless it says


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-operator", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--file", type=Path)
    parser.add_argument("--obs-keys", nargs="+")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        path = args.file or Path(folder) / "lift.hdf5"
        if args.file is None:
            generate("lift", args.per_operator, seed=args.seed, out=path, workers=2)
        with DemoFile(path) as f:
            labels = labels_from_masks(f.masks)
        config = L2DConfig(device="cpu", **({"obs_keys": tuple(args.obs_keys)} if args.obs_keys else {}))
        demos = [d for d in load_demos(path, demos=sorted(labels), obs_keys=config.obs_keys, labels=labels)
                 if all(np.isfinite(v).all() for v in d.obs.values())]
        started = time.monotonic()
        L2D(config).fit(demos)
        fit_seconds = time.monotonic() - started

        reduced = fold_config(config)

        def fit_and_score(train, test, progress):  # type: ignore[no-untyped-def]
            return L2D(reduced).fit(train, progress=progress).score(test)

        started = time.monotonic()
        groups = cross_validate(demos, fit_and_score, folds=FOLDS, min_per_level=config.min_demos_per_level,
                                seed=config.seed)
        check_seconds = time.monotonic() - started
        result = agreement(groups, cut_fraction=1 / 3, seed=0)
    print(json.dumps({"labelled_demos": len(demos), "folds": FOLDS,
                      "fit_seconds": round(fit_seconds, 1), "check_seconds": round(check_seconds, 1),
                      "added": f"{check_seconds / fit_seconds:.0%}", "agreement": result.to_json()}, indent=2))


if __name__ == "__main__":
    main()
