"""`discern info FILE`: what a robomimic file holds, as robomimic's `get_dataset_info.py` reports it (demos and
their lengths, action range, filter keys, env metadata, the first demo's structure), plus the quality labels its
filter keys give (worker/l2d/data.MASK_LABELS, the table training reads them by).

So people need neither robomimic nor h5ls to see whether a file suits a ranking. The file is untrusted: it is
validated first (`worker.demofile.validate`: no links, no storage in other files, declared sizes bounded), its
arrays are read only through `DemoFile`, and the actions a window at a time, so a large demo costs bounded memory.
"""

from __future__ import annotations

import json
import math
from collections import Counter
from pathlib import Path
from typing import Annotated, Any, NoReturn

import numpy as np
import typer
from rich.console import Console

from worker.demofile import DemoFile, DemoFileError, DemoInfo, validate
from worker.l2d.data import LABELS, MASK_LABELS, labels_from_masks

err = Console(stderr=True)
_WINDOW_BYTES = 16 * 1024**2  # actions are read this much at a time
_ENV_TYPES = {1: "robosuite", 2: "gym", 3: "ig_momart"}  # robomimic's EnvType
_VALUE_WIDTH = 60  # an env_kwargs value longer than this is cut in the text output


def _fail(message: str) -> NoReturn:
    err.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    raise typer.Exit(2)


