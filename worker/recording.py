"""A Discern score recording: one Rerun `.rrd` file showing why each demo got its score.

A ranking job writes one for all its demos (and one per demo for the per-demo endpoint). Rerun's viewer shows,
on a `frame` timeline (the demo's time step), the critic score of each segment, the GMM label of each segment,
the demo's verdict, a few observation channels, and frames: the dataset's image observations where it has them,
otherwise images rendered from the stored simulator states with robosuite. A blueprint lays the views out.

Plain data in: demo names, numpy arrays and strings (`DemoRecord`), plus the dataset path for observations,
states and images. No SQL, no HTTP; the service stores the file and serves it.

Entity layout, under ``demos/<demo>/``:

- ``summary``: static markdown verdict (TextDocument) and the same numbers as AnyValues (rank, score,
  fraction_good, label, length, segments).
- ``score/critic``: the critic score as a step series (see `step_series`).
- ``score/<label>``: a point at each segment's centre frame, at its critic score, one series per GMM label
  (good green, okay amber, bad red), so the step plot reads as coloured by label.
- ``segments``: a TextLog line per segment (frames, critic score, label) at its centre frame.
- ``channels/<obs key>``: the observation per frame, one series per component.
- ``frames/<image key or camera>``: JPEG frames every `frame_stride` frames (and the last frame).

Recordings of several demos add ``ranking`` (static markdown table) and ``ranking/score`` (bar chart of the score
that ranks, by rank).
"""

from __future__ import annotations

import math
import os
import secrets
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from worker.demofile import DemoFile, DemoFileError
from worker.sim.render import DEFAULT_CAMERA, RenderUnavailable, StateRenderer, image_obs_keys, open_state_renderer

__all__ = [
    "DEFAULT_CAMERA",
    "DEFAULT_CHANNELS",
    "DemoRecord",
    "RecordingReport",
    "RenderUnavailable",
    "frame_indices",
    "records_from",
    "step_series",
    "write_recording",
]

APPLICATION_ID = "discern"
TIMELINE = "frame"
DEFAULT_CHANNELS = ("robot0_eef_pos", "robot0_gripper_qpos")
LABEL_COLORS = {"good": (46, 160, 67), "okay": (230, 160, 30), "bad": (215, 50, 40)}
CRITIC_COLOR = (120, 170, 230)
# One colour per component of a channel (x, y, z; a gripper's two fingers): Rerun gives every series under one
# entity the same colour otherwise. Okabe-Ito's colour-blind-safe palette, without its black.
COMPONENT_COLORS = ((0, 114, 178), (230, 159, 0), (0, 158, 115), (204, 121, 167), (86, 180, 233), (213, 94, 0),
                    (240, 228, 66))

ProgressFn = Callable[[float, str], None]  # (fraction done 0..1, message), as in worker.l2d


@dataclass(frozen=True)
class DemoRecord:
    """One demo's scores as the recording shows them: segment timeline plus the demo's verdict."""

    name: str
    starts: np.ndarray  # segment start frames
    ends: np.ndarray  # segment end frames (exclusive)
    critic: np.ndarray  # critic score per segment
    labels: Sequence[str]  # GMM label per segment ("" when unknown)
    score: float
    fraction_good: float | None = None
    label: str | None = None  # predicted label of the whole demo
    rank: int | None = None  # 1 is best

    def __post_init__(self) -> None:
        n = len(self.starts)
        if not (len(self.ends) == len(self.critic) == len(self.labels) == n):
            raise ValueError(
                f"{self.name}: starts, ends, critic and labels must have one entry per segment; got "
                f"{n}, {len(self.ends)}, {len(self.critic)}, {len(self.labels)}"
            )
        if n == 0:
            raise ValueError(f"{self.name}: no segments to show")


@dataclass
class RecordingReport:
    """What a write produced, for a job's log and its tests."""

    path: Path
    demos: list[str]
    frames: dict[str, int]  # images logged per demo
    frame_source: dict[str, str]  # per demo: "dataset", "rendered" or "none"
    notes: list[str] = field(default_factory=list)  # why frames are missing, when they are
    seconds: float = 0.0


