"""The operator zoo: worlds of six operators drawn at random, with style drawn independently of quality.

The six hand-written operators (`operators.py`) are one population, and a method tuned on it learns that
population's accidents (there, every novice trembles). A zoo world draws six new people: two per level, the
same MH layout and names. Each person's *style* -- speed and speed profile, path shape, heights, wrist turn,
gripper timing, tremor, patience, control rate -- is drawn from one distribution whatever their level, so a
trembling expert, a smooth but meandering novice, a slow careful expert and a fast sloppy okay operator all
occur. *Quality* is a set of task-level faults (`FAULTS`), each present in a person with a chance and at a rate
that depend on their level. A method that ranks zoo worlds well has learnt quality, not one population's style.

`draw_world(seed)` is a pure function of the seed: the same seed gives the same six people.
"""

from __future__ import annotations

import numpy as np

from worker.sim.operators import QUALITIES, OperatorStyle

PROFILES = ("smooth", "minjerk", "constant", "bursty", "keyboard")
PATHS = ("straight", "arc", "side", "meander")
FAULTS = ("hesitation", "overshoot", "recenter", "misgrasp", "detour", "wave", "lift_lower", "drop", "idle",
          "fail_recover")
# The OperatorStyle fields that make up a person's style, drawn the same way at every level.
STYLE_FIELDS = ("profile", "path", "speed", "gain", "accel", "jitter", "jitter_corr", "tolerance", "hover", "carry",
                "arc", "side", "meander", "grasp_shift", "yaw_bias", "settle_steps", "close_steps",
                "release_height", "linger_steps", "hold_steps", "habit_pause_prob", "habit_pause_steps")
# Per level: the chance that a person has a given fault at all, and the range its rate is drawn from.
FAULT_PRESENCE = {"better": 0.3, "okay": 0.7, "worse": 0.9}
FAULT_RATE = {"better": (0.02, 0.1), "okay": (0.15, 0.4), "worse": (0.3, 0.65)}
# Zoo attempts get this many times the task's horizon: a novice drawn with every fault needs the time.
HORIZON_FACTOR = 1.5
MIN_FAULTS = {"better": 0, "okay": 2, "worse": 4}  # a novice who happens to make no mistakes is no novice
# How long and how large faults are, by level: (hesitation steps, idle steps, size scale).
FAULT_EXTENT = {"better": ((3, 10), (8, 20), 0.7), "okay": ((6, 18), (12, 30), 1.0),
                "worse": ((10, 28), (18, 45), 1.3)}


def _log_uniform(rng: np.random.Generator, low: float, high: float) -> float:
    return float(np.exp(rng.uniform(np.log(low), np.log(high))))


