"""A video of every demo, for people who judge a demo by watching it: H.264 MP4 files a browser plays and seeks.

Frames come from the file's image obs where it has them (robomimic's `*_image` keys), else they are rendered
from the stored simulator states with robosuite (`worker/sim/render.py`, the renderer the Rerun recordings
use). Every `stride`-th step becomes one video frame, shown for `stride` control steps, so the video runs in
the demo's own time: step t is at `t / control_freq` seconds, and frame k of the video is step `k * stride`.

A whole file is rendered by worker processes on all cores, each with one offscreen environment for all its
demos. Plain data in and out: a file path and demo names in, MP4 files and `VideoReport`s out; no SQL, no HTTP.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from worker.demofile import DemoFile, DemoFileError
from worker.sim.render import DEFAULT_CAMERA, RenderUnavailable, StateRenderer, image_obs_keys, open_state_renderer

__all__ = [
    "RENDERER_VERSION",
    "RenderUnavailable",
    "VideoReport",
    "VideoSource",
    "VideoSpec",
    "encode_mp4",
    "render_demo_video",
    "render_videos",
    "video_source",
]

RENDERER_VERSION = 1
"""Part of every cached video's name: raise it when the frames or the encoding change, so old videos are not
served as new ones."""
MEDIA_TYPE = "video/mp4"
MIN_SIDE = 32  # image obs smaller than this (tests' 8x8) are enlarged by whole pixels, so a player shows them
DEFAULT_CONTROL_FREQ = 20.0  # robosuite's default, for files whose env_args do not say
ROBOSUITE_ENV_TYPE = 1  # robomimic's EnvType.ROBOSUITE_TYPE

ProgressFn = Callable[[float, str], None]  # (fraction done 0..1, message), as in worker.l2d


@dataclass(frozen=True)
class VideoSpec:
    """How a demo is filmed: `size` pixels square when rendered, every `stride`-th step, H.264 at quality `crf`."""

    size: int = 128
    stride: int = 1
    camera: str = DEFAULT_CAMERA
    crf: int = 23  # x264's default; lower is better and larger

    def __post_init__(self) -> None:
        if not MIN_SIDE <= self.size <= 1024 or self.size % 2:
            raise ValueError(f"video size must be an even number of pixels from {MIN_SIDE} to 1024, got {self.size}")
        if not 1 <= self.stride <= 1000:
            raise ValueError(f"video stride must be from 1 to 1000 steps, got {self.stride}")
        if not 0 <= self.crf <= 51:
            raise ValueError(f"crf must be from 0 to 51, got {self.crf}")


@dataclass(frozen=True)
class VideoSource:
    """Where a file's frames come from: `image_key` (image obs) or, when None, rendering `camera` from states."""

    image_key: str | None
    camera: str
    control_freq: float

    @property
    def kind(self) -> str:
        return "dataset" if self.image_key else "rendered"


@dataclass(frozen=True)
class VideoReport:
    """One demo's video: what a player needs to map its time to the demo's steps."""

    demo: str
    frames: int  # video frames: ceil(length / stride)
    length: int  # the demo's steps
    stride: int
    fps: float  # control_freq / stride
    width: int
    height: int
    source: str  # "dataset" (image obs) or "rendered"
    bytes: int
    seconds: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _control_freq(env_args: dict[str, Any] | None) -> float:
    value = ((env_args or {}).get("env_kwargs") or {}).get("control_freq", DEFAULT_CONTROL_FREQ)
    try:
        freq = float(value)
    except (TypeError, ValueError):
        return DEFAULT_CONTROL_FREQ
    return freq if 0.1 <= freq <= 10_000 else DEFAULT_CONTROL_FREQ


