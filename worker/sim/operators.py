"""The six scripted human operators: a persistent style each, and the quality traits of their level.

robomimic's MH datasets come from six people, two per quality level (`better`, `okay`, `worse`). What makes
them hard to filter is that style varies as much within a level as between levels. So here style and quality
are separate axes:

- Style belongs to the person: speed profile (brisk and curt, or deliberate and smooth), approach path (straight
  or arcing, high or low), grasp point and wrist turn, gripper timing, carry height. In every level one
  operator is brisk and the other deliberate, and which number is brisk alternates between levels, so neither
  speed nor episode length lines up with quality, in the familiar split or the unseen one.
- Quality belongs to the level, with each person's own amounts: experts are direct and steady; okay operators
  hesitate, overshoot and correct; novices tremble, take detours, wave near the goal, miss and redo grasps,
  idle, and let go from a height.
"""

from __future__ import annotations

import dataclasses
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
    miss_distance: float = 0.035  # how far off the object a missed grasp lands
    idle_prob: float = 0.0  # chance of a long idle pause between phases
    idle_steps: tuple[int, int] = (0, 0)
    # -- more style, for the operator zoo (worker/sim/zoo.py); the defaults are the six operators' own ways
    profile: str = "smooth"  # speed profile: smooth, minjerk, constant, bursty, keyboard (see demonstrator.py)
    path: str = "arc"  # path shape: arc (bulge `arc`; 0 is straight), straight, side, meander
    side: float = 0.0  # "side": how far to the side of a target the last leg starts
    meander: float = 0.0  # "meander": std of the wandering via points of a long move
    hold_steps: int = 1  # control-rate quantisation: a command is kept for this many steps
    habit_pause_prob: float = 0.0  # patience: a short habitual pause before a long move (style, not a fault)
    habit_pause_steps: tuple[int, int] = (0, 0)
    # -- more faults, for the zoo
    recenter_prob: float = 0.0  # chance of re-centring over the object with small corrections before descending
    lift_lower_prob: float = 0.0  # chance of lifting a little, lowering back, and lifting again
    drop_prob: float = 0.0  # chance of letting go from `drop_height` above the goal
    drop_height: float = 0.0
    fail_recover_prob: float = 0.0  # chance of losing a held object right after the grasp and grasping again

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
            # drawn only where used, so the six operators' episodes stay as they were
            side=vary(self.side, 0.2) if self.side else 0.0,
            meander=vary(self.meander, 0.2) if self.meander else 0.0,
        )

    def to_json(self) -> dict:
        """Every parameter, JSON-ready: what a generated file's sidecar records of its operators."""
        return {key: list(value) if isinstance(value, tuple) else value
                for key, value in dataclasses.asdict(self).items()}


BRISK = dict(speed=0.95, gain=1.5, accel=0.45, tolerance=0.008, settle_steps=1, close_steps=5, linger_steps=3)
DELIBERATE = dict(speed=0.5, gain=0.8, accel=0.07, tolerance=0.005, settle_steps=8, close_steps=10,
                  linger_steps=8)

OPERATORS: tuple[OperatorStyle, ...] = (
    # -- experts: steady hands, straight to the point, no second tries
    OperatorStyle(name="better_operator_1", quality="better", **BRISK, jitter=0.025, jitter_corr=0.8,
                  hover=0.05, carry=0.06, arc=0.0, grasp_shift=0.004, yaw_bias=0.0, release_height=0.01),
    OperatorStyle(name="better_operator_2", quality="better", **DELIBERATE, jitter=0.02, jitter_corr=0.9,
                  hover=0.12, carry=0.14, arc=0.06, grasp_shift=-0.006, yaw_bias=0.3, release_height=0.0),
    # -- okay: stop to think, overshoot and come back, now and then a grasp to redo
    OperatorStyle(name="okay_operator_1", quality="okay", **DELIBERATE, jitter=0.06, jitter_corr=0.85,
                  hover=0.09, carry=0.10, arc=-0.04, grasp_shift=0.008, yaw_bias=-0.2, release_height=0.03,
                  hesitate_prob=0.45, hesitate_steps=(8, 22), overshoot_prob=0.45, overshoot=0.04,
                  detour_prob=0.1, detour=0.04, misgrasp_prob=0.15),
    OperatorStyle(name="okay_operator_2", quality="okay", **BRISK, jitter=0.07, jitter_corr=0.75,
                  hover=0.07, carry=0.09, arc=0.03, grasp_shift=-0.002, yaw_bias=0.15, release_height=0.04,
                  hesitate_prob=0.3, hesitate_steps=(5, 15), overshoot_prob=0.6, overshoot=0.05,
                  detour_prob=0.2, detour=0.05, misgrasp_prob=0.2),
    # -- novices: shaky, wandering, waving above the goal, missed grasps, idling, dropping from a height
    OperatorStyle(name="worse_operator_1", quality="worse", **BRISK, jitter=0.16, jitter_corr=0.65,
                  hover=0.08, carry=0.08, arc=0.0, grasp_shift=0.01, yaw_bias=-0.35, release_height=0.06,
                  hesitate_prob=0.2, hesitate_steps=(4, 12), overshoot_prob=0.35, overshoot=0.05,
                  detour_prob=0.55, detour=0.08, wave_cycles=2, wave_amp=0.04, misgrasp_prob=0.4,
                  idle_prob=0.3, idle_steps=(10, 30)),
    OperatorStyle(name="worse_operator_2", quality="worse", **DELIBERATE, jitter=0.12, jitter_corr=0.8,
                  hover=0.11, carry=0.12, arc=-0.06, grasp_shift=-0.01, yaw_bias=0.45, release_height=0.08,
                  hesitate_prob=0.3, hesitate_steps=(10, 25), overshoot_prob=0.25, overshoot=0.04,
                  detour_prob=0.5, detour=0.07, wave_cycles=3, wave_amp=0.035, misgrasp_prob=0.35,
                  idle_prob=0.45, idle_steps=(15, 40)),
)

OPERATORS_BY_NAME = {op.name: op for op in OPERATORS}
