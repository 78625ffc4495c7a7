"""Discern's Rerun recordings: what is logged where (read back from the .rrd), that Rerun's own verifier accepts
every file, frames from image obs or rendered from states, `discern record`, and the SDK's web viewer."""

from __future__ import annotations

import base64
import dataclasses
import io
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import time
import urllib.request
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from PIL import Image
from typer.testing import CliRunner

from server.cli import app
from worker.demofile import DemoFile, DemoWriter
from worker.l2d.config import L2DConfig
from worker.l2d.data import labels_from_masks, load_demos
from worker.l2d.segments import scoring_starts
from worker.recording import (
    DemoRecord,
    RenderUnavailable,
    frame_indices,
    records_from,
    step_series,
    write_recording,
)

RERUN = shutil.which("rerun") or str(Path(__file__).resolve().parents[1] / ".venv" / "bin" / "rerun")
TINY = L2DConfig(contrastive_steps=20, critic_steps=40, num_segments=1000, device="cpu", ensemble_size=1)


# --------------------------------------------------------------------------- reading a recording back


def verify(path: Path) -> None:
    """Rerun's own check that the file loads (footers included)."""
    done = subprocess.run([RERUN, "rrd", "verify", str(path)], check=False, capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr


def read_rrd(path: Path) -> dict[str, list[tuple[bool, dict[str, list]]]]:
    """Entity path -> [(static, {column: values})] of the recording store, one entry per chunk."""
    out: dict[str, list[tuple[bool, dict[str, list]]]] = defaultdict(list)
    for chunk in rr.chunk.RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        columns = {name: batch.column(name).to_pylist() for name in batch.schema.names
                   if name != "rerun.controls.RowId"}
        out[chunk.entity_path].append((chunk.is_static, columns))
    return out


def series(data, entity: str, component: str) -> tuple[np.ndarray, list]:
    """A temporal component over the frame timeline, sorted by frame."""
    frames, values = [], []
    for static, columns in data[entity]:
        if not static and component in columns:
            frames += columns["frame"]
            values += columns[component]
    order = np.argsort(frames, kind="stable")
    return np.asarray(frames)[order], [values[i] for i in order]


def static(data, entity: str, component: str):
    found = [columns[component][0] for is_static, columns in data[entity] if is_static and component in columns]
    assert found, f"no static {component} at {entity}"
    return found[-1]


def blueprint_origins(path: Path) -> list[str]:
    reader = rr.chunk.RrdReader(path)
    (blueprint,) = reader.blueprints()
    origins = []
    for chunk in reader.stream(store=blueprint).to_chunks():
        batch = chunk.to_record_batch()
        if "ViewBlueprint:space_origin" in batch.schema.names:
            origins += [row[0] for row in batch.column("ViewBlueprint:space_origin").to_pylist()]
    return origins


def step_value(frames: np.ndarray, values: list, t: int) -> float:
    """What a step-after plot shows at frame t."""
    return values[int(np.searchsorted(frames, t, side="right")) - 1][0]


def hand_made(path: Path, names: list[str], seed: int = 0) -> list[DemoRecord]:
    """Records with L2D's segment layout and random scores and labels, best rank first."""
    rng = np.random.default_rng(seed)
    records = []
    with DemoFile(path) as f:
        for rank, name in enumerate(names, 1):
            length = f.length(name)
            starts = scoring_starts(length, 48, 4.0)
            critic = rng.normal(size=len(starts))
            labels = ["good" if c > 0.3 else "okay" if c > -0.3 else "bad" for c in critic]
            records.append(DemoRecord(name, starts, np.minimum(starts + 48, length), critic, labels,
                                      score=1.0 / rank, fraction_good=float(np.mean([x == "good" for x in labels])),
                                      label="good" if rank == 1 else "bad", rank=rank))
    return records


# --------------------------------------------------------------------------- the pieces


def test_step_series_gives_each_frame_the_score_of_the_segment_centred_nearest_it():
    starts, ends = np.array([0, 12, 24]), np.array([48, 60, 72])  # centres 23.5, 35.5, 47.5
    critic = np.array([0.5, -1.0, 2.0])
    frames, values = step_series(starts, ends, critic, 72)
    assert frames.tolist() == [0, 30, 42, 71]
    assert values.tolist() == [0.5, -1.0, 2.0, 2.0]
    shown = [values[np.searchsorted(frames, t, side="right") - 1] for t in range(72)]
    centres = (starts + ends - 1) / 2
    assert shown == [critic[np.argmin(np.abs(centres - t))] for t in range(72)]
    # a demo shorter than a segment: one segment, one flat step over the whole demo
    frames, values = step_series(np.array([0]), np.array([30]), np.array([0.25]), 30)
    assert frames.tolist() == [0, 29] and values.tolist() == [0.25, 0.25]


def test_frame_indices_stride_keep_the_last_frame_and_respect_the_cap():
    assert frame_indices(10, 4).tolist() == [0, 4, 8, 9]
    assert frame_indices(9, 4).tolist() == [0, 4, 8]
    assert frame_indices(3, 1).tolist() == [0, 1, 2]
    capped = frame_indices(1000, 1, max_frames=5)
    assert capped.tolist() == [0, 250, 500, 749, 999]
    with pytest.raises(ValueError):
        frame_indices(10, 0)


def test_records_from_ranks_like_a_ranking_and_refuses_unscored_demos():
    from worker.l2d.data import DemoScore
    from worker.l2d.scoring import SegmentScores

    lines = [SegmentScores(n, np.array([0]), np.array([10]), np.array([c]), ["good"])
             for n, c in (("demo_0", 0.1), ("demo_1", 0.9), ("demo_2", 0.5))]
    scores = [DemoScore("demo_0", 0.5, 0.5, "okay", tiebreak=0.1), DemoScore("demo_1", 0.5, 0.5, "okay", tiebreak=0.9),
              DemoScore("demo_2", 0.9, 0.9, "good")]
    records = {r.name: r for r in records_from(lines, scores)}
    assert {n: r.rank for n, r in records.items()} == {"demo_2": 1, "demo_1": 2, "demo_0": 3}
    assert records["demo_2"].label == "good" and records["demo_1"].critic.tolist() == [0.9]
    with pytest.raises(ValueError, match="no score for demos demo_2"):
        records_from(lines, scores[:2])


# --------------------------------------------------------------------------- whole recordings


@pytest.mark.slow
def test_recording_without_frames_holds_scores_labels_channels_and_verdicts(lift_file, tmp_path):
    names = ["demo_4", "demo_0", "demo_11"]
    records = hand_made(lift_file, names)
    out = tmp_path / "job.rrd"
    seen = []
    report = write_recording(out, lift_file, records[::-1], render=False, recording_id="job-7",
                             progress=lambda fraction, message: seen.append(fraction))
    verify(out)
    assert report.demos == names  # best rank first, whatever the order given
    assert report.frame_source == dict.fromkeys(names, "none") and report.frames == dict.fromkeys(names, 0)
    assert seen == pytest.approx([1 / 3, 2 / 3, 1.0])
    (entry,) = rr.chunk.RrdReader(out).recordings()
    assert (entry.application_id, entry.recording_id) == ("discern", "job-7")

    data = read_rrd(out)
    assert not any("/frames" in entity for entity in data)
    assert "| 1 | demo_4 |" in static(data, "/ranking", "TextDocument:text")[0]
    # the overview plots the score that ranks, by rank, in a neutral colour
    assert static(data, "/ranking/score", "BarChart:values")[0]["buffer"] == pytest.approx([r.score for r in records])
    assert "/ranking/fraction_good" not in data
    with DemoFile(lift_file) as f:
        for record in records:
            base = f"/demos/{record.name}"
            length = f.length(record.name)
            # the step series shows each segment's score at its centre, and covers the whole demo
            frames, values = series(data, f"{base}/score/critic", "Scalars:scalars")
            assert frames[0] == 0 and frames[-1] == length - 1
            centres = np.round((record.starts + record.ends - 1) / 2).astype(int)
            assert [step_value(frames, values, c) for c in centres] == pytest.approx(record.critic.tolist())
            assert static(data, f"{base}/score/critic", "SeriesLines:interpolation_mode") == [2]  # StepAfter
            # one point series per GMM label, at the centres of that label's segments
            for label in set(record.labels):
                chosen = [i for i, x in enumerate(record.labels) if x == label]
                at, pts = series(data, f"{base}/score/{label}", "Scalars:scalars")
                assert at.tolist() == sorted(centres[chosen].tolist())
                assert [p[0] for p in pts] == pytest.approx(record.critic[chosen].tolist())
            at, text = series(data, f"{base}/segments", "TextLog:text")
            assert len(text) == len(record.starts) and f"[{record.starts[0]}, {record.ends[0]})" in text[0][0]
            # each segment's level is its label, never ERROR or WARN
            _, levels = series(data, f"{base}/segments", "TextLog:level")
            assert [x[0] for x in levels] == [label.upper() for label in record.labels]
            # channels: every frame, every component
            frames, eef = series(data, f"{base}/channels/robot0_eef_pos", "Scalars:scalars")
            assert frames.tolist() == list(range(length))
            np.testing.assert_allclose(np.asarray(eef), f.obs(record.name, "robot0_eef_pos"))
            assert static(data, f"{base}/channels/robot0_eef_pos", "SeriesLines:names") == ["x", "y", "z"]
            frames, grip = series(data, f"{base}/channels/robot0_gripper_qpos", "Scalars:scalars")
            np.testing.assert_allclose(np.asarray(grip), f.obs(record.name, "robot0_gripper_qpos"))
            # the gripper's two fingers (and x, y, z) each have a colour of their own
            for key, width in (("robot0_gripper_qpos", 2), ("robot0_eef_pos", 3)):
                colours = static(data, f"{base}/channels/{key}", "SeriesLines:colors")
                assert len(colours) == width and len(set(colours)) == width, (key, colours)
            # the verdict, as numbers and as text
            assert static(data, f"{base}/summary", "rank") == [record.rank]
            assert static(data, f"{base}/summary", "fraction_good") == pytest.approx([record.fraction_good])
            assert static(data, f"{base}/summary", "label") == [record.label]
            assert static(data, f"{base}/summary", "length") == [length]
            assert f"rank {record.rank} of 3" in static(data, f"{base}/summary", "TextDocument:text")[0]

    origins = blueprint_origins(out)
    assert "/ranking/score" in origins
    for name in names:
        assert f"/demos/{name}/score" in origins and f"/demos/{name}/channels/robot0_eef_pos" in origins
    assert "/ranking" in origins and not any("/frames" in o for o in origins)


@pytest.mark.slow
def test_rendered_frames_from_states_for_one_demo(lift_file, tmp_path):
    (record,) = hand_made(lift_file, ["demo_2"])
    out = tmp_path / "demo_2.rrd"
    report = write_recording(out, lift_file, [record], render=True, image_size=48, frame_stride=40)
    verify(out)
    with DemoFile(lift_file) as f:
        expected = frame_indices(f.length("demo_2"), 40)
    assert report.frame_source == {"demo_2": "rendered"} and report.frames == {"demo_2": len(expected)}

    data = read_rrd(out)
    frames, blobs = series(data, "/demos/demo_2/frames/agentview", "EncodedImage:blob")
    assert frames.tolist() == expected.tolist()
    images = [np.asarray(Image.open(io.BytesIO(bytes(blob[0])))) for blob in blobs]
    assert all(image.shape == (48, 48, 3) for image in images)
    assert all(image.std() > 5 for image in images)  # a scene, not a blank buffer
    assert not np.array_equal(images[0], images[-1])  # the arm moved
    assert "/ranking" not in data  # a per-demo recording shows that demo alone
    origins = blueprint_origins(out)
    assert "/demos/demo_2/frames/agentview" in origins and "/ranking" not in origins


def _write_file(path: Path, *, images: bool, lengths: tuple[int, ...] = (30, 14)) -> None:
    """Short demos without states, with or without an `agentview_image` key."""
    rng = np.random.default_rng(1)
    with DemoWriter(path, {"env_name": "Lift", "type": 1, "env_kwargs": {}}) as w:
        for length in lengths:
            obs = {"robot0_eef_pos": rng.normal(size=(length, 3)), "robot0_gripper_qpos": rng.normal(size=(length, 2))}
            if images:
                obs["agentview_image"] = rng.integers(0, 255, size=(length, 12, 16, 3), dtype=np.uint8)
            w.add_demo(obs, rng.normal(size=(length, 7)))


def test_image_obs_are_logged_as_the_frames_without_rendering(tmp_path):
    path = tmp_path / "images.hdf5"
    _write_file(path, images=True)
    records = hand_made(path, ["demo_0", "demo_1"])
    out = tmp_path / "images.rrd"
    report = write_recording(out, path, records, render=True, frame_stride=3, jpeg_quality=None)
    verify(out)
    assert report.frame_source == {"demo_0": "dataset", "demo_1": "dataset"}
    data = read_rrd(out)
    with DemoFile(path) as f:
        for name in ("demo_0", "demo_1"):
            stored = f.obs(name, "agentview_image")
            frames, buffers = series(data, f"/demos/{name}/frames/agentview_image", "Image:buffer")
            assert frames.tolist() == frame_indices(len(stored), 3).tolist()
            for t, buffer in zip(frames, buffers):
                np.testing.assert_array_equal(np.asarray(buffer[0], dtype=np.uint8).reshape(12, 16, 3), stored[t])
    assert "/demos/demo_1/frames/agentview_image" in blueprint_origins(out)


def test_rendering_that_cannot_happen_is_noted_on_auto_and_an_error_when_asked(tmp_path):
    path = tmp_path / "plain.hdf5"
    _write_file(path, images=False)
    records = hand_made(path, ["demo_0"])
    out = tmp_path / "plain.rrd"
    report = write_recording(out, path, records, render="auto")
    verify(out)
    assert report.frame_source == {"demo_0": "none"}
    assert report.notes and "no simulator states" in report.notes[0]
    assert "no simulator states" in static(read_rrd(out), "/demos/demo_0/summary", "TextDocument:text")[0]
    with pytest.raises(RenderUnavailable, match="no simulator states"):
        write_recording(tmp_path / "never.rrd", path, records, render=True)
    assert list(tmp_path.glob("*never*")) == []  # nothing half-written is left behind


def test_tabs_are_capped_but_every_demo_is_recorded(tmp_path):
    path = tmp_path / "plain.hdf5"
    _write_file(path, images=False)
    out = tmp_path / "capped.rrd"
    write_recording(out, path, hand_made(path, ["demo_0", "demo_1"]), render=False, max_tabs=1)
    verify(out)
    origins = blueprint_origins(out)
    assert "/demos/demo_0/score" in origins and "/demos/demo_1/score" not in origins and "/ranking" in origins
    data = read_rrd(out)
    assert "Tabs show the best 1 of 2 demos" in static(data, "/ranking", "TextDocument:text")[0]
    frames, _ = series(data, "/demos/demo_1/channels/robot0_eef_pos", "Scalars:scalars")
    assert frames.tolist() == list(range(14))


def test_bad_input_is_refused_before_anything_is_written(tmp_path):
    path = tmp_path / "plain.hdf5"
    _write_file(path, images=False)
    (record,) = hand_made(path, ["demo_0"])
    with pytest.raises(ValueError, match="one entry per segment"):
        DemoRecord("demo_0", record.starts, record.ends[:-1], record.critic, record.labels, 0.0)
    from worker.demofile import DemoFileError

    with pytest.raises(DemoFileError, match="unknown demo 'demo_9'"):
        write_recording(tmp_path / "x.rrd", path, [DemoRecord("demo_9", *_parts(record))])
    with pytest.raises(DemoFileError, match="obs keys object are not in the file"):
        write_recording(tmp_path / "x.rrd", path, [record], obs_keys=["object"])
    with pytest.raises(ValueError, match="render must be"):
        write_recording(tmp_path / "x.rrd", path, [record], render="yes")
    with pytest.raises(ValueError, match="max_tabs must be at least 1"):
        write_recording(tmp_path / "x.rrd", path, [record], max_tabs=0)
    assert list(tmp_path.glob("*.rrd*")) == []


def _parts(record: DemoRecord):
    return record.starts, record.ends, record.critic, record.labels, record.score


# --------------------------------------------------------------------------- the command


@pytest.fixture(scope="module")
def model_dir(lift_file, tmp_path_factory):
    from worker.l2d.pipeline import L2D

    with DemoFile(lift_file) as f:
        labels = labels_from_masks(f.masks)
    demos = load_demos(lift_file, filter_key="familiar_known", obs_keys=TINY.obs_keys, labels=labels)
    return L2D(TINY).fit(demos).save(tmp_path_factory.mktemp("model") / "l2d")


@pytest.mark.slow
def test_discern_record_writes_the_models_scores(lift_file, model_dir, tmp_path):
    from worker.methods import load_saved_model

    out = tmp_path / "cli.rrd"
    result = CliRunner().invoke(app, ["record", str(lift_file), "--model", str(model_dir), "--demo", "demo_1",
                                      "--demo", "demo_30", "--out", str(out), "--no-render"])
    assert result.exit_code == 0, result.output
    assert "wrote" in result.stderr
    verify(out)
    model = load_saved_model(model_dir)
    demos = load_demos(lift_file, demos=["demo_1", "demo_30"], obs_keys=model.config.obs_keys)
    expected = {r.name: r for r in records_from(model.timelines(demos), model.score(demos))}
    data = read_rrd(out)
    for name, record in expected.items():
        at, points = [], []
        for label in set(record.labels):
            frames, values = series(data, f"/demos/{name}/score/{label}", "Scalars:scalars")
            at += frames.tolist()
            points += [v[0] for v in values]
        assert sorted(points) == pytest.approx(sorted(record.critic.tolist()), abs=1e-6)
        assert static(data, f"/demos/{name}/summary", "rank") == [record.rank]
        assert static(data, f"/demos/{name}/summary", "label") == [record.label]


@pytest.mark.slow
@pytest.mark.parametrize("args, message", [
    (["--filter", "familiar_known", "--demo", "demo_1"], "give --filter or --demo, not both"),
    (["--demo", "demo_999"], "unknown demo 'demo_999'"),
    (["--filter", "nope"], "unknown filter key 'nope'"),
])
def test_discern_record_errors_are_one_line_and_exit_2(lift_file, model_dir, tmp_path, args, message):
    out = tmp_path / "x.rrd"
    result = CliRunner().invoke(app, ["record", str(lift_file), "--model", str(model_dir), "--out", str(out),
                                      "--no-render", *args])
    assert result.exit_code == 2 and message in result.stderr
    assert not out.exists()


# --------------------------------------------------------------------------- the web viewer


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _get(url: str) -> tuple[int, str, bytes]:
    with urllib.request.urlopen(url, timeout=60) as response:
        return response.status, response.headers.get("Content-Type", ""), response.read()


class _Viewer:
    """`rerun --serve-web` on free ports, stopped on exit."""

    def __enter__(self):
        self.port = _free_port()
        self.process = subprocess.Popen([RERUN, "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port",
                                         str(self.port), "--port", str(_free_port())],
                                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        deadline = time.monotonic() + 60
        while True:
            try:
                _get(f"http://127.0.0.1:{self.port}/")
                return self
            except OSError:
                assert self.process.poll() is None, "the web viewer exited"
                assert time.monotonic() < deadline, "the web viewer did not answer in 60 s"
                time.sleep(0.5)

    def __exit__(self, *exc):
        _stop(self.process)


def _stop(process: subprocess.Popen) -> None:
    """Stop a process started in a session of its own, and its children: the `rerun` script is a Python wrapper
    that runs the real binary as a child, which outlives the wrapper when only the wrapper is signalled."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(process.pid, sig)
        except ProcessLookupError:
            return
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            continue
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:  # the group outlives its leader until the children exit
            try:
                os.killpg(process.pid, 0)
            except ProcessLookupError:
                return
            time.sleep(0.1)


def _serve_directory(directory: Path):
    """A thread serving `directory` over HTTP with the CORS header a viewer on another port needs."""
    import functools
    import http.server
    import threading

    class Handler(http.server.SimpleHTTPRequestHandler):
        def end_headers(self):
            self.send_header("Access-Control-Allow-Origin", "*")
            super().end_headers()

        def log_message(self, *args):
            pass

    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Handler, directory=str(directory)))
    threading.Thread(target=server.serve_forever, daemon=True).start()
    return server


def test_the_sdk_serves_a_web_viewer_of_its_own_build():
    """`rerun --serve-web` serves index, JS and wasm; the wasm is the build the CLI and the SDK report."""
    version = subprocess.run([RERUN, "--version"], check=True, capture_output=True, text=True, timeout=60).stdout
    assert f"rerun-cli {rr.__version__} " in version
    commit = re.search(r"\b([0-9a-f]{7,40}), built", version).group(1)
    with _Viewer() as viewer:
        status, _, index = _get(f"http://127.0.0.1:{viewer.port}/")
        assert status == 200 and b"re_viewer_bg.wasm" in index
        status, _, script = _get(f"http://127.0.0.1:{viewer.port}/re_viewer.js")
        assert status == 200 and script
        status, kind, wasm = _get(f"http://127.0.0.1:{viewer.port}/re_viewer_bg.wasm")
        assert status == 200 and kind == "application/wasm"
        assert wasm[:4] == b"\0asm" and commit.encode() in wasm


CHROMIUM = shutil.which("chromium")


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (apt-get install chromium)")
def test_the_web_viewer_draws_the_score_plot_in_a_browser(tmp_path):
    """Headless chromium opens the SDK's web viewer on a recording fetched over HTTP, as the UI will, and the
    score plot's line and label points are drawn in their colours where the blueprint puts the plot."""
    from websockets.sync.client import connect

    from worker.recording import CRITIC_COLOR, LABEL_COLORS

    path = tmp_path / "long.hdf5"
    _write_file(path, images=False, lengths=(150,))
    (record,) = hand_made(path, ["demo_0"], seed=2)  # 13 segments
    write_recording(tmp_path / "demo.rrd", path, [record], render=False)
    width, height = 1400, 900
    files = _serve_directory(tmp_path)
    debug_port = _free_port()
    browser = subprocess.Popen(
        [CHROMIUM, "--headless=new", "--no-sandbox", f"--remote-debugging-port={debug_port}",
         "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
         f"--window-size={width},{height}", f"--user-data-dir={tmp_path / 'profile'}", "about:blank"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        with _Viewer() as viewer:
            deadline = time.monotonic() + 60
            while True:
                try:
                    pages = json.loads(_get(f"http://127.0.0.1:{debug_port}/json")[2])
                    break
                except OSError:
                    assert time.monotonic() < deadline, "chromium's debugging port did not answer"
                    time.sleep(0.5)
            page = next(p for p in pages if p["type"] == "page")
            with connect(page["webSocketDebuggerUrl"], max_size=None, open_timeout=30) as ws:
                ids = iter(range(1, 1_000_000))

                def call(method, **params):
                    my = next(ids)
                    ws.send(json.dumps({"id": my, "method": method, "params": params}))
                    while True:
                        message = json.loads(ws.recv(timeout=120))
                        if message.get("id") == my:
                            return message.get("result", {})

                call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1,
                     mobile=False)
                rrd_url = f"http://127.0.0.1:{files.server_address[1]}/demo.rrd"
                call("Page.navigate", url=f"http://127.0.0.1:{viewer.port}/?url={rrd_url}")
                deadline = time.monotonic() + 300  # a 43 MB wasm compiled on a busy CPU
                while True:
                    time.sleep(10)
                    shot = call("Page.captureScreenshot", format="png")
                    pixels = np.asarray(Image.open(io.BytesIO(base64.b64decode(shot["data"])))
                                        .convert("RGB")).astype(int)
                    # the score plot: top of the left column, below the viewer's top bar
                    plot = pixels[int(0.06 * height):int(0.40 * height), :int(0.58 * width)]

                    def count(color, plot=plot):
                        return int((np.abs(plot - np.array(color)).max(axis=-1) <= 12).sum())

                    line = count(CRITIC_COLOR)
                    points = sum(count(LABEL_COLORS[label]) for label in set(record.labels))
                    if line > 300 and points > 50:
                        break
                    assert time.monotonic() < deadline, f"no score plot drawn (line {line} px, points {points} px)"
    finally:
        _stop(browser)
        files.shutdown()


def test_a_recording_of_one_demo_of_a_ranking_names_its_rank_truly(lift_file, tmp_path):
    """One demo of a larger ranking: "rank 8", or "rank 8 of 20" when told the ranking's size; never "of 1"."""
    [record] = hand_made(lift_file, ["demo_3"])
    record = dataclasses.replace(record, rank=8)
    for total, expected in ((None, "### demo_3: rank 8\n"), (20, "### demo_3: rank 8 of 20\n")):
        out = tmp_path / f"one_{total}.rrd"
        write_recording(out, lift_file, [record], render=False, ranked_total=total)
        text = static(read_rrd(out), "/demos/demo_3/summary", "TextDocument:text")[0]
        assert text.startswith(expected) and "of 1" not in text, text
