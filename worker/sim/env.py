"""robosuite environments in the shape robomimic records them.

One place knows how Discern makes an environment (Panda, OSC_POSE delta control, low-dim observations),
how that is written to a file's `env_args`, and how an environment is made back from them, so generation
and replay cannot disagree.
"""

from __future__ import annotations

import os
import re
import warnings
from collections.abc import Mapping, MutableMapping
from pathlib import Path
from typing import Any

import numpy as np

from worker.hdf5_guard import DemoFileError

DEFAULT_MUJOCO_GL = "egl"  # headless rendering: no display needed


def default_mujoco_gl(environ: MutableMapping[str, str] = os.environ) -> str:
    """Give MuJoCo's rendering a headless backend (EGL) unless the user chose one in MUJOCO_GL; the backend in effect.

    Called where a program that renders starts (`discern record`, `discern worker`), before robosuite or mujoco
    is imported: both read MUJOCO_GL once, at import. Importing this module changes no environment variable.
    (robosuite, with its default macros, itself forces egl at import unless MUJOCO_GL is osmesa or glx.)
    """
    return environ.setdefault("MUJOCO_GL", DEFAULT_MUJOCO_GL)

# robomimic's EnvType.ROBOSUITE_TYPE: the `type` field of `env_args`.
ROBOSUITE_ENV_TYPE = 1

# The low-dim observations robomimic stores; `object` is the env's `object-state`.
OBS_KEYS = (
    "robot0_eef_pos",
    "robot0_eef_quat",
    "robot0_gripper_qpos",
    "robot0_gripper_qvel",
    "robot0_joint_pos",
    "object",
)


class _CurrentStderr:
    """Whatever `sys.stderr` is when robosuite writes: a handler pointed at the stderr of the moment would keep it
    after a caller swapped it back (a CLI runner's capture), and the next `setStream` flushes that closed file."""

    def write(self, text: str) -> int:
        import sys

        return sys.stderr.write(text)

    def flush(self) -> None:
        import sys

        sys.stderr.flush()


_STDERR = _CurrentStderr()


def _quiet_robosuite() -> Any:
    """Import robosuite without its start-up chatter (no private macros, optional robot models, mink IK).

    Those notes are printed at import through robosuite's own console handler; it is muted for the import and
    then pointed back at stderr for real errors only.
    """
    import contextlib
    import io
    import logging

    with warnings.catch_warnings(), contextlib.redirect_stderr(io.StringIO()):
        warnings.simplefilter("ignore")
        import robosuite
    for handler in logging.getLogger("robosuite_logs").handlers:
        if isinstance(handler, logging.StreamHandler) and not isinstance(handler, logging.FileHandler):
            handler.setStream(_STDERR)
        handler.setLevel(logging.ERROR)
    return robosuite


def default_env_kwargs() -> dict[str, Any]:
    """The keyword arguments of every environment Discern generates (all JSON-serialisable)."""
    robosuite = _quiet_robosuite()
    from robosuite.controllers import load_composite_controller_config

    controller = load_composite_controller_config(controller="BASIC", robot="Panda")
    return {
        "robots": ["Panda"],
        "controller_configs": controller,
        "has_renderer": False,
        "has_offscreen_renderer": False,
        "use_camera_obs": False,
        "use_object_obs": True,
        "reward_shaping": False,
        "control_freq": 20,
        "ignore_done": True,
        "hard_reset": False,
        "env_version": robosuite.__version__,
    }


def env_args_for(env_name: str) -> dict[str, Any]:
    """The `data` attribute `env_args` for a file generated from `env_name`."""
    kwargs = default_env_kwargs()
    version = kwargs.pop("env_version")
    return {"env_name": env_name, "type": ROBOSUITE_ENV_TYPE, "env_version": version, "env_kwargs": kwargs}


def seed_everything(seed: int) -> np.random.Generator:
    """robosuite 1.5.1 draws object placement and start noise from the global `np.random`; seed it too."""
    np.random.seed(seed % 2**32)
    return np.random.default_rng(seed)


