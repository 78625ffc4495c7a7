"""The API under load on big datasets: latency at a fixed request rate, alone and beside a training, and what
uploading, indexing, training and ranking cost as the number of demos grows (issue 20, item 4).

    python bench/api_load.py [--demos 1000 10000] [--rate 50 100 200] [--beside-rate 50] [--seconds 20]
                             [--databases sqlite postgresql] [--train '{}'] [--worker-nice 10] [--api-processes 1]
                             [--source bench/data/lift_mh_50x6_seed0.hdf5] [--checkout DIR]
                             [--per-request 200]

For each size N a dataset is made fast, not simulated: the demos of a generated file (--source) copied round
and round with a little noise on every obs, state and action, each copy keeping the quality filter keys and
operator of the demo it copies. Then for each database a fresh `discern serve` with its embedded worker
(SQLite: the embedded default; PostgreSQL: a fresh schema, dropped after), answering from --api-processes
processes (DISCERN_API_PROCESSES), and:

- **upload**: the seconds to upload and index the file (curl), and the server's peak RSS;
- **labels**: 1,000 demos (at most half) labelled one PUT at a time, by a client that waits for each answer;
- **training**: a train job (--train: its hyperparameters, the defaults when empty) fits on those labels and
  ranks the rest, while the load below runs at --beside-rate: the job's seconds (fit, score) and the peak
  memory of the server and the worker's processes together;
- **load**: an open-loop client on loopback sends requests at a fixed rate for --seconds, a fixed mix of demo
  pages sorted by length at random offsets, pages filtered by label and by operator, label PUTs, label counts
  and a job's status (and, once the job has succeeded, pages of its ranking: the *idle* phase, at each --rate). Each
  request is sent at its scheduled time whether or not the ones before it have answered, and its latency
  counts from that time, so a server that falls behind shows it in the figures rather than slowing the client
  down. At most --max-in-flight requests are open at once; requests that would go over are counted as dropped.

Each load's row of all requests also gives the machine's CPU per answered request, every process counted (client,
server, worker, PostgreSQL): below saturation, what a request costs. Last, **per request**: each kind of request
sent --per-request times one after another, and the CPU the server's processes and PostgreSQL's spent on each: CPU
time hardly moves with the machine's other load, where latency at a rate does. `--checkout DIR` serves another checkout's
code instead (a `git worktree` of an older commit), so two versions compare on the same machine; machines of
this kind differ by up to half.

Prints and writes bench/results/api_load.md: p50 and p99 per kind of request per size, database and phase, and
the upload, indexing, training and memory figures against N; with more than one N, a plot of them
(docs/api_scale.png, needs the bench extra's matplotlib).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import random
import secrets
import statistics
import tempfile
import threading
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import httpx
import numpy as np
import sqlalchemy as sa

from worker.demofile import DemoFile, DemoWriter

if TYPE_CHECKING:
    import aiohttp

HERE = Path(__file__).parent
RESULTS = HERE / "results"
DEFAULT_SOURCE = HERE / "data" / "lift_mh_50x6_seed0.hdf5"
LEVELS = ("better", "okay", "worse")
LABEL_OF = {"better": "good", "okay": "okay", "worse": "bad"}
NOISE = 1e-3  # relative to each channel's spread: copies stay plausible demos, and no two are the same bytes


def copied_dataset(source: Path, target: Path, demos: int, seed: int = 0) -> Path:
    """`demos` demos made by copying the source's round and round, each with noise; masks by level and operator."""
    if target.exists():
        with DemoFile(target) as f:
            if len(f.demo_names) == demos:
                return target
    rng = np.random.default_rng(seed)
    with DemoFile(source) as f:
        names = f.demo_names
        masks = f.masks
        originals = [(f.obs_dict(d), f.actions(d), f.states(d)) for d in names]
        env_args = f.env_args or {"env_name": "Bench", "type": 1, "env_kwargs": {}}
    member_of = {key: set(members) for key, members in masks.items()
                 if key in LEVELS or any(key == f"{level}_operator_{n}" for level in LEVELS for n in (1, 2))}

    def noisy(array: np.ndarray) -> np.ndarray:  # a value that is not finite stays as it is
        with np.errstate(invalid="ignore"):
            spread = np.nan_to_num(np.nanstd(np.where(np.isfinite(array), array, np.nan), axis=0, keepdims=True))
        return array + rng.normal(size=array.shape) * spread * NOISE

    kept: dict[str, list[str]] = {key: [] for key in member_of}
    with DemoWriter(target, env_args, compression=None) as writer:
        for i in range(demos):
            original = names[i % len(names)]
            obs, actions, states = originals[i % len(names)]
            name = writer.add_demo({k: noisy(v) for k, v in obs.items()}, noisy(actions),
                                   states=None if states is None else noisy(states))
            for key, originals_in_key in member_of.items():
                if original in originals_in_key:
                    kept[key].append(name)
        for key, copies in kept.items():
            writer.set_mask(key, copies)
    return target


