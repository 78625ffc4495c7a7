"""A scripted hand on the robot: turns "go there, holding this" into OSC_POSE delta actions in an operator's style.

Task scripts (`tasks.py`) say *what* to do as a sequence of moves; this module decides *how* a given operator
does it: speed, smoothness, tremor, arcs, overshoots, hesitations and idling. Every move is closed-loop on the
live simulator, like a person watching the arm, so a grasp that slipped or a detour is corrected, not replayed.

Moves are generators of 7-d actions (3 translation, 3 rotation as axis-angle, 1 gripper; all in [-1, 1]); the
episode runner steps the env with each one.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np
from scipy.spatial.transform import Rotation

from worker.sim.operators import OperatorStyle

Target = Callable[[], np.ndarray] | np.ndarray
Actions = Iterator[np.ndarray]

OPEN, CLOSED = -1.0, 1.0
# OSC_POSE output limits: an action of 1 asks for 5 cm or 0.5 rad more than the current pose.
POS_SCALE, ORI_SCALE = 0.05, 0.5
# The Panda's gripper frame pointing straight down at zero wrist turn: fingers close along world y.
PRECISE_STEADINESS = 0.3
DOWN = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def yaw_of_quat_wxyz(quat: np.ndarray) -> float:
    """Rotation of a body about the world z axis, from MuJoCo's (w, x, y, z) quaternion."""
    w, x, y, z = quat
    return float(np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)))


def wrap(angle: float, period: float = 2 * np.pi) -> float:
    """`angle` moved into [-period/2, period/2)."""
    return float((angle + period / 2) % period - period / 2)


