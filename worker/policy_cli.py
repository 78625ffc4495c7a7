"""`discern policy-check FILE`: does a selection make a better robot? Train BC-RNN on the demos of a filter key (or
all), roll it out in robosuite from the file's own env_args, and print the success rate with its 95% interval,
the mean rollout length, the final training loss and the time of each stage.

As `discern rank` is: every key is checked before anything trains (the filter key, the obs keys the policy reads,
whether the file can be simulated at all and for how many steps), any BCRNNConfig field can be set (`--set`,
`--epochs`, `--device`), progress goes to stderr (a live bar on a terminal, plain lines with an ETA elsewhere),
`--json` prints one object on stdout, and an error is one line on stderr with exit code 2.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer
from rich.console import Console

from worker.cli_progress import progress_on
from worker.demofile import DemoFile, DemoFileError
from worker.policy.check import MAX_VIDEOS, interval_text, run_policy_check, simulation_of, stage_text
from worker.policy.config import FIELDS, BCRNNConfig, check_field
from worker.rank_cli import _check_keys

err = Console(stderr=True)


def _fail(message: str) -> NoReturn:
    err.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)  # one line, however long
    raise typer.Exit(2)


def _set_value(name: str, raw: str) -> Any:
    """A --set VALUE as JSON where it parses, else as text; comma-separated text for obs_keys."""
    try:
        return json.loads(raw)
    except json.JSONDecodeError:
        pass
    if name == "obs_keys":
        return [part.strip() for part in raw.split(",") if part.strip()]
    return raw


def policy_config(*, seed: int, epochs: int | None, device: str | None, sets: list[str] | None) -> BCRNNConfig:
    """robomimic's BC-RNN config with each --set, then --seed, --epochs and --device; a value refused is one
    line naming the field, the rule and the option that gave it."""
    values: dict[str, Any] = {}
    sources: dict[str, str] = {}
    for item in sets or ():
        name, sep, raw = item.partition("=")
        name = name.strip()
        if not sep or not name:
            _fail(f"--set {item!r}: expected FIELD=VALUE, e.g. --set epochs=50")
        values[name], sources[name] = _set_value(name, raw.strip()), f"--set {item}"
    if "seed" not in values:  # --set seed=N seeds the training alone; --seed then seeds the episodes
        values["seed"], sources["seed"] = seed, "--seed"
    for name, value, option in (("epochs", epochs, "--epochs"), ("device", device, "--device")):
        if value is not None:
            values[name], sources[name] = value, option
    for name, value in values.items():
        if name not in FIELDS:
            _fail(f"{name}: not a field of BCRNNConfig (from {sources[name]}); the fields: {', '.join(FIELDS)}")
        try:
            values[name] = check_field(name, value)
            BCRNNConfig(**{name: values[name]})  # the field's own rules, alone, so a refusal names its option
        except (TypeError, ValueError) as e:
            _fail(f"{e} (from {sources[name]})")
    try:
        return BCRNNConfig(**values)
    except (TypeError, ValueError) as e:
        _fail(str(e))


def policy_check(
    data: Annotated[Path, typer.Argument(help="A robomimic-format HDF5 file with robosuite env_args.")],
    filter_key: Annotated[str | None, typer.Option(
        "--filter", help="Train on the demos of this filter key (default: every demo).")] = None,
    episodes: Annotated[int, typer.Option(min=1, max=10_000, help="Rollouts to judge the policy by.")] = 50,
    seed: Annotated[int, typer.Option(
        help="Seeds the episodes' initial states, and the training unless --set seed=N does.")] = 0,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")] = False,
    epochs: Annotated[int | None, typer.Option(
        min=1, help="Training epochs of 100 steps each (robomimic: 2000; a CPU wants far fewer).")] = None,
    device: Annotated[str | None, typer.Option(help="Training on auto, cpu or cuda (default auto).")] = None,
    sets: Annotated[list[str] | None, typer.Option(
        "--set", help="FIELD=VALUE for any BCRNNConfig field (repeat it), e.g. --set rnn_hidden_dim=100; VALUE is "
                      "read as JSON, else as text.")] = None,
    horizon: Annotated[int | None, typer.Option(
        min=1, help="Steps per episode (default: the file's env_kwargs horizon, else the generator task's).")] = None,
    workers: Annotated[int, typer.Option(min=0, help="Rollout processes (0: in this one).")] = 2,
    videos: Annotated[int, typer.Option(
        min=0, max=MAX_VIDEOS, help="Film this many of the first episodes (MP4s in --video-dir).")] = 0,
    video_dir: Annotated[Path | None, typer.Option(help="Where --videos writes rollout_<episode>.mp4.")] = None,
    video_size: Annotated[int, typer.Option(help="Video width and height in pixels.")] = 128,
) -> None:
    """Train a BC-RNN policy on a file's demos (or a filter key's) and report its success in simulation."""
    config = policy_config(seed=seed, epochs=epochs, device=device, sets=sets)
    if videos and video_dir is None:
        _fail("--videos needs --video-dir, the folder to write the videos to")
    if videos > episodes:
        _fail(f"--videos {videos}: more than the {episodes} episodes")
    if video_dir is not None and video_dir.exists() and not video_dir.is_dir():
        _fail(f"--video-dir {str(video_dir)!r} is a file; name a folder")
    try:
        _check_keys(data, {"--filter": filter_key}, config.obs_keys)
        with DemoFile(data) as f:
            simulation = simulation_of(f.env_args, config.obs_keys, horizon=horizon)
            names = f.mask(filter_key) if filter_key is not None else None
        count = len(names) if names is not None else "every"
        err.print(f"policy check: BC-RNN on {count} demos of {data.name}"
                  + (f" (filter key {filter_key})" if filter_key else "")
                  + f", {config.epochs} x {config.steps_per_epoch} steps; {episodes} episodes of up to "
                  f"{simulation.horizon} steps ({simulation.env_args['env_name']}, horizon from the "
                  f"{simulation.horizon_from}), seed {seed}", highlight=False, soft_wrap=True)
        with progress_on(err, "policy check") as progress:
            check = run_policy_check(data, names, config, simulation=simulation, episodes=episodes, seed=seed,
                                     workers=workers, videos=videos, video_size=video_size, work_dir=video_dir,
                                     progress=progress)
    except (DemoFileError, FileNotFoundError, ValueError) as e:
        _fail(str(e))
    if as_json:
        out = {"file": str(data), "filter_key": filter_key, "seed": seed, **check.to_json()}
        sys.stdout.write(json.dumps(out) + "\n")
        return
    typer.echo(f"success rate     {interval_text(check)}")
    typer.echo(f"mean length      {check.report.mean_length:.1f} steps (horizon {check.report.horizon})")
    typer.echo(f"final loss       {check.final_loss:.4f} (epoch {len(check.history)}; first {check.history[0]:.4f})")
    typer.echo(f"trained on       {len(check.demos)} demos")
    typer.echo(f"time             {stage_text(check.seconds)}")
    for video in check.videos:
        typer.echo(f"video            {video.path} (episode {video.episode}, "
                   f"{'succeeded' if video.success else 'failed'}, {video.length} steps)")