@dataclass
class Timings:
    """Latencies in ms per kind of request, and the requests that failed or were dropped."""

    ms: dict[str, list[float]] = field(default_factory=dict)
    errors: dict[str, int] = field(default_factory=dict)
    why: dict[str, int] = field(default_factory=dict)  # what the failures were: status codes, exceptions
    dropped: int = 0
    busy_cpu_s: float = 0.0  # CPU the whole machine spent while the load ran (every process: client, server, db)
    client_cpu_s: float = 0.0  # of which the load generator's own (this process)

    @property
    def answered(self) -> int:
        return sum(len(v) for v in self.ms.values())

    @property
    def cpu_ms_per_request(self) -> float:
        """The machine's CPU per answered request, in ms: what a request costs, client and database included
        (below saturation; past it, a falling-behind client and server spend more on each)."""
        return self.busy_cpu_s * 1000 / max(self.answered, 1)

    @property
    def client_cpu_ms_per_request(self) -> float:
        """The load generator's share of cpu_ms_per_request: a client elsewhere would not spend it here."""
        return self.client_cpu_s * 1000 / max(self.answered, 1)

    def add(self, kind: str, ms: float) -> None:
        self.ms.setdefault(kind, []).append(ms)

    def fail(self, kind: str, why: str) -> None:
        self.errors[kind] = self.errors.get(kind, 0) + 1
        self.why[why] = self.why.get(why, 0) + 1


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


# Sends one request on the session and returns its status once the whole answer is read. The load generator is
# aiohttp's client, the lightest of the registry's asyncio clients: it shares the machine's cores with the server,
# so what it spends is taken from the server (each load's row says how much that was).
Send = Callable[["aiohttp.ClientSession"], Awaitable[int]]


async def _status(request) -> int:
    """The status of an aiohttp request (`session.get(...)` and the like), its body read to the end."""
    async with request as response:
        await response.read()
        return response.status


def request_mix(dataset_id: int, demos: int, job_id: int, rng: random.Random, *, ranked: int = 0
                ) -> list[tuple[str, float, Send]]:
    """(kind, share, send) of each kind of request the load sends; with `ranked` (the demos the job ranked,
    once it has succeeded), pages of its ranking as well."""
    base = f"/api/v1/datasets/{dataset_id}"

    def page() -> int:
        return rng.randrange(0, max(1, demos - 50))

    def sorted_page(c: aiohttp.ClientSession) -> Awaitable[int]:
        return _status(c.get(f"{base}/demos", params={"sort": "-length", "offset": page(), "limit": 50}))

    def by_label(c: aiohttp.ClientSession) -> Awaitable[int]:
        return _status(c.get(f"{base}/demos", params={"label": rng.choice(["good", "okay", "bad"]), "limit": 50}))

    def by_operator(c: aiohttp.ClientSession) -> Awaitable[int]:
        source = f"{rng.choice(LEVELS)}_operator_{rng.choice((1, 2))}"
        return _status(c.get(f"{base}/demos", params={"filter_key": source, "offset": rng.randrange(0, 50),
                                                      "limit": 50}))

    def put_label(c: aiohttp.ClientSession) -> Awaitable[int]:
        return _status(c.put(f"{base}/demos/demo_{rng.randrange(demos)}/label",
                             json={"label": rng.choice(["good", "okay", "bad"])}))

    def counts(c: aiohttp.ClientSession) -> Awaitable[int]:
        return _status(c.get(f"{base}/label-counts"))

    def job_status(c: aiohttp.ClientSession) -> Awaitable[int]:
        return _status(c.get(f"/api/v1/jobs/{job_id}"))

    def ranking_page(c: aiohttp.ClientSession) -> Awaitable[int]:
        return _status(c.get(f"/api/v1/jobs/{job_id}/ranking", params={"offset": rng.randrange(0, max(1, ranked - 50)),
                                                                      "limit": 50}))

    mix: list[tuple[str, float, Send]] = [
        ("demo page, sorted by length", 0.3, sorted_page), ("demo page, filtered by label", 0.15, by_label),
        ("demo page, filtered by operator", 0.15, by_operator), ("label PUT", 0.2, put_label),
        ("label counts", 0.1, counts), ("job status", 0.1, job_status)]
    if ranked:
        mix = [(kind, share * 0.9, send) for kind, share, send in mix] + [("ranking page", 0.1, ranking_page)]
    return mix


