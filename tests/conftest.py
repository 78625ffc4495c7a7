"""Shared fixtures: one small generated Lift dataset per test session (generation takes ~30 s)."""

from __future__ import annotations

import pytest

from worker.sim.generate import generate
from worker.sim.operators import OPERATORS

SMALL_PER_OPERATOR = 6


@pytest.fixture(scope="session")
def lift_file(tmp_path_factory):
    """36 successful Lift demos, six per operator, in robomimic MH layout."""
    path = tmp_path_factory.mktemp("sim") / "lift.hdf5"
    report = generate("lift", SMALL_PER_OPERATOR, seed=3, out=path, workers=2)
    assert report.demos == SMALL_PER_OPERATOR * len(OPERATORS)
    return path