def balanced_choice(seed: int, level: int, axis: int, options: tuple[str, ...], slot: int) -> str:
    """The option of one of a level's two operators in world `seed`, spread evenly over runs of worlds.

    Worlds come in blocks; in each block every option appears equally often at every level, in an order drawn
    at random per level and block. So a category of style is as likely at one level as at another (style stays
    independent of quality), and any few consecutive worlds hold every category at every level.
    """
    slots = int(np.lcm(len(options), 2))  # a block's slots per level: two operators per world
    block, position = divmod(seed, slots // 2)
    rng = np.random.default_rng([block, level, axis, 0x201])
    sequence = np.concatenate([rng.permutation(len(options)) for _ in range(slots // len(options))])
    return options[int(sequence[2 * position + slot])]


def draw_style(rng: np.random.Generator, profile: str, path: str) -> dict:
    """One person's style: every axis drawn from the same distribution whatever their level."""
    settle_high = int(rng.integers(1, 11))
    # A hand that changes its command slowly (small accel) must aim softly (small gain), or it circles its
    # target for ever; minjerk's reference does the smoothing, so its hand may be quick.
    accel = _log_uniform(rng, 0.05, 0.2) if profile == "smooth" else _log_uniform(rng, 0.2, 0.6)
    gain_high = min(2.0, 0.8 + 4 * accel)
    return dict(
        profile=profile,
        path=path,
        speed=float(rng.uniform(0.35, 1.0)),
        gain=_log_uniform(rng, 0.6, gain_high) * (1.6 if profile == "minjerk" else 1.0),
        accel=accel,
        jitter=_log_uniform(rng, 0.01, 0.16),
        jitter_corr=float(rng.uniform(0.6, 0.92)),
        tolerance=float(rng.uniform(0.004, 0.009)),
        hover=float(rng.uniform(0.04, 0.14)),
        carry=float(rng.uniform(0.05, 0.15)),
        arc=float(rng.choice([-1.0, 1.0]) * rng.uniform(0.03, 0.08)) if path == "arc" else 0.0,
        side=float(rng.uniform(0.05, 0.1)) if path == "side" else 0.0,
        meander=float(rng.uniform(0.01, 0.035)) if path == "meander" else 0.0,
        grasp_shift=float(rng.uniform(-0.01, 0.01)),
        yaw_bias=float(rng.uniform(-0.5, 0.5)),
        settle_steps=int(rng.integers(0, settle_high)),
        close_steps=int(rng.integers(4, 13)),
        release_height=float(rng.uniform(0.0, 0.03)),
        linger_steps=int(rng.integers(2, 11)),
        hold_steps=int(rng.choice([1, 1, 1, 2, 3])),
        habit_pause_prob=float(rng.uniform(0.0, 0.7)),
        habit_pause_steps=(2, int(rng.integers(4, 11))),
    )


def draw_faults(rng: np.random.Generator, quality: str) -> tuple[dict, list[str]]:
    """One person's faults at level `quality`: which they make, how often and how badly."""
    while True:
        present = [fault for fault in FAULTS if rng.random() < FAULT_PRESENCE[quality]]
        if len(present) >= MIN_FAULTS[quality]:
            break
    low, high = FAULT_RATE[quality]
    rate = {fault: float(rng.uniform(low, high)) if fault in present else 0.0 for fault in FAULTS}
    hesitate_steps, idle_steps, size = FAULT_EXTENT[quality]
    return dict(
        hesitate_prob=rate["hesitation"], hesitate_steps=hesitate_steps,
        overshoot_prob=rate["overshoot"], overshoot=size * float(rng.uniform(0.025, 0.05)),
        recenter_prob=rate["recenter"],
        misgrasp_prob=rate["misgrasp"], miss_distance=float(rng.uniform(0.045, 0.06)),  # clear of the object
        detour_prob=rate["detour"], detour=size * float(rng.uniform(0.03, 0.07)),
        # waving is a habit, not a chance: its rate sets how many cycles
        wave_cycles=int(np.ceil(4 * rate["wave"])), wave_amp=size * float(rng.uniform(0.02, 0.035)),
        lift_lower_prob=rate["lift_lower"],
        drop_prob=rate["drop"], drop_height=size * float(rng.uniform(0.03, 0.06)),
        idle_prob=rate["idle"], idle_steps=idle_steps,
        fail_recover_prob=rate["fail_recover"],
    ), present


def draw_world(seed: int) -> tuple[OperatorStyle, ...]:
    """Six operators (two per level, MH names) drawn for zoo world `seed`."""
    rng = np.random.default_rng([seed, 0x200])
    operators = []
    for level, quality in enumerate(QUALITIES):
        for slot, number in enumerate((1, 2)):
            profile = balanced_choice(seed, level, 0, PROFILES, slot)
            path = balanced_choice(seed, level, 1, PATHS, slot)
            style = draw_style(rng, profile, path)
            faults, _ = draw_faults(rng, quality)
            operators.append(OperatorStyle(name=f"{quality}_operator_{number}", quality=quality, **style, **faults))
    return tuple(operators)
