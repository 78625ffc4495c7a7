"""`discern fit` and `discern rank`: train a method on a file's labeled demos and rank demos with it.

A stable contract that other tools call exactly like this; `--json` prints one JSON object on stdout and all
progress goes to stderr (a live bar on a terminal, plain lines with an ETA in a pipe or a log). Errors are one
line on stderr and exit code 2. Scripts get what a long run needs: every filter key and obs key is checked
against the file before any training, any L2DConfig field can be set (`--config`, `--set`), and
`rank --out FILE` writes the selected demos as an export does, with their provenance.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import json
import os
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer
from rich.console import Console

from worker.cli_progress import progress_on
from worker.demofile import SELECTED_KEY, DemoFile, DemoFileError, Verdict, validate, write_export
from worker.l2d.config import ConfigError, L2DConfig, check_field
from worker.l2d.data import Demo, NotEnoughLabels, Ranking, check_labels, labels_from_masks, load_demos
from worker.methods import LABEL_FREE, METHODS, SAVABLE, load_saved_model, make_method, obs_keys_of

err = Console(stderr=True)


def _fail(message: str) -> NoReturn:
    err.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)  # one line, however long
    raise typer.Exit(2)


ObsKeys = Annotated[list[str] | None, typer.Option(
    "--obs-key", help="An obs/ key to learn from (repeat it); default: eef pos and quat, gripper, object.")]
EnsembleSize = Annotated[int | None, typer.Option(
    min=1, help="Models trained from different seeds, their scores averaged (default 3; 1 is fastest).")]
Steps = Annotated[int | None, typer.Option(min=1, help="Critic steps (the contrastive stage gets half).")]
Device = Annotated[str | None, typer.Option(help="auto, cpu or cuda (default auto).")]
ConfigText = Annotated[str | None, typer.Option(
    "--config", help="L2DConfig fields as a JSON object, or a file holding one, e.g. '{\"critic_steps\": 200}'; "
                     "--set and the options above override its fields.")]
Sets = Annotated[list[str] | None, typer.Option(
    "--set", help="FIELD=VALUE for any L2DConfig field (repeat it), e.g. --set critic_steps=200; VALUE is read "
                  "as JSON (a number, true, [\"a\", \"b\"]), else as text; a list of keys may be a,b.")]

_FIELDS = tuple(f.name for f in dataclasses.fields(L2DConfig))
_MAX_CONFIG_BYTES = 1024**2


def _read_config(text: str) -> dict[str, Any]:
    """--config: a JSON object given inline, or the path of a file holding one."""
    if text.lstrip().startswith("{"):
        raw, where = text, "--config"
    else:
        path = Path(text)
        if not path.is_file():
            _fail(f"--config {text!r}: neither a JSON object nor a file")
        if path.stat().st_size > _MAX_CONFIG_BYTES:
            _fail(f"--config {text!r}: larger than {_MAX_CONFIG_BYTES // 1024**2} MB; an L2DConfig is a few KB")
        try:
            raw = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as e:
            _fail(f"--config {text!r}: cannot read it: {e}")
        where = f"--config {text}"
    try:
        parsed = json.loads(raw)
    except json.JSONDecodeError as e:
        _fail(f"{where}: not valid JSON: {e}")
    if not isinstance(parsed, dict):
        _fail(f"{where}: expected a JSON object of L2DConfig fields, got {type(parsed).__name__}")
    return parsed


def _set_value(name: str, raw: str) -> Any:
    """A --set VALUE as JSON where it parses (numbers, booleans, lists), else as text; comma-separated text for
    a field that holds a list of keys (obs_keys)."""
    try:
        return json.loads(raw)
    except json.JSONDecodeError:
        pass
    field = next((f for f in dataclasses.fields(L2DConfig) if f.name == name), None)
    default = field.default if field is not None else None
    if isinstance(default, tuple) and all(isinstance(v, str) for v in default):
        return [part.strip() for part in raw.split(",") if part.strip()]
    return raw


def _config(*, steps: int | None, seed: int | None, device: str | None, obs_keys: list[str] | None = None,
            ensemble_size: int | None = None, method: str = "l2d", config_text: str | None = None,
            sets: list[str] | None = None) -> L2DConfig:
    """The config the options ask for, built once and checked by L2DConfig itself: --config first, then each
    --set, then the options that set a field (--seed, --steps ...), a later one overriding an earlier. A field
    it refuses is one line naming the field and where its value came from."""
    values: dict[str, Any] = {}
    sources: dict[str, str] = {}

    def given(name: str, value: Any, source: str) -> None:
        values[name], sources[name] = value, source

    if config_text is not None:
        for name, value in _read_config(config_text).items():
            given(name, value, "--config")
    for item in sets or ():
        name, sep, raw = item.partition("=")
        name = name.strip()
        if not sep or not name:
            _fail(f"--set {item!r}: expected FIELD=VALUE, e.g. --set critic_steps=200")
        given(name, _set_value(name, raw.strip()), f"--set {item}")
    if seed is not None:
        given("seed", seed, "--seed")
    if device is not None:
        given("device", device, "--device")
    if ensemble_size is not None:
        if method != "l2d" and ensemble_size > 1:
            err.print(f"--ensemble-size applies to l2d only: {method} trains one model")
        given("ensemble_size", ensemble_size, "--ensemble-size")
    if obs_keys:
        given("obs_keys", tuple(obs_keys), "--obs-key")
    try:
        if steps is not None:
            given("critic_steps", steps, "--steps")
            check_field("critic_steps", steps)  # before its half: a refusal then names the steps asked for
            if sources.get("contrastive_steps", "--steps") == "--steps":  # one set by --config or --set stays
                given("contrastive_steps", max(1, steps // 2), "--steps")
        for name, value in values.items():  # each alone first, so a refusal names the option that gave it
            check_field(name, value)
        return L2DConfig.from_json(values)
    except ConfigError as e:
        _config_failure(e, sources)


def _config_failure(e: ConfigError, sources: Mapping[str, str]) -> NoReturn:
    """A value the config refuses, as one line naming the option that set it (and the field meant, for a typo)."""
    message = str(e)
    if e.field not in _FIELDS:
        close = difflib.get_close_matches(e.field, _FIELDS, n=1)
        message += f"; did you mean {close[0]}?" if close else "; the fields are listed in worker/l2d/config.py"
    source = sources.get(e.field)
    _fail(f"{message} (from {source})" if source else message)


def _check_keys(data: Path, filters: Mapping[str, str | None], obs_keys: Sequence[str]) -> None:
    """Every filter key and obs key a command reads, checked against the file before anything is trained, so
    a typo fails in a second rather than after the fit. `filters` maps each option to the key it names (None:
    every demo); the obs keys are checked in every demo they will be read from. The file is validated first, as
    an upload is (`validate`: no links or storage elsewhere, declared sizes bounded, masks naming real demos),
    from metadata only."""
    infos = {info.name: info for info in validate(data)}
    with DemoFile(data) as f:
        masks = f.masks
    demos: dict[str, None] = {}
    for option, key in filters.items():
        if key is None:
            demos.update(dict.fromkeys(infos))
            continue
        if key not in masks:
            keys = ", ".join(sorted(masks)) or "none"
            raise DemoFileError(f"unknown filter key {key!r} ({option}); the file's filter keys are: {keys}")
        if not masks[key]:
            raise DemoFileError(f"filter key {key!r} ({option}) names no demos")
        demos.update(dict.fromkeys(masks[key]))
    for demo in demos if obs_keys else ():
        have = infos[demo].obs
        lacking = [k for k in obs_keys if k not in have]
        if lacking:
            raise DemoFileError(f"obs keys {', '.join(lacking)} are not in the file ({demo} has "
                                f"{', '.join(sorted(have)) or 'none'})")


def _check_labels(data: Path, filter_key: str, min_per_level: int) -> None:
    """The labels the fit will take, judged by its own rule (`check_labels`) before torch even loads."""
    with DemoFile(data) as f:
        labels = labels_from_masks(f.masks)
        members = f.mask(filter_key)
    check_labels({name: labels[name] for name in members if name in labels}, min_per_level)


def _labeled(path: Path, filter_key: str, obs_keys: tuple[str, ...]) -> list[Demo]:
    """The demos of `filter_key` that carry a quality label in the file's masks."""
    with DemoFile(path) as f:
        labels = labels_from_masks(f.masks)
    demos = load_demos(path, filter_key=filter_key, obs_keys=obs_keys, labels=labels)
    labeled = [d for d in demos if d.label is not None]
    if len(labeled) < len(demos):
        err.print(f"{len(demos) - len(labeled)} demos of {filter_key!r} have no quality label; training without them")
    return labeled


