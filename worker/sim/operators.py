"""The six scripted human operators: a persistent style each, and the quality traits of their level.

robomimic's MH datasets come from six people, two per quality level (`better`, `okay`, `worse`). What makes
them hard to filter is that style varies as much within a level as between levels: one expert is quick and
curt, another slow and careful; a novice can be fast and still sloppy. These operators are built that way on
purpose, so that neither episode length nor action variance alone tells the levels apart.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

QUALITIES = ("better", "okay", "worse")


@dataclass(frozen=True)
class OperatorStyle:
    """How one operator moves. Distances in metres, times in control steps (20 Hz)."""

    name: str
    quality: str
    # -- motor style: how fast, how smooth, how steady
    speed: float  # largest translation command (|action| <= 1)
    gain: float  # command per 5 cm of remaining distance
    accel: float  # largest change of the command per step: small is smooth, large is curt
    jitter: float  # std of the hand's correlated tremor, in action units
    jitter_corr: float  # step-to-step correlation of that tremor
    tolerance: float  # how close counts as "there"
    # -- path style: where the hand goes
    hover: float  # height above the grasp point before descending
    carry: float  # height of the object above its goal while carrying
    arc: float  # sideways bulge of long moves (signed)
    grasp_shift: float  # grasp point offset along the object's long axis
    yaw_bias: float  # preferred wrist turn when several grasps are equivalent (rad)
    # -- gripper timing
    settle_steps: int  # pause at the grasp point before closing
    close_steps: int  # steps holding the gripper closed before lifting
    release_height: float  # height above the goal at which the object is let go
    linger_steps: int  # steps recorded after success before the operator stops
    # -- quality traits: what separates the levels
    hesitate_prob: float = 0.0  # chance of stopping mid-move to think
    hesitate_steps: tuple[int, int] = (0, 0)
    overshoot_prob: float = 0.0  # chance of overshooting a target and coming back
    overshoot: float = 0.0
    detour_prob: float = 0.0  # chance of wandering off the direct path on a long move
    detour: float = 0.0
    wave_cycles: int = 0  # side-to-side waving above the goal before placing
    wave_amp: float = 0.0
    misgrasp_prob: float = 0.0  # chance that a grasp misses and must be redone
    idle_prob: float = 0.0  # chance of a long idle pause between phases
    idle_steps: tuple[int, int] = (0, 0)

    def for_episode(self, rng: np.random.Generator) -> OperatorStyle:
        """The same person on another day: the style kept, its magnitudes jittered a little."""

        def vary(x: float, spread: float = 0.12) -> float:
            return float(x * np.exp(rng.normal(0.0, spread)))

        return replace(
            self,
            speed=min(1.0, vary(self.speed)),
            gain=vary(self.gain),
            accel=vary(self.accel),
            jitter=vary(self.jitter, 0.2),
            hover=vary(self.hover),
            carry=vary(self.carry),
            arc=vary(self.arc, 0.3),
            grasp_shift=self.grasp_shift + float(rng.normal(0.0, 0.002)),
            yaw_bias=self.yaw_bias + float(rng.normal(0.0, 0.05)),
            release_height=max(0.0, vary(self.release_height, 0.25)),
        )


OPERATORS: tuple[OperatorStyle, ...] = (
    # A quick, curt expert: saturated commands, straight lines, no wasted motion.
    OperatorStyle(
        name="better_operator_1", quality="better",
        speed=1.0, gain=1.6, accel=0.5, jitter=0.03, jitter_corr=0.8, tolerance=0.008,
        hover=0.05, carry=0.06, arc=0.0, grasp_shift=0.004, yaw_bias=0.0,
        settle_steps=1, close_steps=6, release_height=0.01, linger_steps=3,
    ),
    # A slow, careful expert: gentle acceleration, high safe arcs, long settling before each grasp.
    OperatorStyle(
        name="better_operator_2", quality="better",
        speed=0.4, gain=0.7, accel=0.05, jitter=0.02, jitter_corr=0.9, tolerance=0.005,
        hover=0.12, carry=0.14, arc=0.07, grasp_shift=-0.006, yaw_bias=0.3,
        settle_steps=10, close_steps=12, release_height=0.0, linger_steps=10,
    ),
    # An unsure operator: stops to think, overshoots now and then, brisk in between.
    OperatorStyle(
        name="okay_operator_1", quality="okay",
        speed=0.75, gain=1.2, accel=0.25, jitter=0.07, jitter_corr=0.85, tolerance=0.007,
        hover=0.08, carry=0.09, arc=-0.03, grasp_shift=0.008, yaw_bias=-0.2,
        settle_steps=4, close_steps=8, release_height=0.03, linger_steps=5,
        hesitate_prob=0.45, hesitate_steps=(8, 22), overshoot_prob=0.35, overshoot=0.04,
        misgrasp_prob=0.15,
    ),
    # A hasty operator: overshoots most targets and corrects, slightly unsteady.
    OperatorStyle(
        name="okay_operator_2", quality="okay",
        speed=0.6, gain=1.0, accel=0.12, jitter=0.06, jitter_corr=0.7, tolerance=0.007,
        hover=0.10, carry=0.11, arc=0.04, grasp_shift=-0.002, yaw_bias=0.15,
        settle_steps=3, close_steps=7, release_height=0.04, linger_steps=6,
        hesitate_prob=0.2, hesitate_steps=(5, 12), overshoot_prob=0.7, overshoot=0.05,
        detour_prob=0.25, detour=0.05, misgrasp_prob=0.2,
    ),
    # A jittery novice: fast but shaky, wanders, misses grasps, waves above the goal.
    OperatorStyle(
        name="worse_operator_1", quality="worse",
        speed=0.85, gain=1.3, accel=0.45, jitter=0.22, jitter_corr=0.6, tolerance=0.008,
        hover=0.07, carry=0.08, arc=0.0, grasp_shift=0.01, yaw_bias=-0.35,
        settle_steps=2, close_steps=5, release_height=0.06, linger_steps=2,
        hesitate_prob=0.15, hesitate_steps=(4, 10), overshoot_prob=0.4, overshoot=0.05,
        detour_prob=0.6, detour=0.08, wave_cycles=2, wave_amp=0.04, misgrasp_prob=0.45,
    ),
    # A slow, lost novice: smooth and gentle, but idles, detours, waves and drops from a height.
    OperatorStyle(
        name="worse_operator_2", quality="worse",
        speed=0.45, gain=0.8, accel=0.07, jitter=0.07, jitter_corr=0.9, tolerance=0.006,
        hover=0.11, carry=0.12, arc=-0.06, grasp_shift=-0.01, yaw_bias=0.45,
        settle_steps=6, close_steps=9, release_height=0.08, linger_steps=4,
        hesitate_prob=0.35, hesitate_steps=(10, 25), detour_prob=0.5, detour=0.07,
        wave_cycles=3, wave_amp=0.035, misgrasp_prob=0.3, idle_prob=0.5, idle_steps=(15, 40),
    ),
)

OPERATORS_BY_NAME = {op.name: op for op in OPERATORS}
