"""The manipulation tasks and the script a person follows for each: what to grasp, where to take it.

A script is a generator of actions that drives a `Demonstrator`; it reads the live simulator for object poses,
checks its own grasps, and tries again when one failed, as a person at a teleoperation rig would.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from worker.sim.demonstrator import CLOSED, OPEN, Demonstrator, wrap, yaw_of_quat_wxyz

Script = Callable[[Demonstrator, object], Iterator[np.ndarray]]
GRASP_ATTEMPTS = 3


@dataclass(frozen=True)
class Task:
    """A robosuite task Discern can generate demonstrations for."""

    name: str  # the short name used on the command line
    env_name: str  # robosuite's environment name, stored in env_args
    horizon: int  # steps after which an attempt counts as failed
    script: Script


def _grasped(env, object_geoms) -> bool:
    return bool(env._check_grasp(gripper=env.robots[0].gripper["right"], object_geoms=object_geoms))


def _missed_by(hand: Demonstrator, attempt: int) -> np.ndarray:
    """Where a sloppy operator's first grasp lands off the object (zero for a good grasp)."""
    if attempt == 0 and hand.rng.random() < hand.style.misgrasp_prob:
        hand.note("misgrasp")
        angle = hand.rng.uniform(0, 2 * np.pi)
        return hand.style.miss_distance * np.array([np.cos(angle), np.sin(angle), 0.0])
    return np.zeros(3)


def _pick(hand: Demonstrator, env, grasp_point: Callable[[], np.ndarray], yaw: Callable[[], float], geoms,
          lift_to: Callable[[], np.ndarray]) -> Iterator[np.ndarray]:
    """Approach, descend, close and lift; retried until the object is held. Returns whether it is."""
    style, rng = hand.style, hand.rng
    for attempt in range(GRASP_ATTEMPTS):
        miss = _missed_by(hand, attempt)
        wrist = yaw()
        point = lambda miss=miss: grasp_point() + miss
        above = lambda point=point: point() + np.array([0.0, 0.0, style.hover])
        yield from hand.travel(above, yaw=wrist, grip=OPEN)
        if style.recenter_prob > 0 and rng.random() < style.recenter_prob:
            yield from _recenter(hand, above, wrist)
        yield from hand.move(point, yaw=wrist, grip=OPEN, speed=0.6 * style.speed, tolerance=0.006, precise=True)
        yield from hand.hold(style.settle_steps, grip=OPEN, yaw=wrist, precise=True)
        yield from hand.grip(CLOSED, style.close_steps)
        if attempt == 0 and style.fail_recover_prob > 0 and rng.random() < style.fail_recover_prob:
            hand.note("fail_recover")  # the object slips out just after the grasp: let go, back off, redo
            yield from hand.move(hand.eef_pos() + np.array([0.0, 0.0, 0.025]), yaw=wrist, grip=CLOSED,
                                 tolerance=0.01, max_steps=40)
            yield from hand.grip(OPEN, 4)
            yield from hand.move(hand.eef_pos() + np.array([0.0, 0.0, 0.05]), yaw=wrist, grip=OPEN, tolerance=0.02)
            continue
        if style.lift_lower_prob > 0 and rng.random() < style.lift_lower_prob:
            # lift a little (below Lift's success height), set it down again, then lift for real
            hand.note("lift_lower")
            low = hand.eef_pos()
            yield from hand.move(low + np.array([0.0, 0.0, 0.03]), yaw=wrist, grip=CLOSED, tolerance=0.01,
                                 max_steps=50)
            yield from hand.move(low + np.array([0.0, 0.0, 0.004]), yaw=wrist, grip=CLOSED, tolerance=0.008,
                                 max_steps=50, precise=True)
            yield from hand.hold(int(rng.integers(3, 10)), grip=CLOSED, yaw=wrist, precise=True)
        yield from hand.move(lift_to, yaw=wrist, grip=CLOSED, tolerance=0.02, max_steps=80)
        if _grasped(env, geoms):
            return True
        yield from hand.grip(OPEN, 8)
        yield from hand.move(hand.eef_pos() + np.array([0.0, 0.0, 0.05]), yaw=wrist, grip=OPEN, tolerance=0.02)
    return False


def _recenter(hand: Demonstrator, above: Callable[[], np.ndarray], wrist: float) -> Iterator[np.ndarray]:
    """One to three small corrections over the object before descending, as an unsure operator lines up."""
    hand.note("recenter")
    for _ in range(int(hand.rng.integers(1, 4))):
        angle = hand.rng.uniform(0, 2 * np.pi)
        offset = hand.rng.uniform(0.012, 0.03) * np.array([np.cos(angle), np.sin(angle), 0.0])
        yield from hand.move(lambda o=offset: above() + o, yaw=wrist, grip=OPEN, tolerance=0.008, max_steps=40)
        yield from hand.move(above, yaw=wrist, grip=OPEN, tolerance=0.008, max_steps=40)


