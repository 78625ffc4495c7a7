"""The `discern` command line: one entry point for the service, the worker and the tools."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.console import Console

from server.settings import get_settings
from worker.rank_cli import fit, rank
from worker.sim.cli import app as sim_app
from worker.sim.cli import generate_with_progress

app = typer.Typer(help="Discern: find the good demonstrations in a mixed-quality robot dataset.",
                  no_args_is_help=True)
app.add_typer(sim_app, name="sim")
app.command()(fit)
app.command()(rank)
out = Console(stderr=True)


@app.command()
def quickstart(
    task: Annotated[str, typer.Option(help="Task of the sample dataset.")] = "lift",
    per_operator: Annotated[int, typer.Option(min=1, help="Demos per operator in the sample dataset.")] = 4,
    seed: Annotated[int, typer.Option(help="Seed of the sample dataset.")] = 0,
) -> None:
    """Generate a small sample dataset into the data directory and say what to do next."""
    settings = get_settings()
    target = settings.data_dir / "samples" / f"{task}_mh_{per_operator}x6_seed{seed}.hdf5"
    target.parent.mkdir(parents=True, exist_ok=True)
    if target.exists():
        out.print(f"Sample dataset already there: {target}")
    else:
        generate_with_progress(task, per_operator, seed, target, workers=None)
        out.print(f"Wrote {target}")
    out.print(
        "\nNext:\n"
        f"  discern sim replay {target} --demo demo_0      # check stored states reproduce the observations\n"
        f"  discern rank {target} --train-filter familiar_known --filter familiar_unknown --top-k 6\n"
        "                                                  # train L2D on half the demos, rank the other half\n"
        f"  h5ls -r {target} | head                          # robomimic layout: data/demo_N, mask/<filter key>\n"
        "  discern sim generate --task square --per-operator 50 --out square_mh.hdf5   # a full 300-demo dataset\n"
        "Filter keys in the file: better/okay/worse, <quality>_operator_<n>, train/valid, and the paper's splits\n"
        "familiar_known/familiar_unknown and unseen_known/unseen_unknown."
    )


if __name__ == "__main__":
    app()