def _action_range(f: DemoFile, infos: list[DemoInfo]) -> dict[str, Any]:
    """Min and max over every action value of the demos (finite ones), and how many are not finite."""
    low, high, non_finite = math.inf, -math.inf, 0
    numeric = all(np.dtype(i.action.dtype).kind in "biuf" for i in infos)
    if numeric:
        for info in infos:
            row_bytes = max(1, math.prod(info.action.shape) * np.dtype(info.action.dtype).itemsize)
            rows = max(1, _WINDOW_BYTES // row_bytes)
            for start in range(0, info.length, rows):
                window = np.asarray(f.window(info.name, "actions", start, start + rows), dtype=np.float64)
                finite = np.isfinite(window)
                non_finite += int(window.size - finite.sum())
                if finite.any():
                    low, high = min(low, float(window[finite].min())), max(high, float(window[finite].max()))
    return {"min": low if math.isfinite(low) else None, "max": high if math.isfinite(high) else None,
            "non_finite": non_finite, "numeric": numeric}


def describe(path: Path, filter_key: str | None = None) -> dict[str, Any]:
    """Everything `discern info` prints, as plain JSON values; DemoFileError for a file that is not usable."""
    infos = validate(path)
    by_name = {info.name: info for info in infos}
    with DemoFile(path) as f:
        masks = f.masks
        names = f.mask(filter_key) if filter_key is not None else [info.name for info in infos]
        if not names:
            raise DemoFileError(f"filter key {filter_key!r} names no demos")
        chosen = [by_name[name] for name in names]
        lengths = np.array([info.length for info in chosen], dtype=np.int64)
        first = chosen[0]
        action = {"shape": list(first.action.shape), "dtype": first.action.dtype, **_action_range(f, chosen)}
        env_args = f.env_args
        total_attr = f.total
    first_keys = set(first.obs)
    differ = [info.name for info in chosen if set(info.obs) != first_keys]
    try:
        labels: dict[str, str] | None = labels_from_masks(masks)
        label_error = None
    except DemoFileError as e:  # a demo under two quality keys: said, not fatal to a report
        labels, label_error = None, str(e)
    counts = Counter((labels or {}).get(name) for name in names) if labels is not None else None
    env = env_args or {}
    return {
        "file": str(path),
        "filter_key": filter_key,
        "demos": len(chosen),
        "total_steps": int(lengths.sum()),
        "data_total": total_attr,
        "length": {"mean": float(lengths.mean()), "std": float(lengths.std()), "min": int(lengths.min()),
                   "max": int(lengths.max())},
        "action": action,
        "obs": {key: {"shape": list(a.shape), "dtype": a.dtype} for key, a in first.obs.items()},
        "obs_keys_differ": differ,
        "first_demo": {"name": first.name, "length": first.length},
        "arrays": {"states": sum(i.has_states for i in chosen), "next_obs": sum(i.has_next_obs for i in chosen),
                   "rewards": sum(i.has_rewards for i in chosen), "dones": sum(i.has_dones for i in chosen),
                   "model_file": sum(i.has_model_file for i in chosen)},
        "filter_keys": {key: len(members) for key, members in masks.items()},
        "quality_keys": {key: label for key, label in MASK_LABELS.items() if key in masks},
        "labels": ({**{label: counts.get(label, 0) for label in LABELS}, "unlabeled": counts.get(None, 0)}
                   if counts is not None else None),
        "label_error": label_error,
        "env": {"name": env.get("env_name"), "type": env.get("type"), "version": env.get("env_version")},
        "env_args": env_args,
    }


def _shape(length: int, per_step: list[int]) -> str:
    return str((length, *per_step)).replace(",)", ")")


def _value(value: Any) -> str:
    text = json.dumps(value, separators=(",", ":"))
    return text if len(text) <= _VALUE_WIDTH else text[:_VALUE_WIDTH - 3] + "..."


def render(d: dict[str, Any]) -> list[str]:
    """The text report: robomimic's sections and wording where it has them, Discern's labels beside them."""
    length, action = d["length"], d["action"]
    lines = [f"NOTE: using filter key {d['filter_key']}", ""] if d["filter_key"] else []
    lines += [f"total transitions: {d['total_steps']}", f"total trajectories: {d['demos']}",
             f"traj length mean: {length['mean']:.2f}", f"traj length std: {length['std']:.2f}",
             f"traj length min: {length['min']}", f"traj length max: {length['max']}",
             f"action min: {action['min']}", f"action max: {action['max']}"]
    if action["non_finite"]:
        lines.append(f"action values not finite (NaN or infinity): {action['non_finite']}")
    if d["data_total"] is not None and d["data_total"] != d["total_steps"] and d["filter_key"] is None:
        lines.append(f"note: data/total says {d['data_total']}, the demos hold {d['total_steps']}")
    lines += ["", "==== Filter Keys ===="]
    lines += [f"filter key {key} with {n} demos" for key, n in d["filter_keys"].items()] or ["no filter keys"]
    lines += ["", "==== Labels (from the quality filter keys) ===="]
    if d["label_error"]:
        lines.append(f"the quality filter keys contradict each other: {d['label_error']}")
    elif not d["quality_keys"]:
        lines.append(f"no quality filter keys ({', '.join(MASK_LABELS)}): label demos in the web UI")
    else:
        keys = ", ".join(f"{key} -> {label}" for key, label in d["quality_keys"].items())
        lines.append(", ".join(f"{label} {n}" for label, n in d["labels"].items()) + f"  ({keys})")
    env = d["env"]
    env_type = f"{env['type']} ({_ENV_TYPES[env['type']]})" if env["type"] in _ENV_TYPES else str(env["type"])
    lines += ["", "==== Env Meta ===="]
    if d["env_args"] is None:
        lines.append("no env_args attribute")
    else:
        lines += [f"env_name: {env['name']}", f"type: {env_type}", f"env_version: {env['version']}"]
        kwargs = d["env_args"].get("env_kwargs")
        if isinstance(kwargs, dict):
            lines.append(f"env_kwargs: {len(kwargs)} keys (all of them: --json)")
            lines += [f"    {key}: {_value(value)}" for key, value in kwargs.items()]
    first, arrays, n = d["first_demo"], d["arrays"], d["demos"]
    lines += ["", "==== Dataset Structure ====", f"episode {first['name']} with {first['length']} transitions",
              f"    key: actions with shape {_shape(first['length'], action['shape'])} {action['dtype']}",
              "    key: obs"]
    lines += [f"        mod {key} with shape {_shape(first['length'], a['shape'])} {a['dtype']}"
              for key, a in d["obs"].items()]
    lines.append("demos with: " + ", ".join(f"{name} {count}/{n}" for name, count in arrays.items()))
    if d["obs_keys_differ"]:
        shown = ", ".join(d["obs_keys_differ"][:10]) + (" ..." if len(d["obs_keys_differ"]) > 10 else "")
        lines.append(f"note: {len(d['obs_keys_differ'])} demos have other obs keys than {first['name']}: {shown}")
    if action["numeric"] and action["min"] is not None and (action["min"] < -1 or action["max"] > 1):
        lines += ["", f"note: actions lie in [{action['min']}, {action['max']}]; robomimic trains on [-1, 1]"]
    return lines


def info(
    data: Annotated[Path, typer.Argument(help="A robomimic-format HDF5 file.")],
    filter_key: Annotated[str | None, typer.Option(
        "--filter", help="Report on the demos of this filter key only.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")] = False,
) -> None:
    """What a robomimic file holds: demos, lengths, actions, obs keys and shapes, filter keys, env, and the
    quality labels its filter keys give (what robomimic's get_dataset_info.py prints, and the labels)."""
    try:
        described = describe(data, filter_key)
    except DemoFileError as e:
        _fail(str(e))
    if as_json:
        typer.echo(json.dumps(described))
        return
    for line in render(described):
        typer.echo(line)
