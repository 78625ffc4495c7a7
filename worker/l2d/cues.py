"""Task cues: label-free, demo-level measures of how directly a demo does a pick-and-place task.

Across operators drawn at random (the zoo, worker/sim/zoo.py), what tells the levels apart is task-level
faults: a reach that backs off and comes again, a regrasp, an object lifted and set down, a long stop. How a
person moves -- speed, path shape, tremor -- is style, and a critic trained on three labelled people learns their
style as readily as their quality. These cues read the task instead, from the end effector, the object's
position (found in robomimic's `object` observation by `object_position`) and the gripper command (the last
action), and each is oriented so that higher is better.

`CueWeights` lets the user's labels decide how much each cue counts: non-negative weights fitted by a pairwise
(Bradley-Terry) loss on the labelled demos. A cue that disagrees with the labels gets weight 0, so a cue may
inform a ranking but never overrule the labels. Nor may chance: with few labelled demos some cue follows any
labels a little, shuffled ones too, and weighted cues are standardised before they join the score, so a weak
accidental weight would rank new people on its own. A fit can therefore carry a permutation p-value, how often
the same fit on shuffled labels explains them as well, and scoring then uses the weights only below a level
(L2DConfig.cue_significance; off at its default of 1, where the check is not run at all).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize
from threadpoolctl import threadpool_limits

from worker.l2d.data import CUE_NAMES, RANK, Demo
from worker.motion import CONTROL_RATE_HZ, sparc, speed_profile

CUES = CUE_NAMES  # in this order; new cues only ever join at the end
# The cues that count task events (a grasp after the first; a lift or a lowering of the object): a clean demo
# makes the same count whatever its style (evidence.events_as_measured).
EVENT_CUES = ("regrasps", "height_swings", "relifts", "stalls")
# The cues of models saved before `relifts` existed, in their order (CUES only ever grows at its end).
FIRST_CUES = CUES[:8]
EEF_KEY = "robot0_eef_pos"
OBJECT_KEY = "object"
MOVED = 0.01  # m: the object has left its start once it is this far from it
# m: an object that keeps within this of where it is for LONG_STOP frames is at rest. An object drops or rolls
# into place as an episode begins (robosuite places it above its surface: 1.2 cm in Lift, 6 cm in Square), so
# its start is where it first rests, not where the first frame has it (which had every zoo demo's object
# "moved" by its second frame, leaving the reach no frames and the carry the whole demo).
AT_REST = 0.002
SWING = 0.01  # m: an object height swing smaller than this is noise, not a lift or a lowering
# m: `relifts` counts swings of the object's height only this far above where it rested when first grasped, so
# it counts the object leaving its surface and coming back to it, not how a carried object wanders: on Square
# zoo world 7 a trembling expert's nut rose and sank by 1-3 cm all the way over the peg (bands of 2-10 cm
# gave the same counts there).
RELIFT_BAND = 0.05
STOP_SPEED = 0.01  # m/s: slower than this the hand has stopped
LONG_STOP = 12  # frames (0.6 s at 20 Hz): a stop this long is a pause in the task, not a settle
# m: a hand that ends LONG_STOP frames within this of where it began has made no progress, however it trembled
# meanwhile (a trembling hand holding still on the zoo moves at 2.5-7 cm/s, never below STOP_SPEED)
STALL_DISTANCE = 0.01
# A hand that makes no progress while its commands, averaged over the while, still push at this share of the
# demo's median command is blocked (pressing on the object, or at the edge of its reach), not pausing.
STALL_PUSH = 0.5
WEIGHT_PENALTY = 1.0  # L2 on the cue weights (per cue), against fitting the labelled people's accidents
# Label shufflings behind a fit's p-value; the smallest p-value is 1 / (PERMUTATIONS + 1) = 0.01.
PERMUTATIONS = 99
# Where an object's position may start in robosuite's `object` observation. Each object there is a position (3)
# and a quaternion (4), in the world and relative to the hand, in an order that depends on the task: robosuite
# 1.5.1's Lift starts with the cube's position (then its quaternion and the gripper-to-cube position), its Can
# and Square with the object relative to the hand (then that quaternion, then the object's own position).
POSITION_OFFSETS = (0, 7)


def _legs(values: np.ndarray, threshold: float) -> int:
    """How many monotone rises and falls larger than `threshold` a series makes (hysteresis)."""
    count, direction, low, high = 0, 0, values[0], values[0]
    for value in values[1:]:
        high, low = max(high, value), min(low, value)
        if direction >= 0 and high - value > threshold:
            count, direction, low = count + 1, -1, value
        elif direction <= 0 and value - low > threshold:
            count, direction, high = count + 1, 1, value
    return count


def _relifts(height: np.ndarray, closed: np.ndarray) -> int:
    """Rises and falls (larger than SWING) of the object's height within RELIFT_BAND of its height at the first
    grasp, from that grasp on: a clean pick lifts once (and a place sets down once), whatever happens higher up."""
    start = 0 if closed[0] else _first_grasp(closed)
    if start >= len(height) - 1:
        return 0
    above = np.clip(height[start:] - height[start], 0.0, RELIFT_BAND)
    return _legs(above, SWING)


def _stop_frames(speed: np.ndarray) -> int:
    """Frames spent in stops of at least LONG_STOP frames."""
    total = run = 0
    for still in speed < STOP_SPEED:
        run = run + 1 if still else 0
        total += (run == LONG_STOP) * LONG_STOP + (run > LONG_STOP)
    return total


def _stall_frames(eef: np.ndarray, closed: np.ndarray, arm: np.ndarray) -> int:
    """Frames the hand spends pausing mid-task. A pause is a run of LONG_STOP-frame windows that each end within
    STALL_DISTANCE of where they began; it lasts the run less one window (a run covers the windows around the
    pause, and a hand easing into and out of a brief habitual pause makes a short one). Left out: runs within
    LONG_STOP frames of a grasp or a release (the gripper command changing) or of the demo's ends, where every
    person holds still for as long as their habit is, and runs whose mean arm command (`arm`, frames by axes)
    pushes on (STALL_PUSH). What is left is hesitations and idles, a fault at any pace and with any tremor."""
    length = len(eef)
    if length <= LONG_STOP:
        return 0
    still = np.flatnonzero(np.linalg.norm(eef[LONG_STOP:] - eef[:-LONG_STOP], axis=1) < STALL_DISTANCE)
    marks = np.zeros(length + 1, dtype=int)
    np.add.at(marks, still, 1)
    np.add.at(marks, still + LONG_STOP + 1, -1)
    covered = np.concatenate([[False], np.cumsum(marks[:length]) > 0, [False]])
    edges = np.flatnonzero(covered[1:] != covered[:-1])  # each run's first frame, then the frame after its last
    toggles = np.flatnonzero(closed[1:] != closed[:-1]) + 1
    usual = float(np.median(np.linalg.norm(arm, axis=1))) if arm.shape[1] else 0.0
    total = 0
    for start, end in zip(edges[::2], edges[1::2]):
        near_hold = np.any((toggles >= start - LONG_STOP) & (toggles < end + LONG_STOP))
        pushing = bool(arm.shape[1]) and np.linalg.norm(arm[start:end].mean(axis=0)) > STALL_PUSH * usual
        if start > LONG_STOP and end < length - LONG_STOP and not near_hold and not pushing:
            total += max(int(end - start) - LONG_STOP, 0)
    return total


# A position read relative to the hand has the length of the object's offset from the hand up to this much (m):
# the frames differ (world in Lift, the hand's in Square and Can), the distance does not.
RELATIVE_TOLERANCE = 0.005


def object_start(obj: np.ndarray, closed: np.ndarray) -> int:
    """The frame where the object first rests (AT_REST over LONG_STOP frames) before the hand first grasps it:
    where its start is. 0 where it never rests before then (the first frame is all there is to go by)."""
    before = min(_first_grasp(closed), len(obj))
    if before <= LONG_STOP:
        return 0
    still = np.flatnonzero(np.linalg.norm(obj[LONG_STOP:before] - obj[:before - LONG_STOP], axis=1) < AT_REST)
    return int(still[0]) if len(still) else 0


def settled(obj: np.ndarray, closed: np.ndarray) -> np.ndarray:
    """(frames, 3) the object's positions with every frame before it first rests (object_start) set to where it
    rests: the object as the task found it, before the hand came."""
    rest = object_start(obj, closed)
    found = obj.copy()
    found[:rest] = obj[rest]
    return found


def _first_grasp(closed: np.ndarray) -> int:
    """The frame where the gripper first closes after being open (the whole demo if it never does)."""
    closings = np.flatnonzero(closed[1:] & ~closed[:-1]) + 1
    return int(closings[0]) if len(closings) else len(closed)


def object_position(demo: Demo, hand_key: str = EEF_KEY) -> np.ndarray | None:
    """(frames, 3) the object's position in the world from the demo's `object` observation, or None without one.

    Of the places a position may sit (POSITION_OFFSETS), the one whose offset from the hand has, frame by frame,
    the length of another's (the object relative to the hand, in whatever frame); failing that, the one that
    moves least before the gripper first closes (an object at rest while the hand reaches for it). Reading
    the first three numbers instead, as this did before, took the nut's offset from the hand for its position
    in Square and Can files made with robosuite 1.5."""
    objects = demo.obs.get(OBJECT_KEY)
    if objects is None:
        return None
    values = np.asarray(objects, dtype=float).reshape(demo.length, -1)
    offsets = [o for o in POSITION_OFFSETS if values.shape[1] >= o + 3]
    if len(offsets) < 2:
        return values[:, :3] if offsets else None
    if hand_key in demo.obs:
        eef = hand_positions(demo, hand_key)
        misfit = {a: float(np.mean(np.abs(np.linalg.norm(values[:, b:b + 3], axis=1)
                                            - np.linalg.norm(values[:, a:a + 3] - eef, axis=1))))
                  for a in offsets for b in offsets if a != b}
        best = min(misfit, key=misfit.__getitem__)
        if misfit[best] <= RELATIVE_TOLERANCE:
            return values[:, best:best + 3]
    closed = np.asarray(demo.actions, dtype=float).reshape(demo.length, -1)[:, -1] > 0
    reach = values[: max(_first_grasp(closed), 2)]
    travel = [float(np.sum(np.linalg.norm(np.diff(reach[:, o:o + 3], axis=0), axis=1))) for o in offsets]
    start = offsets[int(np.argmin(travel))]
    return values[:, start:start + 3]


def hand_positions(demo: Demo, hand_key: str = EEF_KEY) -> np.ndarray:
    """(frames, 3) the hand's position: the first three columns of `hand_key`."""
    return np.asarray(demo.obs[hand_key], dtype=float).reshape(demo.length, -1)[:, :3]