def records_from(timelines: Sequence[Any], scores: Sequence[Any]) -> list[DemoRecord]:
    """DemoRecords from L2D's SegmentScores and DemoScores (any objects with those fields), ranked.

    Ranks follow `Ranking.from_scores`: score, then tiebreak, then the given order.
    """
    from worker.l2d.data import Ranking

    by_name = {s.demo: s for s in scores}
    missing = [line.demo for line in timelines if line.demo not in by_name]
    if missing:
        raise ValueError(f"no score for demos {', '.join(missing)}")
    ordered = Ranking.from_scores("recording", [by_name[line.demo] for line in timelines]).scores
    rank = {s.demo: i for i, s in enumerate(ordered, 1)}
    out = []
    for line in timelines:
        s = by_name[line.demo]
        out.append(DemoRecord(line.demo, np.asarray(line.starts), np.asarray(line.ends), np.asarray(line.critic),
                              list(line.labels), float(s.score), s.fraction_good, s.label, rank[line.demo]))
    return out


# --------------------------------------------------------------------------- what is logged


def step_series(starts: np.ndarray, ends: np.ndarray, critic: np.ndarray,
                length: int) -> tuple[np.ndarray, np.ndarray]:
    """Frames where the score changes and its value from there on, for a step-after series over [0, length).

    L2D's scoring segments overlap (48 frames every ~12), so "the segment covering frame t" is not one segment.
    Each frame takes the score of the segment whose centre is nearest (the earlier one on a tie); the series
    holds that value until the next change and ends with a point at the last frame, so the plot covers the
    whole demo and every step is one segment.
    """
    starts, ends, critic = (np.asarray(a) for a in (starts, ends, critic))
    centres = (starts + ends - 1) / 2.0
    order = np.argsort(centres, kind="stable")
    centres, values = centres[order], critic[order].astype(np.float64)
    midpoints = (centres[:-1] + centres[1:]) / 2.0
    frames = np.arange(max(length, 1))
    owner = np.searchsorted(midpoints, frames, side="left")  # midpoints below t: segments t is past
    change = np.flatnonzero(np.diff(owner, prepend=-1))
    at = frames[change]
    vals = values[owner[change]]
    if at[-1] != frames[-1]:
        at, vals = np.append(at, frames[-1]), np.append(vals, vals[-1])
    return at.astype(np.int64), vals


def frame_indices(length: int, stride: int, max_frames: int | None = None) -> np.ndarray:
    """Frames to show images at: every `stride`-th frame plus the last, at most `max_frames` evenly spread."""
    if stride < 1:
        raise ValueError(f"frame stride must be at least 1, got {stride}")
    if length <= 0:
        return np.zeros(0, dtype=np.int64)
    idx = np.arange(0, length, stride)
    if idx[-1] != length - 1:
        idx = np.append(idx, length - 1)
    if max_frames is not None and len(idx) > max_frames:
        idx = np.unique(np.round(np.linspace(0, length - 1, max(max_frames, 1))).astype(np.int64))
    return idx.astype(np.int64)


def _component_names(key: str, width: int) -> list[str]:
    if width == 3:
        return ["x", "y", "z"]
    if width == 4 and "quat" in key:
        return ["x", "y", "z", "w"]  # robosuite stores quaternions x, y, z, w
    return [f"[{i}]" for i in range(width)]  # the view is titled with the key


def _entity(*parts: str) -> str:
    return "/" + "/".join(rr.escape_entity_path_part(p) for p in parts)


def _fmt(value: float | None, digits: int = 3) -> str:
    return "–" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{value:.{digits}f}"


def _rank_text(record: DemoRecord, total: int | None) -> str:
    """"rank 8 of 120" where the ranking's size is known, "rank 8" where the recording holds only some of it."""
    if record.rank is None:
        return "not ranked"
    return f"rank {record.rank} of {total}" if total is not None else f"rank {record.rank}"


def _summary_markdown(record: DemoRecord, total: int | None, length: int, frames_note: str) -> str:
    rank = _rank_text(record, total)
    lengths = record.ends - record.starts
    return "\n".join([
        f"### {record.name}: {rank}",
        "",
        f"- predicted label: **{record.label or 'unknown'}**",
        f"- fraction of segments labelled good: **{_fmt(record.fraction_good, 2)}**",
        f"- score: {_fmt(record.score, 4)}",
        f"- {length} frames, {len(record.starts)} segments of up to {int(lengths.max())} frames",
        f"- frames: {frames_note}",
        "",
        ("The score plot's value at a frame is the critic score of the segment centred nearest it; the dots mark "
         "segment centres, coloured by the segment's GMM label."),
    ])


