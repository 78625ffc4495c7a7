"""The `discern` command line: one entry point for the service, the worker and the tools."""

from __future__ import annotations

import os
from typing import TYPE_CHECKING, Annotated, NoReturn

import typer
from rich.console import Console

from server.settings import get_settings
from worker.info_cli import info
from worker.policy_cli import policy_check
from worker.rank_cli import fit, rank
from worker.record_cli import record
from worker.sim.cli import app as sim_app
from worker.sim.cli import generate_with_progress

if TYPE_CHECKING:  # the database and settings load when a command runs, so `discern --help` stays fast
    from server.db import Database
    from server.settings import Settings

app = typer.Typer(help="Discern: find the good demonstrations in a mixed-quality robot dataset.",
                  no_args_is_help=True)
app.add_typer(sim_app, name="sim")
app.command()(info)
app.command()(fit)
app.command()(rank)
app.command()(record)
app.command("policy-check")(policy_check)
db_app = typer.Typer(help="The database schema (Alembic migrations).", no_args_is_help=True)
token_app = typer.Typer(help="Bearer tokens for the service.", no_args_is_help=True)
app.add_typer(db_app, name="db")
app.add_typer(token_app, name="token")
out = Console(stderr=True)


def _say(message: str) -> None:
    """A line on stderr, unwrapped (URLs and commands stay copyable)."""
    typer.echo(message, err=True)


def _fail(message: str) -> NoReturn:
    _say(f"error: {message}")
    raise typer.Exit(2)


def _open_database(settings: Settings) -> Database:
    """The service's database, migrated on the embedded default, else checked (heavy imports load here)."""
    from sqlalchemy.exc import OperationalError

    from server.app import open_database
    from server.migrate import SchemaOutOfDate

    try:
        return open_database(settings)
    except SchemaOutOfDate as exc:
        _fail(str(exc))
    except OperationalError as exc:
        _fail(f"cannot reach the database ({settings.resolved_database_url().split('@')[-1]}): {exc.orig}")


def _has_datasets(database: Database) -> bool:
    from sqlalchemy import select

    from server.models import Dataset

    with database.transaction(write=False) as session:
        return session.scalar(select(Dataset.id).limit(1)) is not None


@app.command()
def serve(
    host: Annotated[str | None, typer.Option(help="Address to listen on (default DISCERN_HOST, 127.0.0.1).")] = None,
    port: Annotated[int | None, typer.Option(help="Port (default DISCERN_PORT, 8000).")] = None,
    worker: Annotated[bool | None, typer.Option(
        "--worker/--no-worker", help="Also run one worker process for jobs (default DISCERN_SERVE_WORKER, on); "
                                     "off where workers run on their own.")] = None,
) -> None:
    """Run the HTTP service (and one worker). On an empty database it creates an admin token and prints a
    sign-in URL."""
    from server.access_log import run_api_processes, uvicorn_server
    from server.app import BindRefused, check_bind, create_app, freeze_startup_objects
    from server.auth.service import ensure_first_admin
    from server.jobs.consumer import EmbeddedWorker

    settings = get_settings()
    updates = {k: v for k, v in (("host", host), ("port", port)) if v is not None}
    settings = settings.model_copy(update=updates) if updates else settings
    try:
        check_bind(settings.host, settings.auth_enabled)
    except BindRefused as exc:
        _fail(str(exc))
    database = _open_database(settings)
    if settings.auth_enabled:
        value = ensure_first_admin(database)
        if value is not None:
            typer.echo("Created the first admin token (shown only now; keep it, or make more with "
                       "`discern token create`).")
            typer.echo(f"Sign in: {settings.base_url()}/#token={value}")
    else:
        _say("Auth is disabled (DISCERN_AUTH_ENABLED=false): every request acts as admin.")
    _say(f"API on {settings.base_url()}/api/v1, documentation on {settings.base_url()}/docs")
    if not _has_datasets(database):
        from server.jobs.kinds.sample import spec_for

        sample = spec_for(settings)
        _say(f"No datasets yet: the page offers to add a sample dataset ({sample.demos} simulated "
             f"{sample.task.capitalize()} demos) with one click, or drop a robomimic file on it.")
    several = settings.api_processes > 1
    server = None if several else uvicorn_server(create_app(settings, database=database), settings.host,
                                                 settings.port)  # its access log shows no ?access_token=
    embedded = EmbeddedWorker() if (settings.serve_worker if worker is None else worker) else None
    if embedded is not None:
        embedded.start()
        _say("A worker process runs jobs beside the API (--no-worker to run workers on their own).")
    try:
        if server is None:
            database.dispose()  # each API process opens its own
            _say(f"{settings.api_processes} API processes answer requests (DISCERN_API_PROCESSES).")
            # They build their app from the environment: hand them this command's --host and --port too.
            os.environ.update(DISCERN_HOST=settings.host, DISCERN_PORT=str(settings.port))
            run_api_processes("server.app:app_for_api_process", settings.host, settings.port,
                              settings.api_processes)
        else:
            freeze_startup_objects()
            server.run()
    except KeyboardInterrupt:
        pass
    finally:
        if embedded is not None:
            embedded.stop()
    if server is not None and not server.started:  # could not bind: exit as uvicorn.run does
        raise typer.Exit(3)