async def open_loop(url: str, token: str, mix: list[tuple[str, float, Send]], rate: float, seconds: float, max_in_flight: int,
                    rng: random.Random) -> Timings:
    """Send rate x seconds requests at their scheduled times, whatever the answers; latency from the schedule."""
    if not url.startswith("http://127.0.0.1:"):
        raise SystemExit("the load generator only drives a server on loopback")
    timings = Timings()
    kinds = [kind for kind, _, _ in mix]
    shares = [share for _, share, _ in mix]
    send_of = {kind: send for kind, _, send in mix}
    import aiohttp

    in_flight = 0
    connector = aiohttp.TCPConnector(limit=max_in_flight)
    async with aiohttp.ClientSession(url, headers={"Authorization": f"Bearer {token}"}, connector=connector,
                                     timeout=aiohttp.ClientTimeout(total=30)) as client:
        async def one(kind: str, scheduled: float) -> None:
            nonlocal in_flight
            try:
                status = await send_of[kind](client)
                if status >= 400:
                    timings.fail(kind, f"HTTP {status}")
                else:
                    timings.add(kind, (time.perf_counter() - scheduled) * 1000)
            except (TimeoutError, aiohttp.ClientError) as exc:
                timings.fail(kind, type(exc).__name__)
            finally:
                in_flight -= 1

        tasks = []
        busy_before, client_before = busy_cpu_seconds(), time.process_time()
        start = time.perf_counter()
        for i in range(int(rate * seconds)):
            scheduled = start + i / rate
            delay = scheduled - time.perf_counter()
            if delay > 0:
                await asyncio.sleep(delay)
            if in_flight >= max_in_flight:
                timings.dropped += 1
                continue
            in_flight += 1
            tasks.append(asyncio.create_task(one(rng.choices(kinds, shares)[0], scheduled)))
        await asyncio.gather(*tasks)
    timings.busy_cpu_s = busy_cpu_seconds() - busy_before
    timings.client_cpu_s = time.process_time() - client_before
    return timings