def _ranking_markdown(records: Sequence[DemoRecord], tabs: int) -> str:
    rows = []
    if tabs < len(records):
        note = (f"Tabs show the best {tabs} of {len(records)} demos; every demo's data is in the recording "
                "(streams panel), and each demo has a recording of its own.")
        rows += [note, ""]
    rows += ["| rank | demo | score | label | share of good segments |", "| ---: | --- | ---: | --- | ---: |"]
    for r in records:
        rows.append(f"| {r.rank if r.rank is not None else ''} | {r.name} | {_fmt(r.score, 4)} | {r.label or ''} | "
                    f"{_fmt(r.fraction_good, 2)} |")
    return "\n".join(rows)


def _log_scores(rec: rr.RecordingStream, record: DemoRecord, length: int) -> None:
    base = ("demos", record.name)
    at, values = step_series(record.starts, record.ends, record.critic, length)
    critic_path = _entity(*base, "score", "critic")
    rec.log(critic_path, rr.SeriesLines(names="critic score", colors=[CRITIC_COLOR], widths=2.0,
                                        interpolation_mode="StepAfter"), static=True)
    rec.send_columns(critic_path, indexes=[rr.TimeColumn(TIMELINE, sequence=at)],
                     columns=rr.Scalars.columns(scalars=values))
    centres = np.round((record.starts + record.ends - 1) / 2.0).astype(np.int64)
    labels = np.asarray([str(label) for label in record.labels])
    present = set(labels) - {""}
    for label in [x for x in LABEL_COLORS if x in present] + sorted(present - set(LABEL_COLORS)):
        chosen = labels == label
        path = _entity(*base, "score", label)
        rec.log(path, rr.SeriesPoints(names=f"segment labelled {label}", colors=[LABEL_COLORS.get(label, (150,) * 3)],
                                      marker_sizes=4.0), static=True)
        rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, sequence=centres[chosen])],
                         columns=rr.Scalars.columns(scalars=np.asarray(record.critic, dtype=np.float64)[chosen]))
    text = [f"segment [{s}, {e}): critic {c:.3f}, label {label or 'unknown'}"
            for s, e, c, label in zip(record.starts, record.ends, record.critic, labels)]
    # The segment's label as its level, so the viewer can filter by it; not ERROR / WARN, which would colour a
    # segment the GMM calls bad like a fault of the recording and drown real errors.
    level = [label.upper() if label else "UNLABELLED" for label in labels]
    rec.send_columns(_entity(*base, "segments"), indexes=[rr.TimeColumn(TIMELINE, sequence=centres)],
                     columns=rr.TextLog.columns(text=text, level=level))


def _log_channels(rec: rr.RecordingStream, name: str, channels: Mapping[str, np.ndarray]) -> None:
    for key, array in channels.items():
        values = np.asarray(array, dtype=np.float64).reshape(len(array), -1)
        path = _entity("demos", name, "channels", key)
        width = values.shape[1]
        rec.log(path, rr.SeriesLines(names=_component_names(key, width),
                                     colors=[COMPONENT_COLORS[i % len(COMPONENT_COLORS)] for i in range(width)]),
                static=True)
        rec.send_columns(path, indexes=[rr.TimeColumn(TIMELINE, sequence=np.arange(len(values)))],
                         columns=rr.Scalars.columns(scalars=values))


def _log_image(rec: rr.RecordingStream, path: str, frame: int, image: np.ndarray, jpeg_quality: int | None) -> None:
    rec.set_time(TIMELINE, sequence=int(frame))
    archetype = rr.Image(image)
    rec.log(path, archetype.compress(jpeg_quality=jpeg_quality) if jpeg_quality is not None else archetype)


# --------------------------------------------------------------------------- blueprint


def _demo_layout(name: str, channel_keys: Sequence[str], frame_entities: Sequence[str]) -> rrb.Container:
    base = _entity("demos", name)
    plots = [rrb.TimeSeriesView(origin=f"{base}/score", name=f"{name}: critic score per segment",
                                plot_legend=rrb.PlotLegend(corner="LeftTop"))]
    plots += [rrb.TimeSeriesView(origin=_entity("demos", name, "channels", key), name=key,
                                 plot_legend=rrb.PlotLegend(corner="LeftTop")) for key in channel_keys]
    side: list[rrb.View] = [rrb.Spatial2DView(origin=path, name=path.rsplit("/", 1)[-1]) for path in frame_entities]
    side.append(rrb.TextDocumentView(origin=f"{base}/summary", name="verdict"))
    if not frame_entities:
        side.append(rrb.TextLogView(origin=f"{base}/segments", name="segments"))
    return rrb.Horizontal(rrb.Vertical(*plots, row_shares=[2] + [1] * len(channel_keys)), rrb.Vertical(*side),
                          column_shares=[3, 2], name=name)