def make_env(env_name: str, env_kwargs: Mapping[str, Any] | None = None, *, seed: int | None = None,
             **overrides: Any) -> Any:
    """A robosuite environment from a file's `env_args` pieces (or Discern's defaults).

    robosuite draws parts of the scene when it builds the environment (Lift's cube size) and keeps them across
    resets without `hard_reset`, as robomimic's files have it; with `seed` they are drawn the same every time.
    """
    robosuite = _quiet_robosuite()
    if seed is not None:
        seed_everything(seed)
    kwargs = dict(default_env_kwargs() if env_kwargs is None else env_kwargs)
    kwargs.pop("env_version", None)
    kwargs.pop("env_name", None)
    kwargs.update(overrides)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return robosuite.make(env_name, **kwargs)


class UnsafeEnvArgs(DemoFileError):
    """A file's env_kwargs ask robosuite for something robomimic data never needs: a file read, a window, a
    renderer of their own, or camera images large enough to exhaust memory."""


# The robosuite constructor arguments robomimic and Discern files carry, and what each may be. Anything else is
# refused: a string `controller_configs` is a path robosuite reads, `renderer_config` another, `has_renderer`
# opens a window on the worker, and camera sizes set what every step allocates.
_FLAG_KWARGS = {"has_renderer", "has_offscreen_renderer", "use_camera_obs", "use_object_obs", "reward_shaping",
                "ignore_done", "hard_reset", "render_collision_mesh", "render_visual_mesh", "lite_physics"}
_NUMBER_KWARGS = {"control_freq", "horizon", "reward_scale", "render_gpu_device_id", "seed"}
_NAME_KWARGS = {"robots", "env_configuration", "gripper_types", "camera_names", "render_camera", "base_types",
                "mount_types", "renderer"}
_OTHER_KWARGS = {"controller_configs", "initialization_noise", "table_full_size", "table_friction",
                 "table_offset", "camera_heights", "camera_widths", "camera_depths", "camera_segmentations",
                 "renderer_config", "env_version", "env_name"}
MAX_CAMERA_SIDE = 1024
MAX_CAMERAS = 8


def _names(value: Any) -> list[Any]:
    return list(value) if isinstance(value, list | tuple) else [value]


def check_env_kwargs(kwargs: Mapping[str, Any]) -> None:
    """Refuse (UnsafeEnvArgs, naming the key) env_kwargs that could read this machine's files, open a window,
    choose a renderer or allocate without bound; robomimic's own files pass."""
    unknown = sorted(set(kwargs) - _FLAG_KWARGS - _NUMBER_KWARGS - _NAME_KWARGS - _OTHER_KWARGS)
    if unknown:
        raise UnsafeEnvArgs(f"env_kwargs: {', '.join(unknown)} are not robosuite arguments robomimic files use")
    for key in _FLAG_KWARGS & set(kwargs):
        if not isinstance(kwargs[key], bool | int | type(None)):
            raise UnsafeEnvArgs(f"env_kwargs: {key} must be true or false")
    for key in _NUMBER_KWARGS & set(kwargs):
        if kwargs[key] is not None and (isinstance(kwargs[key], bool) or not isinstance(kwargs[key], int | float)):
            raise UnsafeEnvArgs(f"env_kwargs: {key} must be a number")
    for key in _NAME_KWARGS & set(kwargs):
        if not all(isinstance(v, str | type(None)) for v in _names(kwargs[key])):
            raise UnsafeEnvArgs(f"env_kwargs: {key} must be a name or a list of names")
    if kwargs.get("has_renderer"):
        raise UnsafeEnvArgs("env_kwargs: has_renderer would open a window on the worker; robomimic files say false")
    if kwargs.get("renderer") not in (None, "mujoco") or kwargs.get("renderer_config") is not None:
        raise UnsafeEnvArgs("env_kwargs: only robosuite's default renderer (mujoco, no renderer_config) is used")
    controllers = kwargs.get("controller_configs")
    if controllers is not None and not isinstance(controllers, Mapping):
        raise UnsafeEnvArgs("env_kwargs: controller_configs must be the controller's settings; a name or path "
                            "would make robosuite read a file of this machine")
    cameras = _names(kwargs.get("camera_names", []))
    if len(cameras) > MAX_CAMERAS:
        raise UnsafeEnvArgs(f"env_kwargs: {len(cameras)} camera_names, at most {MAX_CAMERAS}")
    for key in ("camera_heights", "camera_widths"):
        for side in _names(kwargs.get(key, [])):
            if not (isinstance(side, int) and not isinstance(side, bool) and 0 < side <= MAX_CAMERA_SIDE):
                raise UnsafeEnvArgs(f"env_kwargs: {key} must be whole numbers of pixels up to {MAX_CAMERA_SIDE}")


