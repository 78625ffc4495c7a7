"""`discern sim ...`: generate multi-operator datasets and check them by replay."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from worker.cli_progress import ProgressLines
from worker.demofile import DemoFile, DemoFileError
from worker.sim.operators import OPERATORS
from worker.sim.tasks import TASKS

app = typer.Typer(help="Generate robosuite demonstration datasets of six scripted operators, and replay them.",
                  no_args_is_help=True)
err = Console(stderr=True)


def _fail(message: str) -> None:
    err.print(f"[bold red]error:[/] {message}")
    raise typer.Exit(2)


def generate_with_progress(task: str, per_operator: int, seed: int, out: Path, workers: int | None,
                           zoo: int | None = None):
    """Run generation with a progress bar (demos kept, attempts, ETA) on stderr; where stderr is no terminal (a
    log), plain lines with the ETA instead (worker/cli_progress.py)."""
    from worker.sim.generate import generate

    total = per_operator * len(OPERATORS)
    kept: dict[str, int] = {}
    if not err.is_terminal:
        lines = ProgressLines(err, f"{task}: generating")

        def report(operator: str, attempts: int, demos: int) -> None:
            kept[operator] = demos
            lines.update(sum(kept.values()) / total, f"{sum(kept.values())}/{total} demos")

        report_done = generate(task, per_operator, seed, out, workers=workers, progress=report, zoo=zoo)
        lines.finish()
        return report_done
    columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("demos"),
               TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn())
    with Progress(*columns, console=err) as progress:
        bar = progress.add_task(f"{task}: generating", total=total)

        def update(operator: str, attempts: int, demos: int) -> None:
            kept[operator] = demos
            progress.update(bar, completed=sum(kept.values()))

        return generate(task, per_operator, seed, out, workers=workers, progress=update, zoo=zoo)


@app.command()
def generate(
    out: Annotated[Path, typer.Option("--out", "-o", help="The HDF5 file to write (robomimic layout).")],
    task: Annotated[str, typer.Option(help=f"Task: {', '.join(TASKS)}.")] = "square",
    per_operator: Annotated[int, typer.Option(min=1, help="Successful demos per operator (6 operators).")] = 50,
    seed: Annotated[int, typer.Option(help="Seed: the same seed gives the same file.")] = 0,
    workers: Annotated[int | None, typer.Option(min=1, help="Simulator processes (default: one per core).")] = None,
    zoo: Annotated[int | None, typer.Option(min=0, help="Draw the six operators of this operator-zoo world "
                                             "instead of the fixed six (style independent of quality).")] = None,
) -> None:
    """Generate a dataset of demos from six operators (two per quality level), keeping only successes.

    Beside the file, NAME.operators.json records each operator's parameters and each demo's faults.
    """
    if task not in TASKS:
        _fail(f"unknown task {task!r}; choose one of: {', '.join(TASKS)}")
    if out.exists() and out.is_dir():
        _fail(f"{out} is a directory; --out takes a file path")
    if not out.parent.exists():
        _fail(f"folder {out.parent} does not exist")
    try:
        report = generate_with_progress(task, per_operator, seed, out, workers, zoo)
    except RuntimeError as e:  # an operator that keeps failing: say which, leave no file
        _fail(str(e))
    world = "fixed operators" if zoo is None else f"zoo world {zoo}"
    table = Table("operator", "kept", "attempts", "failed", title=f"{report.demos} demos in {report.path} ({world})")
    for name, tally in report.operators.items():
        table.add_row(name, str(tally.kept), str(tally.attempts), str(tally.failed))
    err.print(table)
    err.print(f"{report.seconds:.0f} s, {60 * report.demos / report.seconds:.1f} demos per minute")


@app.command()
def replay(
    file: Annotated[Path, typer.Argument(help="A robomimic-format HDF5 file.")],
    demo: Annotated[list[str] | None, typer.Option(help="Demo(s) to replay, e.g. demo_3 (default: all).")] = None,
    tolerance: Annotated[float, typer.Option(help="Largest allowed difference per observation value.")] = 1e-6,
) -> None:
    """Restore each stored state in robosuite and check it reproduces the stored observations."""
    from worker.sim.replay import replay_demos

    if not file.exists():
        _fail(f"{file} does not exist")
    try:
        with DemoFile(file) as f:
            demos = demo or f.demo_names
            for name in demos:
                f.info(name)  # unknown demo names fail here, before any simulation
        failed = 0
        for report in replay_demos(file, demos, tolerance=tolerance):
            name = report.demo
            worst = max(report.max_error.items(), key=lambda kv: kv[1], default=("-", 0.0))
            verdict = "reproduced" if report.reproduced else "DIFFERS"
            typer.echo(f"{name}: {verdict} - {report.steps} states, largest error {worst[1]:.2e} ({worst[0]})")
            failed += not report.reproduced
    except DemoFileError as e:
        _fail(str(e))
    if failed:
        err.print(f"[bold red]{failed} of {len(demos)} demos did not reproduce within {tolerance:g}[/]")
        raise typer.Exit(1)