def _carry(hand: Demonstrator, held: Callable[[], np.ndarray], goal: Callable[[], np.ndarray]
           ) -> Callable[[], np.ndarray]:
    """A target for the hand that brings the *held object* to `goal`, closed-loop on where it really is."""
    return lambda: hand.eef_pos() + (goal() - held())


def _place(hand: Demonstrator, held: Callable[[], np.ndarray], place_at: np.ndarray,
           yaw: float | Callable[[], float] | None, clearance: float) -> Iterator[np.ndarray]:
    """Carry the held object above `place_at`, line it up, lower it, let go and back off."""
    style = hand.style
    above = place_at + np.array([0.0, 0.0, clearance + style.carry])
    yield from hand.travel(_carry(hand, held, lambda: above), yaw=yaw, grip=CLOSED)
    yield from hand.wave(_carry(hand, held, lambda: above), yaw=yaw, grip=CLOSED)
    yield from hand.pause_maybe(CLOSED)
    release = place_at + np.array([0.0, 0.0, style.release_height])
    if style.drop_prob > 0 and hand.rng.random() < style.drop_prob:
        hand.note("drop")
        release = release + np.array([0.0, 0.0, style.drop_height])
    yield from hand.move(_carry(hand, held, lambda: release), yaw=yaw, grip=CLOSED,
                         speed=0.6 * style.speed, tolerance=0.006, max_steps=150, precise=True)
    yield from hand.grip(OPEN, 6)
    yield from hand.move(hand.eef_pos() + np.array([0.0, 0.0, 0.1]), yaw=None, grip=OPEN, tolerance=0.02)


def lift_script(hand: Demonstrator, env) -> Iterator[np.ndarray]:
    """Lift: grasp the cube and raise it."""
    body = env.cube_body_id
    cube = lambda: np.array(env.sim.data.body_xpos[body])
    yaw = lambda: hand.nearest_yaw(yaw_of_quat_wxyz(env.sim.data.body_xquat[body]), np.pi / 2)
    lift_to = lambda: cube() * np.array([1, 1, 0]) + np.array([0, 0, 0.9 + hand.style.carry])
    if not (yield from _pick(hand, env, lambda: cube() + np.array([0.0, 0.0, -0.002]), yaw, env.cube, lift_to)):
        return
    yield from hand.move(lift_to, yaw=None, grip=CLOSED, tolerance=0.02)


def can_script(hand: Demonstrator, env) -> Iterator[np.ndarray]:
    """PickPlaceCan: take the can from the left bin to its quarter of the right bin."""
    body = env.obj_body_id["Can"]
    can = lambda: np.array(env.sim.data.body_xpos[body])
    yaw = lambda: hand.eef_yaw() + hand.style.yaw_bias * 0.3
    lift_to = lambda: can() * np.array([1, 1, 0]) + np.array([0, 0, 1.0 + hand.style.carry])
    model = next(obj for obj in env.objects if obj.name == "Can")
    if not (yield from _pick(hand, env, lambda: can() + np.array([0.0, 0.0, 0.005]), yaw, model, lift_to)):
        return
    goal = np.array(env.target_bin_placements[env.object_to_id["can"]], dtype=float)
    goal[2] = 0.87
    yield from _place(hand, can, goal, yaw=None, clearance=0.12)


def square_script(hand: Demonstrator, env) -> Iterator[np.ndarray]:
    """NutAssemblySquare: grasp the nut by its handle and drop it over the square peg."""
    nut_model = env.nuts[0]
    body = env.obj_body_id[nut_model.name]
    handle_site = env.sim.model.site_name2id(nut_model.important_sites["handle"])
    nut = lambda: np.array(env.sim.data.body_xpos[body])
    handle = lambda: np.array(env.sim.data.site_xpos[handle_site])

    def grasp_point() -> np.ndarray:
        along = handle() - nut()
        along[2] = 0.0
        along /= np.linalg.norm(along)
        return handle() + hand.style.grasp_shift * along

    def grasp_yaw() -> float:
        along = handle() - nut()
        return hand.nearest_yaw(float(np.arctan2(along[1], along[0])), np.pi)

    lift_to = lambda: hand.eef_pos() * np.array([1, 1, 0]) + np.array([0, 0, 1.0 + hand.style.carry])
    if not (yield from _pick(hand, env, grasp_point, grasp_yaw, nut_model, lift_to)):
        return
    # Line the nut's square hole up with the peg: turn the wrist by the nut's yaw error (mod 90 degrees).
    aligned = lambda: hand.eef_yaw() + wrap(-yaw_of_quat_wxyz(env.sim.data.body_xquat[body]), np.pi / 2)
    peg = np.array(env.sim.data.body_xpos[env.peg1_body_id], dtype=float)
    peg_top = peg + np.array([0.0, 0.0, 0.1 + 0.012])
    yield from _place(hand, nut, peg_top, yaw=aligned, clearance=0.03)


TASKS: dict[str, Task] = {
    "lift": Task("lift", "Lift", horizon=400, script=lift_script),
    "can": Task("can", "PickPlaceCan", horizon=900, script=can_script),
    "square": Task("square", "NutAssemblySquare", horizon=1000, script=square_script),
}
