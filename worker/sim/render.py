"""Frames of a file's demos: rendered from the stored simulator states with robosuite, or read from image obs.

One offscreen environment per process serves every demo of a file (the model is rebuilt only when a demo's
XML differs). The Rerun recordings (`worker/recording.py`) and the demo videos (`worker/video.py`) both draw
their frames here, so the two cannot disagree about a demo's look.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np

from worker.demofile import DemoFile

DEFAULT_CAMERA = "agentview"


class RenderUnavailable(RuntimeError):
    """Frames were asked to be rendered from states, but this file or machine cannot render them."""


def image_obs_keys(f: DemoFile) -> list[str]:
    """Obs keys holding (H, W, C) uint8 images, named `*_image` as robomimic names them."""
    keys = []
    for key, info in f.obs_keys().items():
        if key.endswith("_image") and len(info.shape) == 3 and info.shape[-1] in (1, 3, 4) and info.dtype == "uint8":
            keys.append(key)
    return sorted(keys)


class StateRenderer:
    """One offscreen robosuite environment for every demo of a file; frames of restored states."""

    def __init__(self, env_args: Mapping[str, Any], camera: str, size: int) -> None:
        from worker.sim.env import make_env_from_args

        self.camera, self.size = camera, size
        self._xml: str | None = None
        self._env = make_env_from_args(env_args, has_offscreen_renderer=True, use_camera_obs=False)
        self._env.reset()
        cameras = [self._env.sim.model.camera_id2name(i) for i in range(self._env.sim.model.ncam)]
        if camera not in cameras:
            self.close()
            raise RenderUnavailable(f"no camera {camera!r} in the environment; its cameras: {', '.join(cameras)}")

    def frames(self, states: np.ndarray, model_xml: str | None, at: np.ndarray) -> Iterator[tuple[int, np.ndarray]]:
        """Yield (frame, image) for the chosen frames; the model is rebuilt only when the demo's XML differs."""
        from worker.sim.env import localise_model_xml, restore_state

        if model_xml and model_xml != self._xml:
            self._env.reset_from_xml_string(localise_model_xml(model_xml))
            self._xml = model_xml
        for t in at:
            restore_state(self._env, states[t])
            image = self._env.sim.render(self.size, self.size, camera_name=self.camera)
            yield int(t), np.ascontiguousarray(image[::-1])  # OpenGL rows run bottom-up

    def close(self) -> None:
        self._env.close()


def open_state_renderer(f: DemoFile, camera: str, size: int) -> StateRenderer:
    """A renderer for `f`'s demos; RenderUnavailable saying why when the file or this machine cannot render."""
    if f.env_args is None:
        raise RenderUnavailable("the file has no env_args, so the environment cannot be rebuilt")
    if not f.demo_names or not f.info(f.demo_names[0]).has_states:
        raise RenderUnavailable("the file stores no simulator states")
    try:
        return StateRenderer(f.env_args, camera, size)
    except RenderUnavailable:
        raise
    except Exception as exc:  # no robosuite env of that name, no OpenGL backend, ...
        raise RenderUnavailable(f"cannot render with robosuite (MUJOCO_GL={os.environ.get('MUJOCO_GL')}): "
                                f"{type(exc).__name__}: {exc}") from exc