def video_source(f: DemoFile, demos: Sequence[str] | None = None, camera: str = DEFAULT_CAMERA) -> VideoSource:
    """Where the videos of `demos` (default all) would come from, from attributes and shapes only (no robosuite).

    RenderUnavailable, saying what is missing, for a file that has no image obs and cannot be rendered: no
    `env_args`, not a robosuite environment, a demo without states or without its model XML.
    """
    freq = _control_freq(f.env_args)
    images = image_obs_keys(f)
    if images:
        preferred = f"{camera}_image"
        return VideoSource(preferred if preferred in images else images[0], camera, freq)
    why = "it has no image obs, and "
    if f.env_args is None:
        raise RenderUnavailable(why + "no env_args, so its environment cannot be rebuilt to render the states")
    kind = f.env_args.get("type", ROBOSUITE_ENV_TYPE)
    if kind != ROBOSUITE_ENV_TYPE:
        raise RenderUnavailable(why + f"its env_args type is {kind!r}, not a robosuite environment "
                                f"({ROBOSUITE_ENV_TYPE}), which is all Discern renders")
    for name in f.demo_names if demos is None else demos:
        info = f.info(name)
        if not info.has_states:
            raise RenderUnavailable(why + f"{name} stores no simulator states to render")
        if not info.has_model_file:
            raise RenderUnavailable(why + f"{name} stores no model XML (attribute model_file) to render its "
                                    "states in")
    return VideoSource(None, camera, freq)


def _rgb(image: np.ndarray) -> np.ndarray:
    """An (H, W, 3) uint8 frame with even sides of at least MIN_SIDE, as yuv420p H.264 needs."""
    image = np.asarray(image, dtype=np.uint8)
    if image.ndim == 2:
        image = image[..., None]
    if image.shape[-1] == 1:
        image = np.repeat(image, 3, axis=-1)
    elif image.shape[-1] == 4:
        image = image[..., :3]
    scale = max(1, -(-MIN_SIDE // max(1, min(image.shape[:2]))))
    if scale > 1:
        image = image.repeat(scale, axis=0).repeat(scale, axis=1)
    height, width = image.shape[:2]
    if height % 2 or width % 2:
        image = np.pad(image, ((0, height % 2), (0, width % 2), (0, 0)), mode="edge")
    return np.ascontiguousarray(image)


def encode_mp4(frames: Iterable[np.ndarray], out: str | os.PathLike[str], fps: float, crf: int = 23
               ) -> tuple[int, int, int]:
    """Encode RGB frames as an H.264 MP4 (yuv420p, moov atom first so a browser starts playing at once).

    Returns (frames, width, height). The file is written next to `out` and moved into place only when complete.
    """
    from fractions import Fraction

    import av

    out = Path(out)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    count, width, height = 0, 0, 0
    try:
        with av.open(str(tmp), mode="w", format="mp4", options={"movflags": "+faststart"}) as container:
            stream = container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1000),
                                          options={"crf": str(crf), "preset": "veryfast"})
            stream.pix_fmt = "yuv420p"
            for image in frames:
                rgb = _rgb(image)
                if count == 0:
                    height, width = rgb.shape[:2]
                    stream.width, stream.height = width, height
                elif rgb.shape[:2] != (height, width):
                    raise ValueError(f"frame {count} is {rgb.shape[1]}x{rgb.shape[0]}, the first {width}x{height}")
                container.mux(stream.encode(av.VideoFrame.from_ndarray(rgb, format="rgb24")))
                count += 1
            if count == 0:
                raise ValueError("no frames to encode")
            container.mux(stream.encode(None))
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return count, width, height


def _frames(f: DemoFile, demo: str, source: VideoSource, spec: VideoSpec,
            renderer: StateRenderer | None) -> Iterator[np.ndarray]:
    steps = np.arange(0, f.length(demo), spec.stride)
    if source.image_key is not None:
        for start in range(0, len(steps), 64):  # a window at a time, never a long demo's images whole
            chunk = steps[start:start + 64]
            yield from f.window(demo, f"obs/{source.image_key}", int(chunk[0]), int(chunk[-1]) + 1, spec.stride)
        return
    assert renderer is not None
    states = f.states(demo)
    if states is None:
        raise DemoFileError(f"{demo}: no states stored, so its frames cannot be rendered")
    for _, image in renderer.frames(states, f.model_file(demo), steps):
        yield image