def make_env_from_args(env_args: Mapping[str, Any], *, seed: int | None = None, **overrides: Any) -> Any:
    """A robosuite environment from a file's parsed `env_args` attribute, its env_kwargs checked first; `seed`
    as for make_env."""
    if env_args.get("type", ROBOSUITE_ENV_TYPE) != ROBOSUITE_ENV_TYPE:
        raise ValueError(f"env_args type {env_args.get('type')!r} is not a robosuite environment")
    kwargs = env_args.get("env_kwargs") or {}
    check_env_kwargs(kwargs)
    return make_env(env_args["env_name"], kwargs, seed=seed, **overrides)


def observation(env: Any, raw: Mapping[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
    """The robomimic low-dim observation of the env's current state."""
    if raw is None:
        raw = env._get_observations(force_update=True)
    obs = {key: np.asarray(raw[key]) for key in OBS_KEYS if key != "object"}
    obs["object"] = np.asarray(raw["object-state"])
    return obs


def flat_state(env: Any) -> np.ndarray:
    """The simulator state as robomimic stores it in `states` (time, qpos, qvel)."""
    return np.array(env.sim.get_state().flatten())


_ASSET_PATH = re.compile(r'(file=")([^"]*?/robosuite/models/assets/)')


# Any attribute MuJoCo reads a path from: file= (meshes, textures, includes, ...) and the compiler's folders.
_PATH_ATTRIBUTE = re.compile(r"""\b(file|meshdir|texturedir|assetdir)\s*=\s*(["'])(.*?)\2""", re.DOTALL)


class UnsafeModelXML(DemoFileError):
    """A stored model names a file outside robosuite's assets: rendering it would read this machine's files."""


def localise_model_xml(xml: str) -> str:
    """Point mesh and texture paths of a stored model at this machine's robosuite install, and refuse any
    other path.

    Files carry absolute asset paths of the machine that wrote them; robomimic fixes them the same way. A model
    comes from an uploaded file, so a file that does not lie inside robosuite's assets after that (another
    folder, `..`, a relative path) is refused, as is a compiler folder that climbs out or is absolute: MuJoCo
    would read it, and its pixels could reach a labeler.
    """
    robosuite = _quiet_robosuite()
    assets = Path(robosuite.__file__).parent / "models" / "assets"
    localised = _ASSET_PATH.sub(lambda m: m.group(1) + str(assets) + "/", xml)
    root = assets.resolve()
    for match in _PATH_ATTRIBUTE.finditer(localised):
        name, value = match.group(1), match.group(3)
        if name != "file":  # a folder for relative files, which are refused below; it names no file itself
            safe = not Path(value).is_absolute() and ".." not in Path(value).parts
        else:
            safe = Path(value).is_absolute() and Path(value).resolve().is_relative_to(root)
        if not safe:
            raise UnsafeModelXML(f"the stored model reads {name}={value[:200]!r}, outside robosuite's assets; "
                                 "refused")
    return localised


def restore_state(env: Any, state: np.ndarray) -> None:
    """Put the simulator into a stored state and recompute what depends on it.

    The OSC controller keeps a goal pose of its own; it is reset to the restored pose so that actions applied
    afterwards (open-loop replay) start from it instead of pulling the arm back to the old goal.
    """
    env.sim.set_state_from_flattened(np.asarray(state, dtype=np.float64))
    env.sim.forward()
    for robot in env.robots:
        for controller in robot.composite_controller.part_controllers.values():
            controller.update(force=True)
            if hasattr(controller, "goal_pos"):  # arm (OSC) controllers; grippers keep no pose goal
                controller.reset_goal()
