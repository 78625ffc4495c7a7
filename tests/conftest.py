"""Shared fixtures: one small generated Lift dataset per test run, whatever the number of pytest-xdist workers.

Generating it is the dearest setup of the suite (36 demos, a few minutes of simulation on 2 cores), so under
`pytest -n N` the first worker to ask makes it under a file lock in the run's shared temporary folder and the
others wait for it and read the same file, rather than each simulating it again.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from filelock import FileLock

if os.environ.get("PYTEST_XDIST_WORKER") is not None:
    # Two workers share the cores: torch's own threads, one a core in each, would oversubscribe them, and its
    # OpenMP threads spin waiting for each other (the L2D end-to-end tests ran five times slower so in CI on
    # 2026-12-17). One thread a worker, set before anything loads torch; spawned processes inherit it.
    os.environ.setdefault("OMP_NUM_THREADS", "1")

from worker.sim.generate import generate  # after the thread setting above
from worker.sim.operators import OPERATORS

SMALL_PER_OPERATOR = 6


def _generate_lift(folder: Path) -> Path:
    path = folder / "lift.hdf5"
    report = generate("lift", SMALL_PER_OPERATOR, seed=3, out=path, workers=2)
    assert report.demos == SMALL_PER_OPERATOR * len(OPERATORS)
    return path


@pytest.fixture(scope="session")
def lift_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """36 successful Lift demos, six per operator, in robomimic MH layout. Tests only read it."""
    if os.environ.get("PYTEST_XDIST_WORKER") is None:
        return _generate_lift(tmp_path_factory.mktemp("sim"))
    shared = tmp_path_factory.getbasetemp().parent / "shared-sim"  # the parent is common to all workers
    shared.mkdir(exist_ok=True)
    done = shared / "lift.done"  # written last: a worker killed mid-generation leaves no half file in use
    with FileLock(shared / "lift.lock"):
        if not done.exists():
            _generate_lift(shared)
            done.touch()
    return shared / "lift.hdf5"