def arm_commands(actions: np.ndarray) -> np.ndarray:
    """(frames, <= 3) the translation commands of (frames, dims) actions: the first three of robosuite's OSC
    actions, or every column but the gripper's last where there are fewer."""
    return actions[:, :3] if actions.shape[1] > 3 else actions[:, :-1]


def position_key(obs_keys: Sequence[str]) -> str:
    """The obs key the cues read as the hand's position: robomimic's end effector, else the first key given."""
    return EEF_KEY if EEF_KEY in obs_keys or not obs_keys else obs_keys[0]


def task_cues(demo: Demo, hand_key: str = EEF_KEY, rate_hz: float = CONTROL_RATE_HZ) -> np.ndarray:
    """The demo's cues, in CUES order, each higher = better, with `hand_key` as the hand's position (its first
    three columns). Cues that need the object are 0 without it."""
    if hand_key not in demo.obs:
        raise ValueError(f"{demo.name}: task cues need obs/{hand_key}, which it lacks")
    eef = hand_positions(demo, hand_key)
    actions = np.asarray(demo.actions, dtype=float).reshape(demo.length, -1)
    speed = speed_profile(eef, rate_hz)
    closed = actions[:, -1] > 0
    regrasps = max(int(closed[0]) + int(np.sum(np.diff(closed.astype(int)) == 1)) - 1, 0)
    cues = dict.fromkeys(CUES, 0.0)
    cues.update(length=-float(demo.length), regrasps=-float(regrasps), long_stops=-float(_stop_frames(speed)),
                sparc=sparc(speed, rate_hz) if len(speed) > 1 else 0.0,
                stalls=-float(_stall_frames(eef, closed, arm_commands(actions))))
    obj = object_position(demo, hand_key)
    if obj is not None:
        obj = settled(obj, closed)
        moved = np.linalg.norm(obj - obj[0], axis=1) > MOVED
        start = int(np.argmax(moved)) if moved.any() else demo.length - 1
        # before the object moves the hand should close in on it; after, the object on its final place
        reach = np.linalg.norm(eef[: start + 1] - obj[: start + 1], axis=1)
        carry = np.linalg.norm(obj[start:] - obj[-1], axis=1)
        path = float(np.sum(np.linalg.norm(np.diff(eef, axis=0), axis=1)))
        direct = float(reach[0] + carry[0])
        cues.update(
            reach_backtrack=-float(np.sum(np.maximum(np.diff(reach), 0))) / max(reach[0], 1e-3),
            carry_backtrack=-float(np.sum(np.maximum(np.diff(carry), 0))) / max(carry[0], 1e-3),
            height_swings=-float(_legs(obj[:, 2], SWING)),
            relifts=-float(_relifts(obj[:, 2], closed)),
            path_ratio=-path / max(direct, 1e-3),
        )
    values = np.array([cues[name] for name in CUES], dtype=float)
    return np.where(np.isfinite(values), values, 0.0)