def _train(method: Any, demos: list[Demo]) -> None:
    with progress_on(err, f"training {method.name}") as progress:
        method.fit(demos, progress=progress)


def _emit(ranking: Ranking, as_json: bool) -> None:
    if as_json:
        sys.stdout.write(json.dumps(ranking.to_json()) + "\n")
        return
    for i, s in enumerate(ranking.scores, 1):
        chosen = "*" if s.demo in ranking.selected else " "
        extra = f"  fraction good {s.fraction_good:.2f}" if s.fraction_good is not None else ""
        typer.echo(f"{chosen} {i:4d}  {s.demo:12s} score {s.score:.4f}{extra}  {s.label or ''}")


def _check_out(out: Path, data: Path) -> None:
    """--out, before any work: a file in a folder that exists, and not the input."""
    if out.is_dir():
        _fail(f"--out {str(out)!r} is a folder; name the .hdf5 file to write")
    if not out.parent.is_dir():
        _fail(f"--out {str(out)!r}: folder {str(out.parent)!r} does not exist")
    if out.exists() and data.exists() and os.path.samefile(out, data):
        _fail(f"--out {str(out)!r} is the input file; name another")


def _sha256(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def _write_out(out: Path, data: Path, ranking: Ranking, *, config: L2DConfig | None, trained_on: dict[str, Any] | None,
               filter_key: str | None, top_k: int) -> None:
    """The selected demos as an export job writes them (worker.demofile.write_export): each with its rank, score
    and predicted label, the file with what chose them, so it is traced back without the command line."""
    selected = set(ranking.selected)
    verdicts = {s.demo: Verdict(rank, s.score, s.label) for rank, s in enumerate(ranking.scores, 1)
                if s.demo in selected}
    provenance = {
        "written_by": "discern rank", "export_job": None, "ranking_job": None, "method": ranking.method,
        "config": config.to_json() if config is not None else None, "trained_on": trained_on,
        "dataset": {"name": data.name, "sha256": _sha256(data)},
        "ranked": {"filter_key": filter_key, "demos": len(ranking.scores)},
        "selection": {"rule": {"top_k": top_k}, "mode": "subset", "filter_key": SELECTED_KEY,
                      "demos": len(ranking.selected)},
    }
    write_export(data, out, ranking.selected, provenance=provenance, verdicts=verdicts)
    err.print(f"wrote {out}: the top {len(ranking.selected)} of {len(ranking.scores)} demos, with their ranks, "
              f"scores and labels (filter key {SELECTED_KEY})", highlight=False, soft_wrap=True)


def fit(
    data: Annotated[Path, typer.Argument(help="A robomimic-format HDF5 file with quality filter keys.")],
    filter_key: Annotated[str, typer.Option("--filter", help="Train on the labeled demos of this filter key.")],
    out: Annotated[Path, typer.Option(help="Directory to save the trained model in.")],
    method: Annotated[str, typer.Option(help=f"One of: {', '.join(SAVABLE)}.")] = "l2d",
    steps: Steps = None,
    seed: Annotated[int | None, typer.Option(help="Seed: the same seed gives the same model (default 0).")] = None,
    device: Device = None,
    obs_key: ObsKeys = None,
    ensemble_size: EnsembleSize = None,
    config_text: ConfigText = None,
    sets: Sets = None,
) -> None:
    """Train a quality model on the labeled demos of a filter key and save it."""
    if method not in SAVABLE:
        how = "" if method in LABEL_FREE else " --train-filter KEY"
        _fail(f"method {method!r} keeps no trained model; use one of {', '.join(SAVABLE)}, or rank in one go "
              f"with `discern rank DATA{how} --filter KEY2 --method {method}`")
    config = _config(steps=steps, seed=seed, device=device, obs_keys=obs_key, ensemble_size=ensemble_size,
                     method=method, config_text=config_text, sets=sets)
    try:
        _check_keys(data, {"--filter": filter_key}, config.obs_keys)
        _check_labels(data, filter_key, config.min_demos_per_level)
        model = make_method(method, config)
        _train(model, _labeled(data, filter_key, config.obs_keys))
    except (DemoFileError, NotEnoughLabels, ValueError) as e:
        _fail(str(e))
    model.save(out)  # a SAVABLE method's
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
    steps: Steps = None,
    seed: Annotated[int | None, typer.Option(help="Seed of training (and of naive's draw; default 0).")] = None,
    device: Device = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")] = False,
    obs_key: ObsKeys = None,
    ensemble_size: EnsembleSize = None,
    config_text: ConfigText = None,
    sets: Sets = None,
    out: Annotated[Path | None, typer.Option(
        help="Also write the selected demos to this HDF5 file, as an export does: robomimic layout, each demo's "
             "rank, score and label as attributes, the file's provenance, a discern_selected filter key.")] = None,
) -> None:
    """Rank the demos of a filter key (or all), best first, and select the top K."""
    if method not in METHODS:
        _fail(f"unknown method {method!r}; choose one of: {', '.join(METHODS)}")
    label_free = method in LABEL_FREE
    if label_free and model_dir is not None:
        _fail(f"--model: {method} needs no labels and keeps no model; drop --model, or drop --method {method} to "
              "rank with the saved model")
    if not label_free and (model_dir is None) == (train_filter is None):
        _fail(f"give either --model MODEL_DIR or --train-filter KEY (or a label-free --method: "
              f"{', '.join(LABEL_FREE)})")
    if model_dir is not None and (config_text is not None or sets):
        _fail("--config/--set: a saved model ranks with the config it was trained with; set them when fitting")
    if out is not None:
        _check_out(out, data)
    config: L2DConfig | None = None
    if not label_free and model_dir is None:
        config = _config(steps=steps, seed=seed, device=device, obs_keys=obs_key, ensemble_size=ensemble_size,
                         method=method, config_text=config_text, sets=sets)
    elif label_free:  # only the seed counts, but a value is checked all the same
        seeded = _config(steps=None, seed=seed, device=None, config_text=config_text, sets=sets)
        if config_text is not None or sets:
            err.print(f"--config/--set apply to the learned methods; {method} reads what it needs by itself")
    try:
        if model_dir is not None:
            model = load_saved_model(model_dir, device=device or "auto")
            _check_keys(data, {"--filter": filter_key}, obs_keys_of(model))
            trained_on: dict[str, Any] | None = {"model": str(model_dir)}
        elif label_free:
            from worker.baselines.smoothness import file_control_rate  # scipy: only when a label-free one runs

            if obs_key:
                err.print(f"--obs-key applies to the learned methods; {method} reads what it needs by itself")
            reads = obs_keys_of(make_method(method, seeded))  # what it reads, known before the file is opened
            _check_keys(data, {"--train-filter": train_filter, "--filter": filter_key}, reads)
            with DemoFile(data) as f:  # validated now: its control rate, for the smoothness methods
                model = make_method(method, seeded, control_rate_hz=file_control_rate(f.env_args))
            trained_on = None
            if train_filter is not None:  # nothing to learn, but the labeled demos are checked as ever
                _train(model, _labeled(data, train_filter, obs_keys_of(model)))
        else:
            assert config is not None and train_filter is not None
            _check_keys(data, {"--train-filter": train_filter, "--filter": filter_key}, config.obs_keys)
            _check_labels(data, train_filter, config.min_demos_per_level)
            model = make_method(method, config)  # torch loads here, after the checks
            _train(model, _labeled(data, train_filter, config.obs_keys))
            trained_on = {"filter_key": train_filter}
        true_labels = {}
        if method == "oracle":  # the oracle alone may look at the true labels of the ranked demos
            with DemoFile(data) as f:
                true_labels = labels_from_masks(f.masks)
        demos = load_demos(data, filter_key=filter_key, obs_keys=obs_keys_of(model), labels=true_labels)
        started = time.monotonic()
        err.print(f"scoring {len(demos)} demos with {model.name}", highlight=False)
        ranking = Ranking.from_scores(model.name, model.score(demos), top_k=top_k)
        err.print(f"scored {len(demos)} demos in {time.monotonic() - started:.1f} s", highlight=False)
        if out is not None:
            saved = getattr(model, "config", None) if model_dir is not None else config
            _write_out(out, data, ranking, config=saved, trained_on=trained_on, filter_key=filter_key, top_k=top_k)
    except (DemoFileError, NotEnoughLabels, FileNotFoundError, ValueError) as e:
        _fail(str(e))
    _emit(ranking, as_json)
