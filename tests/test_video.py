"""worker/video.py: a demo's video decodes back to one frame per `stride` steps at the demo's own pace, drawn
from its image obs or rendered from its states on worker processes, and a file that cannot be filmed says why."""

from __future__ import annotations

from pathlib import Path

import av
import numpy as np
import pytest

from tests.renderable_file import write_renderable_file
from worker.demofile import DemoFile, DemoWriter
from worker.video import RenderUnavailable, VideoSpec, encode_mp4, render_videos, video_source


def decoded(path: Path) -> tuple[list[np.ndarray], float]:
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        return [f.to_ndarray(format="rgb24") for f in container.decode(stream)], float(stream.average_rate)


def test_frames_encode_to_an_mp4_that_decodes_back_to_them(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    frames = [np.full((48, 64, 3), 10 * i, dtype=np.uint8) for i in range(12)]
    count, width, height = encode_mp4(iter(frames), tmp_path / "a.mp4", fps=10, crf=10)
    assert (count, width, height) == (12, 64, 48)
    back, fps = decoded(tmp_path / "a.mp4")
    assert len(back) == 12 and fps == 10 and back[0].shape == (48, 64, 3)
    assert all(abs(float(b.mean()) - 10 * i) < 3 for i, b in enumerate(back))  # each frame in its place
    data = (tmp_path / "a.mp4").read_bytes()
    assert data[4:8] == b"ftyp" and data.index(b"moov") < data.index(b"mdat")  # playable before it has all come
    with pytest.raises(ValueError, match="no frames"):
        encode_mp4(iter([]), tmp_path / "none.mp4", fps=10)
    assert not (tmp_path / "none.mp4").exists() and not list(tmp_path.glob(".*tmp"))
    with pytest.raises(ValueError, match="frame 1 is 32x32"):
        encode_mp4(iter([frames[0], rng.integers(0, 255, (32, 32, 3), dtype=np.uint8)]), tmp_path / "b.mp4", 10)


def test_image_obs_become_the_video_every_stride_steps(tmp_path: Path) -> None:
    path = tmp_path / "images.hdf5"
    with DemoWriter(path, {"env_name": "Lift", "type": 1, "env_kwargs": {"control_freq": 10}}) as writer:
        images = np.zeros((9, 6, 6, 3), dtype=np.uint8)
        images[:, :, :, 0] = np.arange(9)[:, None, None] * 25  # red rises step by step
        writer.add_demo({"agentview_image": images, "robot0_eef_pos": np.zeros((9, 3))}, np.zeros((9, 7)))
    (report,) = render_videos(path, ["demo_0"], tmp_path / "out", VideoSpec(stride=2), workers=1)
    assert (report.frames, report.length, report.stride, report.fps, report.source) == (5, 9, 2, 5.0, "dataset")
    back, fps = decoded(tmp_path / "out" / "demo_0.mp4")
    assert len(back) == 5 and fps == 5 and back[0].shape == (36, 36, 3)  # 6 px enlarged six times
    assert [round(float(b[..., 0].mean()) / 25) for b in back] == [0, 2, 4, 6, 8]  # steps 0, 2, 4, 6, 8


def test_a_file_that_cannot_be_filmed_says_what_it_lacks(tmp_path: Path) -> None:
    path = tmp_path / "low_dim.hdf5"
    with DemoWriter(path, {"env_name": "Lift", "type": 1, "env_kwargs": {}}) as writer:
        writer.add_demo({"robot0_eef_pos": np.zeros((5, 3))}, np.zeros((5, 7)), states=np.zeros((5, 4)))
    with DemoFile(path) as f, pytest.raises(RenderUnavailable, match="demo_0 stores no model XML"):
        video_source(f)
    with pytest.raises(RenderUnavailable, match="no model XML"):
        render_videos(path, ["demo_0"], tmp_path / "out")
    with pytest.raises(ValueError, match="even number of pixels"):
        VideoSpec(size=33)


@pytest.mark.slow
def test_demos_rendered_from_states_on_worker_processes(tmp_path: Path) -> None:
    path = write_renderable_file(tmp_path / "lift.hdf5", (8, 5))
    seen: list[str] = []
    reports = render_videos(path, ["demo_1", "demo_0"], tmp_path / "out", VideoSpec(size=48), workers=2,
                            progress=lambda done, message: seen.append(message))
    assert [r.demo for r in reports] == ["demo_1", "demo_0"]
    assert [(r.frames, r.width, r.source) for r in reports] == [(5, 48, "rendered"), (8, 48, "rendered")]
    assert len(seen) == 2
    frames, fps = decoded(tmp_path / "out" / "demo_0.mp4")
    assert len(frames) == 8 and fps == 20 and frames[0].shape == (48, 48, 3)
    assert frames[0].std() > 5 and not np.array_equal(frames[0], frames[-1])  # a scene, and the arm moved
