"""The operator zoo: worlds of six people drawn at random, style independent of quality, faults recorded.

What the benchmarks rely on: a world is a pure function of its seed; no style parameter gives a person's level
away (across many worlds), while their faults do; every kind of person the fixed six lack occurs in the bench's
worlds; and a generated zoo file records who made each demo and which faults they made.
"""

from __future__ import annotations

import dataclasses
import json
from collections import Counter

import numpy as np
import pytest

from worker.demofile import DemoFile
from worker.sim.env import make_env
from worker.sim.episode import run_episode
from worker.sim.generate import generate, sidecar_path
from worker.sim.operators import OPERATORS, QUALITIES
from worker.sim.tasks import TASKS
from worker.sim.zoo import FAULTS, PATHS, PROFILES, STYLE_FIELDS, draw_world

BENCH_WORLDS = range(8)  # the worlds bench/zoo.py ranks by default
MANY_WORLDS = range(300)


def _people(worlds) -> list:
    return [op for seed in worlds for op in draw_world(seed)]


def _best_guess_accuracy(values: list, levels: list[str], bins: int = 10) -> float:
    """How often the level is guessed right from one parameter alone: the majority level of its bin or category."""
    if isinstance(values[0], str | tuple):
        keys = [str(v) for v in values]
    else:
        edges = np.quantile(values, np.linspace(0, 1, bins + 1)[1:-1])
        keys = list(np.searchsorted(edges, values))
    right = 0
    for key in set(keys):
        right += Counter(level for k, level in zip(keys, levels) if k == key).most_common(1)[0][1]
    return right / len(levels)


def test_a_world_is_six_mh_people_and_a_pure_function_of_its_seed():
    world = draw_world(5)
    assert [op.name for op in world] == [f"{q}_operator_{n}" for q in QUALITIES for n in (1, 2)]
    assert all(op.name.startswith(op.quality) for op in world)
    assert world == draw_world(5)
    assert world != draw_world(6)


def test_no_style_parameter_predicts_the_level_across_worlds():
    people = _people(MANY_WORLDS)
    levels = [op.quality for op in people]
    for name in STYLE_FIELDS:
        accuracy = _best_guess_accuracy([getattr(op, name) for op in people], levels)
        assert accuracy < 0.40, f"{name} guesses the level {accuracy:.0%} of the time (chance: 33%)"


def test_faults_do_predict_the_level():
    """The other side of the same coin: quality is there to be found, in the faults."""
    people = _people(MANY_WORLDS)
    levels = [op.quality for op in people]
    fault_load = [op.hesitate_prob + op.overshoot_prob + op.recenter_prob + op.misgrasp_prob + op.detour_prob
                  + op.lift_lower_prob + op.drop_prob + op.idle_prob + op.fail_recover_prob + op.wave_cycles / 4
                  for op in people]
    assert _best_guess_accuracy(fault_load, levels) > 0.75


def test_every_style_category_occurs_at_every_level_of_the_bench_worlds():
    people = _people(BENCH_WORLDS)
    for quality in QUALITIES:
        mine = [op for op in people if op.quality == quality]
        assert {op.profile for op in mine} == set(PROFILES), quality
        assert {op.path for op in mine} == set(PATHS), quality
        assert any(op.hold_steps > 1 for op in mine) and any(op.hold_steps == 1 for op in mine), quality


def test_the_people_the_fixed_six_lack_all_occur_in_the_bench_worlds():
    people = _people(BENCH_WORLDS)
    fixed_expert_tremor = max(op.jitter for op in OPERATORS if op.quality == "better")
    kinds = {
        "a trembling expert": lambda op: op.quality == "better" and op.jitter > 3 * fixed_expert_tremor,
        "a smooth but meandering novice": lambda op: op.quality == "worse" and op.path == "meander"
        and op.profile in ("smooth", "minjerk") and op.jitter < 0.05,
        "a slow careful expert": lambda op: op.quality == "better" and op.speed < 0.5,
        "a fast sloppy okay operator": lambda op: op.quality == "okay" and op.speed > 0.8,
        "a calm novice": lambda op: op.quality == "worse" and op.jitter < min(o.jitter for o in OPERATORS),
    }
    for kind, test in kinds.items():
        assert any(test(op) for op in people), f"no {kind} in zoo worlds {BENCH_WORLDS}"


@pytest.mark.slow
def test_every_profile_and_path_finishes_lift_and_notes_its_faults():
    """Each way of moving can do the task, and an operator making every fault has each one on record."""
    env = make_env("Lift", seed=0)
    expert = draw_world(0)[0]
    every_fault = dict(hesitate_prob=1.0, hesitate_steps=(3, 5), overshoot_prob=1.0, overshoot=0.03,
                       recenter_prob=1.0, detour_prob=1.0, detour=0.03, idle_prob=1.0, idle_steps=(5, 8),
                       lift_lower_prob=1.0, fail_recover_prob=1.0)
    people = [dict(profile="keyboard", path="meander", meander=0.02, hold_steps=1),
              dict(profile="constant", path="side", side=0.07, hold_steps=2, accel=0.4),
              dict(profile="minjerk", path="arc", arc=0.05, hold_steps=1, gain=2.0, accel=0.3),
              dict(profile="bursty", path="straight", hold_steps=3, **every_fault)]
    for number, change in enumerate(people):
        episode = run_episode(env, TASKS["lift"], dataclasses.replace(expert, **change), seed=40 + number)
        assert episode.success, change
        noted = {fault["fault"] for fault in episode.faults}
        if "recenter_prob" in change:
            assert noted >= {"hesitation", "overshoot", "recenter", "detour", "idle", "fail_recover",
                             "lift_lower"}
            steps = [fault["step"] for fault in episode.faults]
            assert steps == sorted(steps) and steps[-1] < episode.length
        else:
            assert not noted & set(FAULTS) - {"hesitation", "overshoot", "recenter", "misgrasp", "detour",
                                              "idle", "lift_lower", "fail_recover"}


@pytest.mark.slow
def test_a_zoo_file_records_its_people_and_their_faults(tmp_path):
    out = tmp_path / "zoo.hdf5"
    report = generate("lift", 1, seed=2, out=out, workers=2, zoo=3)
    assert report.demos == 6
    record = json.loads(sidecar_path(out).read_text())
    assert record["world"] == "zoo 3" and record["zoo_seed"] == 3 and record["task"] == "lift"
    assert record["operators"] == {op.name: op.to_json() for op in draw_world(3)}
    for name, tally in record["attempts"].items():  # each person's success rate: kept of attempts
        assert tally == {"kept": 1, "attempts": report.operators[name].attempts,
                         "failed": report.operators[name].attempts - 1}, name
    assert set(record["attempts"]) == set(record["operators"])
    with DemoFile(out) as f:
        names = f.demo_names
        masks = f.masks
    assert set(record["demos"]) == set(names)
    for name, demo in record["demos"].items():
        assert name in masks[demo["operator"]]
        assert demo["style"]["profile"] == record["operators"][demo["operator"]]["profile"]
        assert all(fault["fault"] in FAULTS and 0 <= fault["step"] < demo["length"] for fault in demo["faults"])
    assert {"unseen_known", "unseen_unknown", "familiar_known", "familiar_unknown"} <= set(masks)
