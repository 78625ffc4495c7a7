"""`discern fit` and `discern rank`: train a method on a file's labeled demos and rank demos with it.

A stable contract that other tools call exactly like this; `--json` prints one JSON object on stdout and all
progress goes to stderr. Errors are one line on stderr and exit code 2.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from worker.demofile import DemoFile, DemoFileError
from worker.l2d.config import ConfigError, L2DConfig, check_field
from worker.l2d.data import Demo, Ranking, labels_from_masks, load_demos
from worker.methods import LABEL_FREE, METHODS, SAVABLE, load_saved_model, make_method, obs_keys_of

err = Console(stderr=True)


def _fail(message: str) -> None:
    err.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)  # one line, however long
    raise typer.Exit(2)


ObsKeys = Annotated[list[str] | None, typer.Option(
    "--obs-key", help="An obs/ key to learn from (repeat it); default: eef pos and quat, gripper, object.")]


EnsembleSize = Annotated[int | None, typer.Option(
    min=1, help="Models trained from different seeds, their scores averaged (default 3; 1 is fastest).")]


# The option that sets each config field the commands set.
OPTIONS = {"seed": "--seed", "device": "--device", "obs_keys": "--obs-key", "ensemble_size": "--ensemble-size",
           "critic_steps": "--steps", "contrastive_steps": "--steps"}


def _config_failure(e: ConfigError) -> None:
    """A value the config refuses, as one line naming the option that set it."""
    option = OPTIONS.get(e.field)
    _fail(f"{e} (from {option})" if option else str(e))


def _config(steps: int | None, seed: int, device: str, obs_keys: list[str] | None = None,
            ensemble_size: int | None = None, method: str = "l2d") -> L2DConfig:
    """The config the options ask for, built once: the config checks itself (ConfigError)."""
    values: dict = {"seed": seed, "device": device}
    if ensemble_size is not None:
        if method != "l2d" and ensemble_size > 1:
            err.print(f"--ensemble-size applies to l2d only: {method} trains one model")
        values["ensemble_size"] = ensemble_size
    if obs_keys:
        values["obs_keys"] = tuple(obs_keys)
        tremor_key = L2DConfig.tremor_key  # the default: the CLI has no flag for it
        if tremor_key not in obs_keys:  # the config refuses tremor pairs on it: say so, and train without
            err.print(f"no synthetic tremor pairs: {tremor_key} is not among the obs keys")
            values["tremor_pairs"] = 0.0
    if steps is not None:
        check_field("critic_steps", steps)  # before its half: a refusal then names the steps asked for
        values.update(critic_steps=steps, contrastive_steps=max(1, steps // 2))
    return L2DConfig(**values)


def _labeled(path: Path, filter_key: str, obs_keys: tuple[str, ...]) -> list[Demo]:
    """The demos of `filter_key` that carry a quality label in the file's masks."""
    with DemoFile(path) as f:
        labels = labels_from_masks(f.masks)
    demos = load_demos(path, filter_key=filter_key, obs_keys=obs_keys, labels=labels)
    labeled = [d for d in demos if d.label is not None]
    if len(labeled) < len(demos):
        err.print(f"{len(demos) - len(labeled)} demos of {filter_key!r} have no quality label; training without them")
    return labeled


def _train(method, demos: list[Demo]) -> None:
    columns = (TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.fields[message]}"),
               TimeElapsedColumn(), TimeRemainingColumn())
    with Progress(*columns, console=err, transient=False) as progress:
        bar = progress.add_task(f"training {method.name}", total=1.0, message="")
        method.fit(demos, progress=lambda fraction, message: progress.update(bar, completed=fraction,
                                                                              message=message))


def _emit(ranking: Ranking, as_json: bool) -> None:
    if as_json:
        sys.stdout.write(json.dumps(ranking.to_json()) + "\n")
        return
    for i, s in enumerate(ranking.scores, 1):
        chosen = "*" if s.demo in ranking.selected else " "
        extra = f"  fraction good {s.fraction_good:.2f}" if s.fraction_good is not None else ""
        typer.echo(f"{chosen} {i:4d}  {s.demo:12s} score {s.score:.4f}{extra}  {s.label or ''}")