def busy_cpu_seconds() -> float:
    """CPU seconds every core of the machine has spent busy since boot (/proc/stat: all but idle and iowait)."""
    fields = [int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    return (sum(fields) - fields[3] - fields[4]) / os.sysconf("SC_CLK_TCK")


def process_tree(pid: int) -> list[int]:
    """A process and everything it started, from /proc (empty once it has ended)."""
    try:
        children = [int(c) for task in Path(f"/proc/{pid}/task").iterdir()
                    for c in (task / "children").read_text().split()]
    except OSError:  # it ended between two reads
        return []
    return [pid] + [p for c in children for p in process_tree(c)]


def cpu_seconds(pids: list[int]) -> float:
    """User and system CPU seconds these processes have spent so far (/proc/PID/stat, fields 14 and 15)."""
    total = 0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += int(fields[11]) + int(fields[12])
    return total / os.sysconf("SC_CLK_TCK")


def postgres_pids() -> list[int]:
    """The local PostgreSQL server's processes (its backends serve the API's pooled connections)."""
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if (entry / "comm").read_text().strip() == "postgres":
                    pids.append(int(entry.name))
            except OSError:
                continue
    return pids


@dataclass
class RequestCost:
    """One kind of request sent one after another: the server's CPU (and the database server's) per request."""

    n: int
    server_ms: float
    database_ms: float
    wall_ms: list[float]


def per_request_cost(url: str, token: str, mix: list[tuple[str, float, Send]], server_pid: int, n: int,
                     with_postgres: bool) -> dict[str, RequestCost]:
    """Each kind of the mix `n` times, each request after the one before has answered: the CPU seconds the
    server's processes (and PostgreSQL's) spent, divided by `n`. CPU time, not wall time, so it hardly moves
    with what else the machine is doing, and two versions compare on it where latency under load does not."""

    import aiohttp

    async def answered(send: Send, c: aiohttp.ClientSession, kind: str) -> None:
        status = await send(c)
        if status >= 400:
            raise SystemExit(f"{kind} answered HTTP {status}")

    async def run() -> dict[str, RequestCost]:
        costs = {}
        async with aiohttp.ClientSession(url, headers={"Authorization": f"Bearer {token}"},
                                         timeout=aiohttp.ClientTimeout(total=30)) as c:
            for kind, _, send in mix:
                for _ in range(max(5, n // 10)):  # warm: pooled connections, caches, the first plan
                    await answered(send, c, kind)
                server, database = process_tree(server_pid), postgres_pids() if with_postgres else []
                server_before, database_before = cpu_seconds(server), cpu_seconds(database)
                wall = []
                for _ in range(n):
                    started = time.perf_counter()
                    await answered(send, c, kind)
                    wall.append((time.perf_counter() - started) * 1000)
                costs[kind] = RequestCost(n, (cpu_seconds(server) - server_before) * 1000 / n,
                                          (cpu_seconds(database) - database_before) * 1000 / n, wall)
        return costs

    return asyncio.run(run())


class TreeMemory:
    """The peak resident memory of a process and everything it started, summed, sampled twice a second (the
    worker's jobs run in processes of their own, so no single VmHWM holds it)."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self.peak = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()

    def rss(self) -> int:
        total = 0
        for pid in process_tree(self.pid):
            try:
                total += int(Path(f"/proc/{pid}/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE")
            except OSError:
                continue
        return total

    def _sample(self) -> None:
        while not self._stop.wait(0.5):
            self.peak = max(self.peak, self.rss())

    def stop(self) -> int:
        self._stop.set()
        self._thread.join()
        return self.peak


def wait_for_job(client: httpx.Client, job_id: int, done: Callable[[dict], bool], timeout: float) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        job = client.get(f"/api/v1/jobs/{job_id}").json()
        if done(job):
            return job
        time.sleep(0.5)
    raise SystemExit(f"job {job_id} did not get there in {timeout:.0f} s: {job['status']}, {job['message']}")


def measure(database: str, data_dir: Path, env: dict[str, str], dataset: Path, args: argparse.Namespace) -> dict:
    """Upload, label, train and rank with the load beside the training, then the load alone."""
    from upload_service import Service  # bench/ is on the path when this runs as a script

    def peak_rss_mib(service: Service) -> float:
        return service.rss_bytes()[1] / 2**20

    demos = int(dataset.stem.split("_")[-1])
    # The embedded worker trains the job; the ranking's automatic recording (a job of its own) is left out.
    service = Service(data_dir, {**env, "DISCERN_RECORD_RANKINGS": "false",
                                 "DISCERN_WORKER_NICE": str(args.worker_nice),
                                 "DISCERN_API_PROCESSES": str(args.api_processes)}, worker=True,
                      cwd=args.checkout)
    client = httpx.Client(base_url=service.url, headers={"Authorization": f"Bearer {service.token}"}, timeout=600)
    rng = random.Random(0)
    try:
        before = peak_rss_mib(service)
        seconds, status = service.upload(dataset, "raw")
        if status != "201":
            raise SystemExit(f"upload of {dataset.name} answered {status}")
        uploaded = client.get("/api/v1/datasets").json()[0]
        after_upload = peak_rss_mib(service)

        labels: list[float] = []
        for i in range(min(args.labels, demos // 2)):  # the other half is there to rank
            started = time.perf_counter()
            client.put(f"/api/v1/datasets/{uploaded['id']}/demos/demo_{i}/label",
                       json={"label": rng.choice(["good", "okay", "bad"])}).raise_for_status()
            labels.append((time.perf_counter() - started) * 1000)
        memory = TreeMemory(service.process.pid)
        job = client.post("/api/v1/jobs", json={"dataset_id": uploaded["id"], "hyperparameters": args.train})
        job.raise_for_status()
        job_id = job.json()["id"]
        wait_for_job(client, job_id, lambda j: j["status"] != "queued", timeout=120)
        beside = asyncio.run(open_loop(service.url, service.token, request_mix(uploaded["id"], demos, job_id, rng),
                                       args.beside_rate, args.seconds, args.max_in_flight, rng))
        trained = wait_for_job(client, job_id, lambda j: j["status"] in ("succeeded", "failed", "cancelled"),
                               timeout=3600)
        if trained["status"] != "succeeded":
            raise SystemExit(f"the training job {trained['status']}: {trained['error']}")
        training_peak = memory.stop()
        mix = request_mix(uploaded["id"], demos, job_id, rng, ranked=trained["demos_to_rank"])
        idle = {rate: asyncio.run(open_loop(service.url, service.token, mix, rate, args.seconds, args.max_in_flight,
                                            rng)) for rate in args.rate}
        cost = per_request_cost(service.url, service.token, mix, service.process.pid, args.per_request,
                                database == "postgresql") if args.per_request else {}
        metrics = trained["metrics"]
        return {"database": database, "demos": demos, "upload_s": seconds, "rss_before": before, "cost": cost,
                "rss_after_upload": after_upload, "rss_peak": peak_rss_mib(service), "labels_ms": labels,
                "idle": idle, "beside": beside,
                "beside_offered": int(args.beside_rate * args.seconds), "labelled": len(labels),
                "ranked": trained["demos_to_rank"], "fit_s": metrics["fit_seconds"],
                "score_s": metrics["score_seconds"],
                "job_s": (_time(trained["finished_at"]) - _time(trained["started_at"])),
                "training_peak_mib": training_peak / 2**20}
    finally:
        client.close()
        service.stop()


def _time(stamp: str) -> float:
    from datetime import datetime

    return datetime.fromisoformat(stamp).timestamp()


def postgres_env(url: str, schema: str) -> dict[str, str]:
    with_schema = sa.make_url(url).update_query_dict({"options": f"-csearch_path={schema}"})
    return {"DISCERN_DATABASE_URL": with_schema.render_as_string(hide_password=False),
            "DISCERN_AUTO_MIGRATE": "true"}


def _load_rows(database: str, demos: int, t: Timings, offered: int, phase: str) -> list[str]:
    lines = [f"| {database} | {demos} | {phase} | {kind} | {len(values)} | {percentile(values, 0.5):.1f} | "
             f"{percentile(values, 0.99):.1f} | {t.errors.get(kind, 0)} |" for kind, values in t.ms.items()]
    why = ", ".join(f"{n} {w}" for w, n in sorted(t.why.items())) or "none"
    lines.append(f"| {database} | {demos} | {phase} | all: {t.answered} of {offered} answered, {t.dropped} dropped; "
                 f"failures: {why}; {t.cpu_ms_per_request:.2f} ms of CPU a request, {t.client_cpu_ms_per_request:.2f} "
                 f"of them the load generator's | | | | {sum(t.errors.values())} |")
    return lines


def markdown(rows: list[dict], args: argparse.Namespace, source: Path) -> str:
    train = json.dumps(args.train) if args.train else "the defaults"
    fmt = "{:g}".format
    rates = ", ".join(map(fmt, args.rate))
    lines = [
        (f"# API under load ({rates} requests a second alone, {args.beside_rate:g} beside a training, "
         f"{args.seconds:g} s each, open loop, loopback)"),
        "",
        (f"`python bench/api_load.py --demos {' '.join(map(str, args.demos))} --rate {' '.join(map(fmt, args.rate))} "
         f"--beside-rate {args.beside_rate:g} --seconds {args.seconds:g} --databases {' '.join(args.databases)}"
         f"{f' --worker-nice {args.worker_nice}' if args.worker_nice != 10 else ''}"
         f"{f' --api-processes {args.api_processes}' if args.api_processes != 1 else ''}"
         f"{f' --checkout {args.checkout}' if args.checkout else ''}"
         f"{f' --per-request {args.per_request}' if args.per_request != 200 else ''}`; datasets copied with "
         f"noise from {source.name}; `discern serve` answering from {args.api_processes} process"
         f"{'es' if args.api_processes > 1 else ''}, with its embedded worker at nice {args.worker_nice}. First "
         f"{args.labels} demos (at most half) are labelled, one PUT at a time; a train job ({train}) ranks the "
         "rest while the load runs beside it (phase *training*); once it has succeeded the load runs alone "
         "(phase *idle*), ranking pages added. Latency from each request's scheduled time."),
        "",
        "| database | demos | phase | request | n | p50 ms | p99 ms | errors |",
        "| --- | ---: | --- | --- | ---: | ---: | ---: | ---: |",
    ]
    for row in rows:
        lines += _load_rows(row["database"], row["demos"], row["beside"], row["beside_offered"], "training")
        for rate, timings in row["idle"].items():
            lines += _load_rows(row["database"], row["demos"], timings, int(rate * args.seconds), f"idle, {rate:g}/s")
    lines += ["", ("| database | demos | upload and index s | server RSS before MiB | after upload MiB | "
                   "peak MiB | label PUT, one at a time: p50 ms | p99 ms | labelled | ranked | job s | fit s | "
                   "score s | peak MiB while training (server and worker) |"),
              "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for row in rows:
        labels = row["labels_ms"]
        lines.append(f"| {row['database']} | {row['demos']} | {row['upload_s']:.1f} | {row['rss_before']:.0f} | "
                     f"{row['rss_after_upload']:.0f} | {row['rss_peak']:.0f} | {statistics.median(labels):.1f} | "
                     f"{percentile(labels, 0.99):.1f} | {row['labelled']} | {row['ranked']} | {row['job_s']:.0f} | "
                     f"{row['fit_s']:.0f} | {row['score_s']:.1f} | {row['training_peak_mib']:.0f} |")
    if any(row["cost"] for row in rows):
        lines += ["", (f"CPU per request, each kind sent {args.per_request} times one after another once the load "
                       "is done (the server's processes, its idle worker included; PostgreSQL's processes):"), "",
                  "| database | demos | request | server CPU ms | PostgreSQL CPU ms | p50 ms |",
                  "| --- | ---: | --- | ---: | ---: | ---: |"]
        for row in rows:
            for kind, cost in row["cost"].items():
                database_ms = f"{cost.database_ms:.2f}" if row["database"] == "postgresql" else ""
                lines.append(f"| {row['database']} | {row['demos']} | {kind} | {cost.server_ms:.2f} | {database_ms} | "
                             f"{statistics.median(cost.wall_ms):.1f} |")
    return "\n".join(lines) + "\n"


def plot(rows: list[dict], out: Path) -> None:
    """How time and memory grow with the number of demos, one line per database (matplotlib: the bench extra)."""
    try:
        import matplotlib
    except ImportError:
        print("no plot: pip install -e '.[bench]' for matplotlib")
        return
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("upload and index, s", lambda r: r["upload_s"]), ("train and rank job, s", lambda r: r["job_s"]),
              ("peak MiB while training", lambda r: r["training_peak_mib"]),
              ("demo page p99 ms, idle, lowest rate",
               lambda r: percentile(r["idle"][min(r["idle"])].ms.get("demo page, sorted by length", [float("nan")]),
                                    0.99) if r["idle"] else float("nan"))]
    figure, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 3.2), constrained_layout=True)
    for axis, (title, value) in zip(axes, panels):
        for database in sorted({r["database"] for r in rows}):
            mine = sorted((r for r in rows if r["database"] == database), key=lambda r: r["demos"])
            axis.plot([r["demos"] for r in mine], [value(r) for r in mine], marker="o", label=database)
        axis.set_xscale("log")
        axis.set_xlabel("demos in the dataset")
        axis.set_title(title)
        axis.set_ylim(bottom=0)
    axes[0].legend()
    figure.savefig(out, dpi=100)
    print(f"wrote {out}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--demos", type=int, nargs="+", default=[1000, 10000])
    parser.add_argument("--rate", type=float, nargs="*", default=[50.0, 100.0, 200.0],
                        help="requests a second once the job is done, one run of --seconds each")
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--beside-rate", type=float, default=50.0, help="requests a second while the job trains")
    parser.add_argument("--labels", type=int, default=1000, help="demos labelled one PUT at a time before the load")
    parser.add_argument("--train", type=json.loads, default={}, help="the train job's hyperparameters, as JSON")
    parser.add_argument("--worker-nice", type=int, default=10, help="DISCERN_WORKER_NICE of the embedded worker")
    parser.add_argument("--api-processes", type=int, default=1, help="DISCERN_API_PROCESSES of the server")
    parser.add_argument("--plot", type=Path, default=HERE.parent / "docs" / "api_scale.png")
    parser.add_argument("--out", type=Path, default=RESULTS / "api_load.md", help="where the tables go")
    parser.add_argument("--max-in-flight", type=int, default=64)
    parser.add_argument("--per-request", type=int, default=200,
                        help="each kind of request sent this many times one after another, for its CPU cost (0: none)")
    parser.add_argument("--databases", nargs="+", choices=("sqlite", "postgresql"), default=["sqlite", "postgresql"])
    parser.add_argument("--source", type=Path, default=DEFAULT_SOURCE)
    parser.add_argument("--checkout", type=Path, default=None,
                        help="serve another checkout's server (e.g. a `git worktree` of an older commit), to compare "
                             "it with this one on the same machine")
    parser.add_argument("--data-dir", type=Path, default=HERE / "data" / "api_load")
    parser.add_argument("--pg-url", default=os.environ.get("DISCERN_TEST_POSTGRES_URL",
                                                           "postgresql+psycopg://postgres@127.0.0.1:5432/test"))
    args = parser.parse_args()
    from upload_service import require_curl

    require_curl()
    if not args.source.exists():
        raise SystemExit(f"{args.source} is missing: discern sim generate --task lift --per-operator 50 --seed 0 "
                         f"--out {args.source}")
    args.data_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for demos in args.demos:
        started = time.perf_counter()
        dataset = copied_dataset(args.source, args.data_dir / f"copied_{demos}.hdf5", demos)
        print(f"{dataset.name}: {dataset.stat().st_size / 2**20:.0f} MiB, made in {time.perf_counter() - started:.0f} s",
              flush=True)
        for database in args.databases:
            with tempfile.TemporaryDirectory(prefix="discern-load-") as tmp:
                if database == "sqlite":
                    rows.append(measure(database, Path(tmp), {}, dataset, args))
                else:
                    schema = f"discern_load_{secrets.token_hex(4)}"
                    admin = sa.create_engine(args.pg_url)
                    with admin.begin() as connection:
                        connection.execute(sa.text(f'CREATE SCHEMA "{schema}"'))
                    try:
                        rows.append(measure(database, Path(tmp), postgres_env(args.pg_url, schema), dataset, args))
                    finally:
                        with admin.begin() as connection:
                            connection.execute(sa.text(f'DROP SCHEMA "{schema}" CASCADE'))
                        admin.dispose()
            print(markdown(rows[-1:], args, args.source), flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(markdown(rows, args, args.source))
    print(markdown(rows, args, args.source))
    if len({r["demos"] for r in rows}) > 1:
        plot(rows, args.plot)


if __name__ == "__main__":
    main()