@app.command("worker")
def worker_command(
    threads: Annotated[int, typer.Option(min=1, help="Jobs this process runs at once (more processes or "
                                                     "machines scale further).")] = 1,
    check: Annotated[bool, typer.Option(
        "--check", help="Only check that a worker on this machine is alive (it touched "
                        "DISCERN_WORKER_ALIVE_FILE lately), for container health checks; exit code 1 if not.")] = False,
    parent_pid: Annotated[int | None, typer.Option(hidden=True, help="Stop when this process is gone "
                                                                     "(the worker `discern serve` starts).")] = None,
) -> None:
    """Run jobs from the queue (DISCERN_REDIS_URL, or the SQLite queue in the data directory) until SIGINT or
    SIGTERM. At start it queues again the jobs whose worker died."""
    import logging

    settings = get_settings()
    if check:
        from server.jobs.consumer import alive_file_fresh

        if settings.worker_alive_file is None:
            _fail("DISCERN_WORKER_ALIVE_FILE is not set, so there is nothing to check")
        if not alive_file_fresh(settings.worker_alive_file, 3 * settings.sweep_seconds + 5):
            _say(f"no worker touched {settings.worker_alive_file} in the last {3 * settings.sweep_seconds + 5:g} s")
            raise typer.Exit(1)
        return
    from worker.sim.env import default_mujoco_gl

    default_mujoco_gl()  # before robosuite loads: recording jobs render frames from states
    from server.jobs.consumer import run_worker

    if settings.worker_nice:
        os.nice(settings.worker_nice)  # the API on this machine is served before training (DISCERN_WORKER_NICE)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("alembic").setLevel(logging.WARNING)  # the embedded default migrates at every start
    database = _open_database(settings)
    try:
        run_worker(settings, database, workers=threads, parent_pid=parent_pid)
    finally:
        database.dispose()


@db_app.command("upgrade")
def db_upgrade(
    revision: Annotated[str, typer.Option(help="Target revision.")] = "head",
) -> None:
    """Apply the migrations to DISCERN_DATABASE_URL (the embedded SQLite file when unset)."""
    from server import migrate
    from server.db import make_engine

    settings = get_settings()
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    engine = make_engine(settings.resolved_database_url())
    try:
        before = migrate.current_revision(engine)
        migrate.upgrade(engine, revision)
        after = migrate.current_revision(engine)
    finally:
        engine.dispose()
    where = engine.url.render_as_string(hide_password=True)
    if before == after:
        _say(f"{where} is already at {after}")
    else:
        _say(f"{where}: {before or 'empty'} -> {after}")


@db_app.command("current")
def db_current() -> None:
    """Print the database's revision and the newest one this version knows."""
    from server import migrate
    from server.db import make_engine

    engine = make_engine(get_settings().resolved_database_url())
    try:
        current = migrate.current_revision(engine)
    finally:
        engine.dispose()
    typer.echo(f"current: {current or 'none'}\nhead: {migrate.head_revision()}")


@token_app.command("create")
def token_create(
    name: Annotated[str, typer.Option(help="Who uses the token; recorded as the labeler of their labels.")],
    role: Annotated[str, typer.Option(help="admin (everything) or labeler (read and label).")] = "labeler",
) -> None:
    """Create a token and print it on stdout, its sign-in URL on stderr (only its hash is stored)."""
    from server.auth.service import create_token
    from server.errors import ServiceError
    from server.models import Role

    if role not in {r.value for r in Role}:
        _fail(f"unknown role {role!r}: use admin or labeler")
    settings = get_settings()
    database = _open_database(settings)
    try:
        with database.transaction() as session:
            _, value = create_token(session, name, Role(role))
    except ServiceError as exc:
        _fail(exc.message)
    finally:
        database.dispose()
    _say(f"Created {role} token {name!r}. Sign in: {settings.base_url()}/#token={value}")
    typer.echo(value)  # stdout holds the token alone, for scripts


