"""`discern record`: score demos with a saved model and write the Rerun recording of their scores.

Same conventions as `discern fit` / `discern rank`: progress on stderr, errors one line on stderr with exit code 2.
Heavy modules (torch, rerun, robosuite) load only when the command runs, so `import server.cli` stays fast.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from worker.cli_progress import progress_on

err = Console(stderr=True)


def _fail(message: str) -> None:
    err.print(f"[bold red]error:[/] {message}", highlight=False)
    raise typer.Exit(2)


def record(
    data: Annotated[Path, typer.Argument(help="A robomimic-format HDF5 file.")],
    model_dir: Annotated[Path, typer.Option("--model", help="A model saved by `discern fit`.")],
    out: Annotated[Path, typer.Option(help="The .rrd file to write.")],
    filter_key: Annotated[str | None, typer.Option("--filter", help="Record the demos of this filter key.")] = None,
    demo: Annotated[list[str] | None, typer.Option(
        "--demo", help="Record this demo (repeat it); default: all demos, or those of --filter.")] = None,
    render: Annotated[bool | None, typer.Option(
        "--render/--no-render", help="Render frames from the stored states with robosuite when the file has no "
                                     "image obs (default: when it can; ~0.1 s a frame).")] = None,
    image_size: Annotated[int, typer.Option(min=8, help="Rendered frames' width and height in pixels.")] = 128,
    frame_stride: Annotated[int, typer.Option(min=1, help="Show every Nth frame (and the last).")] = 5,
    max_frames: Annotated[int | None, typer.Option(min=1, help="At most this many frames per demo.")] = None,
    camera: Annotated[str, typer.Option(help="The robosuite camera to render from.")] = "agentview",
    max_tabs: Annotated[int, typer.Option(min=1, help="Tabs for the best N demos (all demos' data is recorded).")] = 50,
    obs_key: Annotated[list[str] | None, typer.Option(
        "--obs-key", help="An obs/ key to plot as channels (repeat it); default: eef position and gripper.")] = None,
    device: Annotated[str, typer.Option(help="auto, cpu or cuda.")] = "auto",
) -> None:
    """Write a Rerun recording (.rrd) of how a saved model scores demos: segment scores, labels, channels, frames."""
    from worker.sim.env import default_mujoco_gl

    default_mujoco_gl()  # before robosuite loads: frames may be rendered from states
    from worker.demofile import DemoFileError
    from worker.l2d.data import load_demos
    from worker.methods import load_saved_model
    from worker.recording import RenderUnavailable, records_from, write_recording

    if filter_key is not None and demo:
        _fail("give --filter or --demo, not both")
    try:
        model = load_saved_model(model_dir, device=device)
        demos = load_demos(data, filter_key=filter_key, demos=demo or None, obs_keys=model.config.obs_keys)
        scored = model.rank(demos)  # one pass of the critic gives both
        records = records_from(scored.timelines, scored.scores)
        with progress_on(err, "recording") as progress:  # a bar on a terminal, plain lines in a log
            report = write_recording(
                out, data, records, render="auto" if render is None else render, image_size=image_size,
                frame_stride=frame_stride, max_frames=max_frames, camera=camera, obs_keys=obs_key, max_tabs=max_tabs,
                progress=progress)
    except (DemoFileError, FileNotFoundError, RenderUnavailable, ValueError) as e:
        _fail(str(e))
    for note in report.notes:
        err.print(note, highlight=False)
    frames = sum(report.frames.values())
    err.print(f"wrote {out}: {len(report.demos)} demos, {frames} frames, in {report.seconds:.1f} s", highlight=False)
