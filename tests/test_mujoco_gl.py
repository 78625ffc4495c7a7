"""MUJOCO_GL is set where a program that renders starts (`discern record`, `discern worker`), never by importing a
module, and only when the user has not set it: their own backend (osmesa, say) is kept, and rendering still
gets a headless default (egl)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from server import cli
from worker.sim.env import DEFAULT_MUJOCO_GL, default_mujoco_gl


def test_the_default_is_set_only_when_the_user_has_not() -> None:
    environ: dict[str, str] = {}
    assert default_mujoco_gl(environ) == DEFAULT_MUJOCO_GL == "egl"
    assert environ == {"MUJOCO_GL": "egl"}
    mine = {"MUJOCO_GL": "osmesa"}
    assert default_mujoco_gl(mine) == "osmesa" and mine == {"MUJOCO_GL": "osmesa"}


def test_importing_the_cli_and_the_simulator_sets_nothing() -> None:
    code = ("import os\nimport server.cli, server.app, worker.sim.env, worker.recording, server.jobs.runner\n"
            "print(os.environ.get('MUJOCO_GL'))\n")
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env)
    assert result.stdout.strip() == "None"


@pytest.mark.parametrize(("users", "expected"), [(None, "egl"), ("osmesa", "osmesa")])
def test_discern_record_sets_the_default_at_start(monkeypatch: pytest.MonkeyPatch, tmp_path: Path,
                                                  users: str | None, expected: str) -> None:
    if users is None:
        monkeypatch.delenv("MUJOCO_GL", raising=False)
    else:
        monkeypatch.setenv("MUJOCO_GL", users)
    result = CliRunner().invoke(cli.app, ["record", str(tmp_path / "none.hdf5"), "--model", str(tmp_path / "none"),
                                          "--out", str(tmp_path / "x.rrd")])
    assert result.exit_code == 2, result.output  # no such model: it fails, after start-up
    assert os.environ["MUJOCO_GL"] == expected


@pytest.mark.parametrize(("users", "expected"), [(None, "egl"), ("osmesa", "osmesa")])
def test_discern_worker_sets_the_default_before_it_runs_jobs(monkeypatch: pytest.MonkeyPatch, users: str | None,
                                                             expected: str) -> None:
    import server.jobs.consumer

    if users is None:
        monkeypatch.delenv("MUJOCO_GL", raising=False)
    else:
        monkeypatch.setenv("MUJOCO_GL", users)
    seen: list[str | None] = []

    class NoDatabase:
        def dispose(self) -> None:
            pass

    monkeypatch.setattr(cli, "_open_database", lambda settings: NoDatabase())
    monkeypatch.setattr(server.jobs.consumer, "run_worker", lambda *a, **k: seen.append(os.environ.get("MUJOCO_GL")))
    result = CliRunner().invoke(cli.app, ["worker"])
    assert result.exit_code == 0, result.output
    assert seen == [expected]