class Demonstrator:
    """One operator's hand for one episode."""

    def __init__(self, env, style: OperatorStyle, rng: np.random.Generator):
        self.env = env
        self.style = style
        self.rng = rng
        self._robot = env.robots[0]
        self._site = self._robot.eef_site_id["right"]
        self._command = np.zeros(3)  # last translation command, for the acceleration limit
        self._tremor = np.zeros(3)
        self._last: np.ndarray | None = None  # the last action, repeated while a quantised command holds
        self._burst = (0, False)  # "bursty" profile: steps left in this burst, and whether it is a fast one
        self.steps = 0  # actions made so far
        self.faults: list[dict] = []  # the quality faults of this episode, each with the step it began at

    def note(self, fault: str) -> None:
        """Record that a quality fault begins now, so that every figure over generated data can be explained."""
        self.faults.append({"fault": fault, "step": self.steps})

    # -- what the operator sees
    def eef_pos(self) -> np.ndarray:
        return np.array(self.env.sim.data.site_xpos[self._site])

    def eef_rot(self) -> np.ndarray:
        return np.array(self.env.sim.data.site_xmat[self._site]).reshape(3, 3)

    def eef_yaw(self) -> float:
        turn = self.eef_rot() @ DOWN.T
        return float(np.arctan2(turn[1, 0], turn[0, 0]))

    def nearest_yaw(self, base: float, symmetry: float) -> float:
        """Of the equivalent wrist turns `base + k * symmetry`, the one this operator reaches for."""
        preferred = self.eef_yaw() + self.style.yaw_bias
        return base + symmetry * round((preferred - base) / symmetry)

    # -- the motor loop
    def _action(self, target: np.ndarray, yaw: float | None, grip: float, speed: float,
                steadiness: float = 1.0) -> np.ndarray:
        style = self.style
        if style.hold_steps > 1 and self._last is not None and self.steps % style.hold_steps:
            action = self._last.copy()  # a slow control loop: the last command stands a few steps more
            action[6] = grip
            return self._made(action)
        error = target - self.eef_pos()
        wanted = self._wanted(error, speed)
        if style.profile == "keyboard":  # keys are on or off: no smoothing
            self._command = wanted
        else:
            step = np.clip(wanted - self._command, -style.accel, style.accel)
            self._command = self._command + step
        self._tremor = style.jitter_corr * self._tremor + np.sqrt(1 - style.jitter_corr**2) * self.rng.normal(
            0.0, style.jitter, 3
        )
        action = np.zeros(7)
        action[:3] = np.clip(self._command + steadiness * self._tremor, -1.0, 1.0)
        if yaw is not None:
            goal = Rotation.from_euler("z", yaw).as_matrix() @ DOWN
            turn = Rotation.from_matrix(goal @ self.eef_rot().T).as_rotvec()
            action[3:6] = np.clip(0.8 * turn / ORI_SCALE, -0.6, 0.6)
        action[6] = grip
        return self._made(action)

    def _made(self, action: np.ndarray) -> np.ndarray:
        self._last = action
        self.steps += 1
        return action

    def _wanted(self, error: np.ndarray, speed: float) -> np.ndarray:
        """The translation command the operator's speed profile asks for, before smoothing.

        smooth and minjerk: proportional to the distance left (minjerk aims at a minimum-jerk reference, see
        `move`); constant: full speed until the last centimetre; bursty: proportional, in bursts of full and of
        a fifth of the speed; keyboard: each axis on or off at one speed (a finer one near the target).
        """
        style = self.style
        if style.profile == "keyboard":  # a key held far away, shorter presses nearer, taps in the last cm
            distance = float(np.linalg.norm(error))
            level = min(speed, 0.5) * (1.0 if distance > 0.03 else 0.35 if distance > 0.01 else 0.16)
            return np.where(np.abs(error) > 0.5 * style.tolerance, np.sign(error) * level, 0.0)
        if style.profile == "constant":
            distance = float(np.linalg.norm(error))
            wanted = error / max(distance, 1e-9) * speed * min(1.0, distance / 0.01)
        else:
            # a command kept for `hold_steps` steps acts that much longer: the same person aims that much softer
            wanted = style.gain / style.hold_steps * error / POS_SCALE
        if style.profile == "bursty":
            left, fast = self._burst
            if left <= 0:
                fast = not fast
                left = int(self.rng.integers(4, 11) if fast else self.rng.integers(3, 9))
            self._burst = (left - 1, fast)
            speed = speed if fast else 0.2 * speed
        norm = np.linalg.norm(wanted)
        if norm > speed:
            wanted *= speed / norm
        return wanted

    def move(
        self,
        target: Target,
        *,
        yaw: float | Callable[[], float] | None,
        grip: float,
        tolerance: float | None = None,
        speed: float | None = None,
        max_steps: int = 200,
        precise: bool = False,
    ) -> Actions:
        """Go to `target` (a point, or a function giving the point now) and stop there.

        A `precise` move (the last centimetres of a grasp or a placement) is made with a steadier hand, as
        people do: tremor is cut to a third.
        """
        tolerance = self.style.tolerance if tolerance is None else tolerance
        speed = self.style.speed if speed is None else speed
        start = self.eef_pos() if self.style.profile == "minjerk" else None
        duration = 1.0
        for k in range(max_steps):
            goal = np.asarray(target() if callable(target) else target, dtype=float)
            goal_yaw = yaw() if callable(yaw) else yaw
            near = np.linalg.norm(goal - self.eef_pos()) < tolerance
            turned = goal_yaw is None or abs(wrap(goal_yaw - self.eef_yaw())) < 0.05
            if near and turned and np.linalg.norm(self._command) < 0.25:
                return
            aim = goal
            if start is not None:  # track a minimum-jerk reference from where the move began
                if k == 0:
                    duration = max(5.0, float(np.linalg.norm(goal - start)) / (0.5 * speed * POS_SCALE))
                tau = min(1.0, (k + 1) / duration)
                aim = start + (10 * tau**3 - 15 * tau**4 + 6 * tau**5) * (goal - start)
            yield self._action(aim, goal_yaw, grip, speed, PRECISE_STEADINESS if precise else 1.0)

    def hold(self, steps: int, *, grip: float, yaw: float | None = None, precise: bool = False) -> Actions:
        """Stay put (the hand still trembles) for `steps`."""
        here = self.eef_pos()
        for _ in range(steps):
            yield self._action(here, yaw, grip, self.style.speed, PRECISE_STEADINESS if precise else 1.0)

    def fingers_moving(self) -> bool:
        joints = self._robot.gripper["right"].joints
        speed = [abs(self.env.sim.data.get_joint_qvel(joint)) for joint in joints]
        return max(speed) > 0.01

    def grip(self, grip: float, steps: int) -> Actions:
        """Close or open the gripper, watch the fingers until they stop, then wait `steps` more."""
        for _ in range(3):  # the fingers need a step or two to start moving
            yield from self.hold(1, grip=grip, precise=True)
        for _ in range(30):
            if not self.fingers_moving():
                break
            yield from self.hold(1, grip=grip, precise=True)
        yield from self.hold(steps, grip=grip, precise=True)

    # -- quality traits layered on plain moves
    def pause_maybe(self, grip: float) -> Actions:
        """A hesitation mid-task, or for the idle kind a long stop."""
        style, rng = self.style, self.rng
        if rng.random() < style.hesitate_prob:
            self.note("hesitation")
            yield from self.hold(int(rng.integers(*style.hesitate_steps, endpoint=True)), grip=grip)
        if rng.random() < style.idle_prob:
            self.note("idle")
            yield from self.hold(int(rng.integers(*style.idle_steps, endpoint=True)), grip=grip)

    def travel(self, target: Target, *, yaw: float | Callable[[], float] | None, grip: float) -> Actions:
        """A long move the way this operator makes it: arcs, detours, overshoots, pauses."""
        style, rng = self.style, self.rng
        goal = lambda: np.asarray(target() if callable(target) else target, dtype=float)
        start = self.eef_pos()
        path = goal() - start
        side = np.array([-path[1], path[0], 0.0])
        if style.habit_pause_prob > 0 and rng.random() < style.habit_pause_prob:  # patience, not a fault
            yield from self.hold(int(rng.integers(*style.habit_pause_steps, endpoint=True)), grip=grip)
        if style.path == "arc" and np.linalg.norm(side) > 1e-6 and abs(style.arc) > 1e-3:
            side /= np.linalg.norm(side)
            via = start + 0.5 * path + style.arc * side + np.array([0, 0, abs(style.arc) * 0.5])
            yield from self.move(via, yaw=yaw, grip=grip, tolerance=0.03)
        elif style.path == "side" and np.linalg.norm(side) > 1e-6 and style.side > 0:
            # come in level from one side: the last leg of the move is horizontal
            via = goal() + style.side * side / np.linalg.norm(side) + np.array([0.0, 0.0, 0.01])
            yield from self.move(via, yaw=yaw, grip=grip, tolerance=0.02)
        elif style.path == "meander" and style.meander > 0:
            for fraction in np.sort(rng.uniform(0.15, 0.85, int(rng.integers(2, 4)))):
                via = start + fraction * path + rng.normal(0.0, style.meander, 3) * np.array([1.0, 1.0, 0.5])
                via[2] = max(via[2], min(start[2], goal()[2]))
                yield from self.move(via, yaw=yaw, grip=grip, tolerance=0.025)
        if rng.random() < style.detour_prob:
            self.note("detour")
            wander = rng.normal(0.0, style.detour, 3) * np.array([1.0, 1.0, 0.4])
            via = start + rng.uniform(0.3, 0.7) * path + wander
            via[2] = max(via[2], goal()[2])
            yield from self.move(via, yaw=yaw, grip=grip, tolerance=0.02)
        yield from self.pause_maybe(grip)
        if rng.random() < style.overshoot_prob and np.linalg.norm(path) > 0.05:
            self.note("overshoot")
            beyond = goal() + style.overshoot * path / np.linalg.norm(path) * rng.uniform(0.6, 1.2)
            yield from self.move(beyond, yaw=yaw, grip=grip, tolerance=0.015)
        yield from self.move(target, yaw=yaw, grip=grip)

    def wave(self, center: Target, *, yaw: float | Callable[[], float] | None, grip: float) -> Actions:
        """Side-to-side waving above a goal, the way an unsure novice lines up."""
        style = self.style
        if style.wave_cycles:
            self.note("wave")
        for cycle in range(style.wave_cycles):
            for sign in (1.0, -1.0):
                offset = np.array([0.0, sign * style.wave_amp, 0.0]) if cycle % 2 == 0 else np.array(
                    [sign * style.wave_amp, 0.0, 0.0]
                )
                point = lambda o=offset: np.asarray(center() if callable(center) else center) + o
                yield from self.move(point, yaw=yaw, grip=grip, tolerance=0.015, max_steps=40)
