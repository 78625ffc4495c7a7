"""A demo's style signature: numbers that say who made it, not how well.

One person's demos share a way of moving -- pace, control rate, tremor, hover and carry heights, where they grip,
how they turn the wrist, how they approach -- and, in MH-style data, a level of skill. Demos whose signatures are
close are most likely the same person's (on zoo worlds, 99% of a ranked demo's five nearest neighbours were),
which `propagation.py` uses to pool the evidence of a person's demos.

Every number is made scale-free later (standardised over the demos compared), so units do not matter here.

Only habits belong here. Numbers that the episode sets rather than the person scatter one person's demos as
widely as anyone's, and each such number pulls a demo's nearest neighbours towards other people. The signature
once held seven: the hand's orientation at the grasp (four numbers; it follows the object's orientation, drawn
anew in every episode), where on the object the hand closed across the table's plane (two; scattered within
how closely the hand aims), and the highest the hand was before the grasp (usually where the robot started).
Left out, the share of style-graph edges that join one person's demos rose from 93% to 97-98% on the zoo's
unseen split (bench/zoo.py prints it), and L2D's ranking gained on every split of both tasks but one.
"""

from __future__ import annotations

import numpy as np

from worker.l2d.cues import EEF_KEY, MOVED, arm_commands, hand_positions, object_position
from worker.l2d.data import Demo
from worker.motion import CONTROL_RATE_HZ, speed_profile

MOVING_SPEED = 0.02  # m/s: the hand is on its way
HIGH_FREQUENCY_HZ = 3.0  # above this, the speed's power is shake, not strokes
SIGNATURE_SIZE = 14
# Signatures saved before the episode-set numbers were left out had 21 numbers; these are the columns that
# are no longer kept (the others are computed as they were), so a saved model's signatures still compare.
LEGACY_SIGNATURE_SIZE = 21
LEGACY_DROPPED = (9, 10, 11, 12, 13, 15, 16)


def _autocorrelation(values: np.ndarray) -> float:
    centred = values - values.mean(axis=0)
    power = float(np.sum(centred * centred))
    return float(np.sum(centred[1:] * centred[:-1]) / power) if power > 0 else 0.0


def style_signature(demo: Demo, hand_key: str = EEF_KEY, rate_hz: float = CONTROL_RATE_HZ) -> np.ndarray:
    """(SIGNATURE_SIZE,) numbers describing how the demo's operator moves, with `hand_key` as the hand's
    position; 0 where a number cannot be had."""
    length = demo.length
    eef = hand_positions(demo, hand_key)
    actions = np.asarray(demo.actions, dtype=float).reshape(length, -1)
    arm = arm_commands(actions)
    speed = speed_profile(eef, rate_hz) if length > 1 else np.zeros(1)
    moving = speed > MOVING_SPEED
    accel = np.diff(eef, n=2, axis=0) if length > 2 else np.zeros((1, 3))
    magnitude = np.linalg.norm(arm, axis=1) if arm.shape[1] else np.zeros(length)
    spectrum = np.abs(np.fft.rfft(speed - speed.mean())) ** 2
    frequencies = np.fft.rfftfreq(len(speed), 1.0 / rate_hz)
    closed = actions[:, -1] > 0
    close = int(np.argmax(closed)) if closed.any() else length - 1
    values = [
        np.median(speed[moving]) if moving.any() else 0.0,
        np.percentile(speed, 90),
        np.mean(np.all(np.abs(np.diff(arm, axis=0)) < 1e-9, axis=1)) if length > 1 and arm.shape[1] else 0.0,
        _autocorrelation(accel),
        np.log(np.mean(np.linalg.norm(accel, axis=1)) + 1e-9),
        np.median(magnitude),
        np.percentile(magnitude, 90),
        np.mean(magnitude > 0.95 * max(float(magnitude.max()), 1e-9)),
        spectrum[frequencies > HIGH_FREQUENCY_HZ].sum() / max(float(spectrum.sum()), 1e-12),
    ]
    obj = object_position(demo, hand_key)
    if obj is not None:
        # from the first frame, not from where the object comes to rest (cues.object_start): on the zoo, whose
        # objects all settle in their first frames, that makes the last number below minus the grasp's frame,
        # which tells people apart better than the hold did (style-graph purity, as bench/zoo.py measures it, 0.969
        # against 0.964 on unseen Lift, 0.833 against 0.800 on familiar; a one-off comparison)
        moved = np.linalg.norm(obj - obj[0], axis=1) > MOVED
        lifted = int(np.argmax(moved)) if moved.any() else length - 1
        approach = eef[: close + 1] - eef[0]
        direction = obj[0] - eef[0]
        direction = direction / max(float(np.linalg.norm(direction)), 1e-9)
        lateral = approach - np.outer(approach @ direction, direction)
        wiggle = np.linalg.norm(np.diff(lateral, n=2, axis=0), axis=1) if len(lateral) > 2 else np.zeros(1)
        values += [
            np.max(obj[:, 2]) - obj[0, 2],  # carry height
            eef[close, 2] - obj[close, 2],  # how high on the object the hand closes
            np.max(np.linalg.norm(lateral[:, :2], axis=1)),  # how far the approach strays from the line
            np.log(np.mean(wiggle) + 1e-9),
            lifted - close,  # how long the hand holds before the object moves
        ]
    values += [0.0] * (SIGNATURE_SIZE - len(values))
    signature = np.array(values, dtype=float)
    return np.where(np.isfinite(signature), signature, 0.0)


def current_signatures(signatures: np.ndarray) -> np.ndarray:
    """Signatures as this version computes them, from ones saved by any version (LEGACY_DROPPED)."""
    signatures = np.asarray(signatures, dtype=float)
    if signatures.ndim == 2 and signatures.shape[1] == LEGACY_SIGNATURE_SIZE:
        return np.delete(signatures, LEGACY_DROPPED, axis=1)
    return signatures