@token_app.command("list")
def token_list() -> None:
    """The tokens: id, name, role, first characters, creation time."""
    from server.auth.service import list_tokens

    database = _open_database(get_settings())
    try:
        with database.transaction(write=False) as session:
            rows = [(t.id, t.name, t.role.value, t.prefix, t.created_at) for t in list_tokens(session)]
    finally:
        database.dispose()
    for token_id, name, role, prefix, created in rows:
        typer.echo(f"{token_id}\t{name}\t{role}\t{prefix}...\t{created:%Y-%m-%d %H:%M}")


@token_app.command("delete")
def token_delete(name: Annotated[str, typer.Option(help="Name of the token to revoke.")]) -> None:
    """Revoke a token; the labels it recorded keep its name."""
    from sqlalchemy import select

    from server.auth.service import delete_token
    from server.models import Token

    database = _open_database(get_settings())
    try:
        with database.transaction() as session:
            token_id = session.scalar(select(Token.id).where(Token.name == name))
            if token_id is None:
                _fail(f"no token named {name!r}")
            delete_token(session, token_id)
    finally:
        database.dispose()
    _say(f"Deleted token {name!r}.")


# The first ranking quickstart makes: one model instead of three and 200 contrastive steps instead of 250 (the
# critic's 1000 are cheap), so it ends in about a minute (README: as measured); the full one drops these options.
QUICK_RANK = ("--ensemble-size", "1", "--set", "contrastive_steps=200")


def _quick_sets() -> list[str]:
    return [QUICK_RANK[i + 1] for i, flag in enumerate(QUICK_RANK) if flag == "--set"]


@app.command()
def quickstart(
    task: Annotated[str, typer.Option(help="Task of the sample dataset.")] = "lift",
    per_operator: Annotated[int, typer.Option(min=1, help="Demos per operator in the sample dataset.")] = 4,
    seed: Annotated[int, typer.Option(help="Seed of the sample dataset.")] = 0,
    first_rank: Annotated[bool, typer.Option(
        "--rank/--no-rank", help="Then train a small L2D on half the sample and rank the other half "
                                 "(one model, few steps: about a minute on 2 cores).")] = True,
) -> None:
    """Generate a small sample dataset into the data directory, rank it once, and say what to do next."""
    settings = get_settings()
    from worker.sim.generate import sample_file_name

    target = settings.samples_dir / sample_file_name(task, per_operator, seed)  # the server's sample job reuses it
    target.parent.mkdir(parents=True, exist_ok=True)
    if target.exists():
        out.print(f"Sample dataset already there: {target}", soft_wrap=True, highlight=False)
    else:
        generate_with_progress(task, per_operator, seed, target, workers=None)
        out.print(f"Wrote {target}", soft_wrap=True, highlight=False)

    def say(text: str) -> None:  # kept under 80 columns; only the file's path may be longer
        out.print(text, soft_wrap=True, highlight=False, markup=False)

    say(f"\nDATA={target}")
    ranking = ("discern rank $DATA --train-filter familiar_known --filter familiar_unknown \\\n"
               "    --top-k 6")
    if first_rank:
        say("\nA first ranking: train L2D on half the demos, rank the other half, with one\n"
            "model instead of three and fewer contrastive steps (about a minute):\n"
            f"  {ranking} {' '.join(QUICK_RANK)}\n"
            "It prints the ranked demos best first, * marking the 6 chosen, each with its\n"
            "score, the share of its segments judged good and its predicted label.\n")
        rank(target, filter_key="familiar_unknown", train_filter="familiar_known", top_k=6, ensemble_size=1,
             sets=_quick_sets())
    say(
        "\nNext:\n"
        "  discern info $DATA            # demos, lengths, obs keys, filter keys, labels\n"
        "  discern sim replay $DATA --demo demo_0   # stored states give the stored obs\n"
        f"  {ranking}   # the full ranking: three models, 500 + 1000 steps each\n"
        "  discern serve                 # the web UI: open the sign-in URL it prints,\n"
        "                                # drop the file on the page, label, train\n"
        "  discern sim generate --task square --per-operator 50 --out square_mh.hdf5\n"
        "                                # a full 300-demo dataset\n"
        "Filter keys in the file: better/okay/worse, <quality>_operator_<n>, train/valid,\n"
        "and the paper's splits familiar_known/_unknown and unseen_known/_unknown."
    )


if __name__ == "__main__":
    app()