def _blueprint(records: Sequence[DemoRecord], channel_keys: Sequence[str],
               frame_entities: Mapping[str, Sequence[str]], tabs: int) -> rrb.Blueprint:
    """One demo: its layout alone. Several: a ranking tab, then a tab per demo for the first `tabs` demos
    (a blueprint costs ~20 KB per tab, and hundreds of tabs are no way to browse)."""
    layouts = [_demo_layout(r.name, channel_keys, frame_entities[r.name]) for r in records[:tabs]]
    if len(records) == 1:
        root: rrb.Container = layouts[0]
    else:
        overview = rrb.Horizontal(
            rrb.TextDocumentView(origin="/ranking", contents="/ranking", name="ranking"),
            rrb.BarChartView(origin="/ranking/score", name="score by rank"),
            name="ranking",
        )
        root = rrb.Tabs(overview, *layouts, active_tab=0)
    return rrb.Blueprint(root, rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(state="expanded", timeline=TIMELINE))


# --------------------------------------------------------------------------- the write


def write_recording(
    path_out: str | os.PathLike[str],
    dataset_path: str | os.PathLike[str],
    demos: Sequence[DemoRecord],
    *,
    render: bool | Literal["auto"] = "auto",
    image_size: int = 128,
    frame_stride: int = 5,
    max_frames: int | None = None,
    camera: str = DEFAULT_CAMERA,
    obs_keys: Sequence[str] | None = None,
    image_keys: Sequence[str] | None = None,
    jpeg_quality: int | None = 90,
    max_tabs: int | None = 50,
    recording_id: str | None = None,
    name: str | None = None,
    progress: ProgressFn | None = None,
    ranked_total: int | None = None,
) -> RecordingReport:
    """Write a Rerun recording of `demos` (best rank first in the blueprint) from `dataset_path` to `path_out`.

    Frames: the dataset's image obs (`image_keys`, default every `*_image` key; `()` for none) every
    `frame_stride` frames, at most `max_frames` per demo. Where it has none, `render` decides: True renders
    `camera` from the stored states at `image_size` pixels and raises RenderUnavailable when it cannot; "auto"
    does the same but notes why and goes on without frames; False never renders (rendering costs ~0.1 s a
    frame on one core). Channels: `obs_keys` (default: those of DEFAULT_CHANNELS the file has). One demo gives
    that demo's layout alone, for the per-demo endpoint; several get a ranking tab and a tab each for the best
    `max_tabs`. `ranked_total`: how many demos the whole ranking holds, for "rank r of N" (default: the demos
    given, where they are ranks 1 to n). The file is written next to `path_out` and moved into place only when
    complete.
    """
    started = time.perf_counter()
    if not demos:
        raise ValueError("no demos to record")
    if render not in (True, False, "auto"):
        raise ValueError(f"render must be True, False or 'auto', got {render!r}")
    if image_size < 8:
        raise ValueError(f"image size must be at least 8 pixels, got {image_size}")
    names = [d.name for d in demos]
    if len(set(names)) != len(names):
        raise ValueError("a demo is named more than once")
    if max_tabs is not None and max_tabs < 1:
        raise ValueError(f"max_tabs must be at least 1, got {max_tabs}")
    tabs = len(demos) if max_tabs is None else min(max_tabs, len(demos))
    path_out = Path(path_out)
    ordered = sorted(demos, key=lambda d: (d.rank is None, d.rank if d.rank is not None else 0))
    report = RecordingReport(path_out, [d.name for d in ordered], {}, {})
    # How many demos the ranking holds: as given, or where the recording holds ranks 1..n, n; else unknown (a
    # recording of one demo of a larger ranking must not say "rank 8 of 1").
    ranks = [d.rank for d in ordered]
    total = ranked_total if ranked_total is not None else (
        len(ordered) if ranks == list(range(1, len(ordered) + 1)) else None)

    with DemoFile(dataset_path) as f:
        for d in ordered:
            f.length(d.name)  # unknown demo -> DemoFileError naming it
        available = f.obs_keys()
        if obs_keys is None:
            channel_keys = [k for k in DEFAULT_CHANNELS if k in available]
        else:
            missing = [k for k in obs_keys if k not in available]
            if missing:
                raise DemoFileError(f"obs keys {', '.join(missing)} are not in the file; it has: "
                                    f"{', '.join(sorted(available))}")
            channel_keys = list(obs_keys)
        if image_keys is None:
            images = image_obs_keys(f)
        else:
            missing = [k for k in image_keys if k not in available]
            if missing:
                raise DemoFileError(f"image keys {', '.join(missing)} are not in the file")
            images = list(image_keys)

        renderer: StateRenderer | None = None
        if not images and render is not False:
            try:
                renderer = open_state_renderer(f, camera, image_size)
            except RenderUnavailable as exc:
                if render is True:
                    raise
                report.notes.append(f"frames not rendered: {exc}")
        if images:
            frames_note = f"the dataset's {', '.join(images)}, every {frame_stride} frame(s)"
            frame_entities = {d.name: [_entity("demos", d.name, "frames", k) for k in images] for d in ordered}
        elif renderer is not None:
            frames_note = (f"rendered from the stored states with robosuite ({camera}, {image_size} px), "
                           f"every {frame_stride} frame(s)")
            frame_entities = {d.name: [_entity("demos", d.name, "frames", camera)] for d in ordered}
        else:
            frames_note = "none (" + ("rendering off" if render is False else report.notes[-1]) + ")"
            frame_entities = {d.name: [] for d in ordered}

        tmp = path_out.parent / f".{path_out.name}.{secrets.token_hex(6)}.tmp"
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id, send_properties=True)
        try:
            rec.set_log_time_enabled(False)  # every row is placed on the frame timeline (or static)
            rec.set_log_tick_enabled(False)
            rec.save(tmp, default_blueprint=_blueprint(ordered, channel_keys, frame_entities, tabs))
            rec.send_recording_name(name or f"Discern: {Path(dataset_path).name}, {len(ordered)} demo(s)")
            if len(ordered) > 1:
                rec.log("/ranking", rr.TextDocument(_ranking_markdown(ordered, tabs), media_type="text/markdown"),
                        static=True)
                # the score that ranks, by rank (the share of good segments is in each demo's summary)
                rec.log("/ranking/score",
                        rr.BarChart(np.asarray([d.score for d in ordered], dtype=np.float64), color=CRITIC_COLOR,
                                    abscissa=np.arange(1, len(ordered) + 1, dtype=np.float64)), static=True)
            for i, d in enumerate(ordered):
                length = f.length(d.name)
                base = ("demos", d.name)
                rec.log(_entity(*base, "summary"),
                        rr.TextDocument(_summary_markdown(d, total, length, frames_note),
                                        media_type="text/markdown"),
                        rr.AnyValues(rank=d.rank, score=float(d.score), fraction_good=d.fraction_good,
                                     label=d.label, length=length, segments=len(d.starts)),
                        static=True)
                _log_scores(rec, d, length)
                _log_channels(rec, d.name, f.obs_dict(d.name, channel_keys))
                at = frame_indices(length, frame_stride, max_frames)
                count = 0
                if images:
                    for key in images:
                        array = f.obs(d.name, key)
                        for t in at:
                            _log_image(rec, _entity(*base, "frames", key), t, array[t], jpeg_quality)
                        count += len(at)
                    report.frame_source[d.name] = "dataset"
                elif renderer is not None:
                    states = f.states(d.name)
                    if states is None:
                        raise DemoFileError(f"{d.name}: no states stored, so its frames cannot be rendered")
                    for t, image in renderer.frames(states, f.model_file(d.name), at):
                        _log_image(rec, _entity(*base, "frames", camera), t, image, jpeg_quality)
                        count += 1
                    report.frame_source[d.name] = "rendered"
                else:
                    report.frame_source[d.name] = "none"
                report.frames[d.name] = count
                if progress:
                    progress((i + 1) / len(ordered), f"recorded {d.name} ({count} frames)")
            rec.flush()
            rec.disconnect()
            os.replace(tmp, path_out)
        except BaseException:
            rec.disconnect()
            tmp.unlink(missing_ok=True)
            raise
        finally:
            if renderer is not None:
                renderer.close()
    report.seconds = time.perf_counter() - started
    return report
