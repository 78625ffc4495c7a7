"""Helpers of the job tests: tiny training budgets, waiting on a job, real worker processes, checking exports."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from worker.demofile import LABEL_ATTR, PROVENANCE_ATTR, RANK_ATTR, SCORE_ATTR, DemoFile, validate

# A few seconds of training on the 36-demo Lift file; far too little to rank well, enough to run every stage.
# One model rather than the default ensemble: tests/test_l2d_ensemble.py covers that, and the jobs tests' LONG
# trains two members in processes, so a cancel or a shutdown is seen to stop them.
TINY = {"contrastive_steps": 10, "critic_steps": 20, "num_segments": 400, "device": "cpu", "ensemble_size": 1}
# The synthetic test files hold only these two of the default obs keys.
SMALL_FILE_KEYS = ["robot0_eef_pos", "object"]


def wait_for(read: Callable[[], dict[str, Any]], done: Callable[[dict[str, Any]], bool], timeout: float = 120,
             what: str = "the job") -> dict[str, Any]:
    deadline = time.monotonic() + timeout
    state = read()
    while not done(state):
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}: {state}")
        time.sleep(0.1)
        state = read()
    return state


def finished(state: dict[str, Any]) -> bool:
    return state["status"] in ("succeeded", "failed", "cancelled")


class WorkerProcess:
    """`discern worker` as a subprocess, its log collected for the test to read."""

    def __init__(self, env: dict[str, str], log_path: Path) -> None:
        full = {k: v for k, v in os.environ.items() if not k.startswith("DISCERN_")}
        full.update(env)
        self.log_path = log_path
        self._log = open(log_path, "w")  # noqa: SIM115 - closed in stop()
        self.process = subprocess.Popen([sys.executable, "-m", "server.cli", "worker"], env=full,
                                        stdout=self._log, stderr=subprocess.STDOUT, text=True)

    @property
    def log(self) -> str:
        return self.log_path.read_text()

    def wait_started(self, timeout: float = 60) -> None:
        wait_for(lambda: {"log": self.log, "code": self.process.poll()},
                 lambda s: "Huey consumer started" in s["log"] or s["code"] is not None, timeout,
                 "the worker to start")
        assert self.process.poll() is None, self.log

    def kill(self) -> None:
        self.process.send_signal(signal.SIGKILL)
        self.process.wait()
        self._log.close()

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self._log.close()


class Background:
    """Run a callable in a thread and re-raise its exception on join."""

    def __init__(self, target: Callable[[], object]) -> None:
        self.error: BaseException | None = None

        def run() -> None:
            try:
                target()
            except BaseException as exc:  # noqa: BLE001 - handed to the test thread
                self.error = exc

        self.thread = threading.Thread(target=run, daemon=True)
        self.thread.start()

    def join(self, timeout: float = 120) -> None:
        self.thread.join(timeout)
        assert not self.thread.is_alive(), "background work did not finish"
        if self.error is not None:
            raise self.error


def _storage(h5: h5py.File, demo: str) -> dict[str, tuple]:
    found = {}

    def visit(name: str, obj: Any) -> None:
        if isinstance(obj, h5py.Dataset):
            found[name] = (obj.dtype.str, obj.shape, obj.compression, obj.compression_opts, obj.chunks)

    h5["data"][demo].visititems(visit)
    return found


VERDICT_ATTRS = (RANK_ATTR, SCORE_ATTR, LABEL_ATTR)


def _without_verdicts(attrs: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in attrs.items() if k not in VERDICT_ATTRS}


def provenance_of(exported: Path) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
    """The export's provenance record (its root attribute) and each demo's verdict attributes (rank, score,
    label; only the demos that carry any), read as a robomimic user would, through h5py."""
    with h5py.File(exported) as h5:
        record = json.loads(h5.attrs[PROVENANCE_ATTR])
        verdicts = {name: {k: group.attrs[k] for k in VERDICT_ATTRS if k in group.attrs}
                    for name, group in h5["data"].items()}
    return record, {name: found for name, found in verdicts.items() if found}


def check_verdicts(exported: Path, ranking: list[dict[str, Any]], selected: list[str]) -> dict[str, Any]:
    """Each selected demo that the ranking holds carries its rank, score and predicted label (none where the
    method predicts none), no other demo carries any; returns the provenance record."""
    record, verdicts = provenance_of(exported)
    chosen = set(selected)
    expected = {}
    for item in ranking:
        if item["demo"] in chosen:
            found = {RANK_ATTR: item["rank"], SCORE_ATTR: item["score"]}
            if item["predicted_label"] is not None:
                found[LABEL_ATTR] = item["predicted_label"]
            expected[item["demo"]] = found
    assert verdicts == expected
    assert record["selection"]["demos"] == len(selected) and record["selection"]["filter_key"] == "discern_selected"
    return record


def check_subset_export(exported: Path, source: Path, selected: list[str]) -> None:
    """A robomimic file with exactly the selected demos, copied whole (attributes, arrays, compression), the
    `data` attributes kept with `total` updated, every filter key restricted, and `discern_selected`; the
    provenance attributes beside them (`check_verdicts` checks their values)."""
    assert [i.name for i in validate(exported)] == sorted(selected, key=lambda n: int(n.split("_")[1]))
    with DemoFile(exported) as out, DemoFile(source) as src:
        assert out.env_args == src.env_args
        assert out.total == sum(src.length(d) for d in selected)
        assert out.masks["discern_selected"] == selected
        for key, members in src.masks.items():
            assert out.masks[key] == [m for m in members if m in set(selected)], key
        for demo in selected:
            assert _without_verdicts(out.demo_attrs(demo)) == _without_verdicts(src.demo_attrs(demo))
            np.testing.assert_array_equal(out.actions(demo), src.actions(demo))
            for key in src.obs_keys():
                np.testing.assert_array_equal(out.obs(demo, key), src.obs(demo, key))
    with h5py.File(exported) as out, h5py.File(source) as src:
        assert dict(out["data"].attrs) | {"total": None} == dict(src["data"].attrs) | {"total": None}
        for demo in selected:
            assert _storage(out, demo) == _storage(src, demo)


def check_mask_export(exported: Path, source: Path, selected: list[str]) -> None:
    """The whole file, unchanged but for the added `discern_selected` filter key."""
    with DemoFile(exported) as out, DemoFile(source) as src:
        assert out.demo_names == src.demo_names
        assert out.total == src.total
        assert out.masks == {**src.masks, "discern_selected": selected}


@dataclass
class ScoreRow:
    """What store.finish_ranking reads of one ranked demo, for tests that write a ranking without training."""

    demo: str
    score: float = 1.0
    fraction_good: float | None = 0.5
    label: str | None = "good"
    tiebreak: float = 0.0


@dataclass
class TimelineRow:
    """What store.finish_ranking reads of one demo's segment timeline."""

    demo: str
    starts: tuple = (0, 4)
    ends: tuple = (4, 8)
    critic: tuple = (0.1, 0.2)
    labels: tuple = ("good", "bad")