def _pairs(rank: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every (better, worse) pair of demos by `rank`, lower ranks better."""
    better, worse = np.nonzero(rank[:, None] < rank[None, :])
    return better, worse


def _fit_weights(z: np.ndarray, ranks: np.ndarray, penalty: float,
                 start: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """For each row of `ranks` (one ranking of the demos each), the non-negative weights of the standardised
    cues `z` under a pairwise logistic loss that ranks lower rank (better) above higher, and how much they lower
    that (penalised) loss from no weights at all. The fit starts from `start` (default 0.1 each).

    The rankings' losses share no weights, so one L-BFGS-B run over all their weights at once finds each one's
    minimum (the loss is strictly convex), with a single optimiser's overhead instead of one per ranking: the
    label check's shufflings cost a fraction of what fitting them one by one did."""
    count, width = len(ranks), z.shape[1]
    pairs = [_pairs(rank) for rank in ranks]
    if not len(pairs[0][0]):  # a permutation keeps the number of pairs: none has any
        return np.zeros((count, width)), np.zeros(count)
    gaps = np.stack([z[better] - z[worse] for better, worse in pairs])  # (rankings, pairs, cues)

    def losses(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        margin = np.einsum("rpc,rc->rp", gaps, w)
        value = np.mean(np.logaddexp(0.0, -margin), axis=1) + penalty * np.sum(w * w, axis=1) / width
        grad = -np.einsum("rpc,rp->rc", gaps, 0.5 * (1 - np.tanh(margin / 2))) / gaps.shape[1] \
            + 2 * penalty * w / width
        return value, grad

    def total(flat: np.ndarray) -> tuple[float, np.ndarray]:
        value, grad = losses(flat.reshape(count, width))
        return float(value.sum()), grad.ravel()

    first = np.full(width, 0.1) if start is None else start
    found = minimize(total, np.tile(first, count), jac=True, method="L-BFGS-B", bounds=[(0.0, None)] * (count * width))
    weights = np.maximum(found.x.reshape(count, width), 0.0)
    return weights, np.log(2.0) - losses(weights)[0]


def _robust_scale(cues: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each cue's median and interquartile range (1 where it does not vary): outlying demos move neither."""
    scale = np.subtract(*np.percentile(cues, [75, 25], axis=0))
    return np.median(cues, axis=0), np.where(scale > 0, scale, 1.0)


def held_out_accuracy(cues: np.ndarray, rank: np.ndarray, penalty: float = WEIGHT_PENALTY) -> float:
    """How well cue weights carry over to a level they were not fitted on: for each labelled level in turn,
    weights fitted (as CueWeights.fit does) on the other levels' demos score the held-out ones, and each pair of
    a held-out and a fitted-on demo counts as right when their scores are in their labels' order (ties half).
    The share right over all folds; nan with fewer than three levels.

    In MH-style data each level is one person, so holding out a level holds out a person and their style:
    this asks whether what the weights learnt from two people ranks a third, which is what ranking new people
    needs and what fitting all the labels at once cannot tell."""
    levels = np.unique(rank)
    if len(levels) < 3:
        return float("nan")
    right = total = 0.0
    for held in levels:
        fitted, out = rank != held, rank == held
        center, scale = _robust_scale(cues[fitted])
        z = (cues - center) / scale
        (weights,), _ = _fit_weights(z[fitted], rank[fitted][None, :], penalty)
        score = z @ weights
        held_score, fitted_score = score[out][:, None], score[fitted][None, :]
        worse = rank[fitted][None, :] > held  # the fitted-on demos the held-out ones should score above
        right += float(np.sum(np.where(worse, held_score > fitted_score, held_score < fitted_score))
                       + 0.5 * np.sum(held_score == fitted_score))
        total += held_score.size * fitted_score.size
    return right / total


# Shufflings fitted in one optimisation at most: bounds the stacked pair gaps (e.g. 1000 labelled demos give
# about 330k pairs, 21 MB of gaps per shuffling) while keeping the per-run overhead small.
PERMUTATION_BATCH_BYTES = 64 * 2**20


@dataclass
class CueWeights:
    """Non-negative weights of robustly standardised cues, fitted so labelled better demos score higher, and
    the share of label shufflings under which the same fit explains the labels as well (`p_value`: None where
    the check was not run, 0 for weights saved before it existed, which were used unchecked)."""

    center: np.ndarray
    scale: np.ndarray
    weights: np.ndarray
    p_value: float | None = None
    held_out: float = float("nan")  # held_out_accuracy of the same fit; nan where not measured

    @classmethod
    def fit(cls, cues: np.ndarray, labels: Sequence[str], penalty: float = WEIGHT_PENALTY,
            permutations: int = PERMUTATIONS) -> CueWeights:
        """The weights, their held-out accuracy and, with `permutations` > 0, their chance check (the check
        costs about a second at 150 labels, the rest a few milliseconds)."""
        cues = np.asarray(cues, dtype=float)
        center, scale = _robust_scale(cues)
        z = (cues - center) / scale
        rank = np.array([RANK[label] for label in labels])
        # Each fit is tiny: BLAS threads only wait for each other, 15 times slower here on 2 busy cores.
        with threadpool_limits(limits=1):
            (weights,), (gain,) = _fit_weights(z, rank[None, :], penalty)
            held_out = held_out_accuracy(cues, rank, penalty)
            if not weights.any():
                return cls(center, scale, weights, 1.0, held_out)
            if permutations <= 0:
                return cls(center, scale, weights, None, held_out)
            shuffle = np.random.default_rng(0)  # fixed: the same labels always give the same p-value
            shuffled = np.stack([shuffle.permutation(rank) for _ in range(permutations)])
            batch = max(1, PERMUTATION_BATCH_BYTES // max(1, len(_pairs(rank)[0]) * z.shape[1] * z.itemsize))
            as_good = sum(int(np.sum(_fit_weights(z, shuffled[i:i + batch], penalty, weights)[1] >= gain))
                          for i in range(0, permutations, batch))
        return cls(center, scale, weights, (1 + as_good) / (1 + permutations), held_out)

    @property
    def checked(self) -> bool:
        """Whether the chance check was run (or the weights predate it and count as passed)."""
        return self.p_value is not None

    def usable(self, level: float) -> bool:
        """Whether these weights say anything the labels support at significance `level`; at level 1 every
        weight counts, checked or not."""
        if not self.weights.any():
            return False
        if level >= 1.0:
            return True
        if self.p_value is None:
            raise ValueError("these cue weights were fitted without the chance check: fit them with permutations")
        return self.p_value <= level

    def __call__(self, cues: np.ndarray) -> np.ndarray:
        """The weighted cue score of each row of `cues`."""
        return ((np.asarray(cues, dtype=float) - self.center) / self.scale) @ self.weights

    def to_arrays(self) -> dict[str, np.ndarray]:
        p_value = np.nan if self.p_value is None else self.p_value  # nan: not checked
        return {"center": self.center, "scale": self.scale, "weights": self.weights,
                "p_value": np.array(p_value), "held_out": np.array(self.held_out)}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> CueWeights:
        p_value = float(arrays.get("p_value", 0.0))  # absent: saved before the check, used unchecked
        return cls(arrays["center"], arrays["scale"], arrays["weights"], None if np.isnan(p_value) else p_value,
                   float(arrays.get("held_out", np.nan)))