def render_demo_video(f: DemoFile, demo: str, out: str | os.PathLike[str], spec: VideoSpec,
                      source: VideoSource, renderer: StateRenderer | None = None) -> VideoReport:
    """Write `demo`'s video to `out`; `renderer` is needed when the source renders from states."""
    started = time.perf_counter()
    length = f.length(demo)
    count, width, height = encode_mp4(_frames(f, demo, source, spec, renderer), out,
                                      source.control_freq / spec.stride, spec.crf)
    return VideoReport(demo, count, length, spec.stride, source.control_freq / spec.stride, width, height,
                       source.kind, Path(out).stat().st_size, round(time.perf_counter() - started, 3))


# --------------------------------------------------------------------------- a whole file, on all cores

_file: DemoFile | None = None
_source: VideoSource | None = None
_spec: VideoSpec | None = None
_renderer: StateRenderer | None = None
_start_error: Exception | None = None


def _start_worker(path: str, spec: VideoSpec, source: VideoSource) -> None:
    """One worker process: the file open and, where frames are rendered, one offscreen environment. A failure
    is kept and raised by each task, since one raised here would only say the pool broke."""
    global _file, _source, _spec, _renderer, _start_error
    from worker.sim.env import default_mujoco_gl

    default_mujoco_gl()  # before robosuite is imported: headless EGL unless the user chose a backend
    try:
        _file, _source, _spec = DemoFile(path), source, spec
        if source.image_key is None:
            _renderer = open_state_renderer(_file, source.camera, spec.size)
    except Exception as exc:  # noqa: BLE001 - raised again, whole, by every task of this process
        _start_error = exc


def _render_one(demo: str, out: str) -> VideoReport:
    if _start_error is not None:
        raise _start_error
    assert _file is not None and _source is not None and _spec is not None
    return render_demo_video(_file, demo, out, _spec, _source, _renderer)


def _render_here(path: str | os.PathLike[str], demos: Sequence[str], out_dir: Path, spec: VideoSpec,
                 source: VideoSource) -> Iterator[VideoReport]:
    """One worker's worth of demos in this process: no process to start, no second copy of robosuite."""
    with DemoFile(path) as f:
        renderer = open_state_renderer(f, source.camera, spec.size) if source.image_key is None else None
        try:
            for name in demos:
                yield render_demo_video(f, name, out_dir / f"{name}.mp4", spec, source, renderer)
        finally:
            if renderer is not None:
                renderer.close()


def render_videos(path: str | os.PathLike[str], demos: Sequence[str], out_dir: str | os.PathLike[str],
                  spec: VideoSpec = VideoSpec(), *, workers: int | None = None,
                  progress: ProgressFn | None = None,
                  on_video: Callable[[VideoReport, Path], None] | None = None) -> list[VideoReport]:
    """Render `demos` of the file at `path` into `out_dir/<demo>.mp4`, on `workers` processes (default: every
    core, at most one per demo). `on_video(report, file)` is called in this process as each video is done (the
    caller stores it; the file may be moved away), `progress` after each. Reports in the order of `demos`.
    """
    if not demos:
        return []
    if len(set(demos)) != len(demos):
        raise ValueError("a demo is named more than once")
    with DemoFile(path) as f:
        for name in demos:
            f.length(name)  # an unknown demo: DemoFileError naming it, before any process starts
        source = video_source(f, demos, spec.camera)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    workers = max(1, min(workers or os.cpu_count() or 1, len(demos)))
    reports: dict[str, VideoReport] = {}

    def finished(report: VideoReport) -> None:
        reports[report.demo] = report
        if on_video is not None:
            on_video(report, out_dir / f"{report.demo}.mp4")
        if progress is not None:
            progress(len(reports) / len(demos), f"rendered {report.demo} ({report.frames} frames)")

    if workers == 1:
        for report in _render_here(path, demos, out_dir, spec, source):
            finished(report)
        return [reports[name] for name in demos]
    context = multiprocessing.get_context("spawn")  # a fresh process for each EGL context; no forked GL state
    with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_start_worker,
                             initargs=(str(path), spec, source)) as pool:
        pending = {pool.submit(_render_one, name, str(out_dir / f"{name}.mp4")) for name in demos}
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    finished(future.result())
        except BaseException:
            for future in pending:
                future.cancel()
            raise
    return [reports[name] for name in demos]