def fit(
    data: Annotated[Path, typer.Argument(help="A robomimic-format HDF5 file with quality filter keys.")],
    filter_key: Annotated[str, typer.Option("--filter", help="Train on the labeled demos of this filter key.")],
    out: Annotated[Path, typer.Option(help="Directory to save the trained model in.")],
    method: Annotated[str, typer.Option(help=f"One of: {', '.join(SAVABLE)}.")] = "l2d",
    steps: Annotated[int | None, typer.Option(min=1, help="Critic steps (the contrastive stage gets half).")] = None,
    seed: Annotated[int, typer.Option(help="Seed: the same seed gives the same model.")] = 0,
    device: Annotated[str, typer.Option(help="auto, cpu or cuda.")] = "auto",
    obs_key: ObsKeys = None,
    ensemble_size: EnsembleSize = None,
) -> None:
    """Train a quality model on the labeled demos of a filter key and save it."""
    from worker.l2d.pipeline import NotEnoughLabels  # torch: imported only when a command runs

    if method not in SAVABLE:
        how = "" if method in LABEL_FREE else " --train-filter KEY"
        _fail(f"method {method!r} keeps no trained model; use one of {', '.join(SAVABLE)}, or rank in one go "
              f"with `discern rank DATA{how} --filter KEY2 --method {method}`")
    try:
        model = make_method(method, _config(steps, seed, device, obs_key, ensemble_size, method))
        _train(model, _labeled(data, filter_key, model.config.obs_keys))
    except ConfigError as e:
        _config_failure(e)
    except (DemoFileError, NotEnoughLabels, ValueError) as e:
        _fail(str(e))
    model.save(out)
    err.print(f"saved {method} model to {out}")


def rank(
    data: Annotated[Path, typer.Argument(help="A robomimic-format HDF5 file.")],
    filter_key: Annotated[str | None, typer.Option(
        "--filter", help="Rank the demos of this filter key (default: every demo).")] = None,
    model_dir: Annotated[Path | None, typer.Option("--model", help="A model saved by `discern fit`.")] = None,
    train_filter: Annotated[str | None, typer.Option(help="Fit on this filter key's labeled demos first.")] = None,
    top_k: Annotated[int, typer.Option(min=1, help="How many demos to select.")] = 50,
    method: Annotated[str, typer.Option(help=f"With --train-filter: {', '.join(METHODS)}. Label-free, so with "
                                             f"neither --train-filter nor --model: {', '.join(LABEL_FREE)}.")] = "l2d",
    steps: Annotated[int | None, typer.Option(min=1, help="Critic steps (the contrastive stage gets half).")] = None,
    seed: Annotated[int, typer.Option(help="Seed of training (and of naive's draw).")] = 0,
    device: Annotated[str, typer.Option(help="auto, cpu or cuda.")] = "auto",
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")] = False,
    obs_key: ObsKeys = None,
    ensemble_size: EnsembleSize = None,
) -> None:
    """Rank the demos of a filter key (or all), best first, and select the top K."""
    from worker.baselines.smoothness import file_control_rate  # scipy, like torch: only when a command runs
    from worker.l2d.pipeline import NotEnoughLabels

    if method not in METHODS:
        _fail(f"unknown method {method!r}; choose one of: {', '.join(METHODS)}")
    label_free = method in LABEL_FREE
    if label_free and model_dir is not None:
        _fail(f"--model: {method} needs no labels and keeps no model; drop --model, or drop --method {method} to "
              "rank with the saved model")
    if not label_free and (model_dir is None) == (train_filter is None):
        _fail(f"give either --model MODEL_DIR or --train-filter KEY (or a label-free --method: "
              f"{', '.join(LABEL_FREE)})")
    try:
        if model_dir is not None:
            model = load_saved_model(model_dir, device=device)
        elif label_free:
            if obs_key:
                err.print(f"--obs-key applies to the learned methods; {method} reads what it needs by itself")
            with DemoFile(data) as f:
                model = make_method(method, L2DConfig(seed=seed), control_rate_hz=file_control_rate(f.env_args))
            if train_filter is not None:  # nothing to learn, but the labeled demos are checked as ever
                _train(model, _labeled(data, train_filter, obs_keys_of(model)))
        else:
            config = _config(steps, seed, device, obs_key, ensemble_size, method)
            model = make_method(method, config)
            _train(model, _labeled(data, train_filter, config.obs_keys))
        true_labels = {}
        if method == "oracle":  # the oracle alone may look at the true labels of the ranked demos
            with DemoFile(data) as f:
                true_labels = labels_from_masks(f.masks)
        demos = load_demos(data, filter_key=filter_key, obs_keys=obs_keys_of(model), labels=true_labels)
        ranking = Ranking.from_scores(model.name, model.score(demos), top_k=top_k)
    except ConfigError as e:
        _config_failure(e)
    except (DemoFileError, NotEnoughLabels, FileNotFoundError, ValueError) as e:
        _fail(str(e))
    _emit(ranking, as_json)
