"""bench/api_load.py's datasets and figures: copies keep each original's filter keys and length, differ from it
by a little noise only, and the percentiles are of the sorted values."""

from __future__ import annotations

import asyncio
import os
import random
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from bench.api_load import (
    Timings,
    _status,
    busy_cpu_seconds,
    copied_dataset,
    cpu_seconds,
    open_loop,
    percentile,
    process_tree,
)
from tests.api.conftest import write_demo_file
from worker.demofile import DemoFile


def test_copies_keep_their_originals_keys_and_length_and_differ_by_a_little_noise(tmp_path: Path) -> None:
    source = write_demo_file(tmp_path / "source.hdf5", n_demos=6, seed=3)
    copied = copied_dataset(source, tmp_path / "copied_14.hdf5", 14)
    with DemoFile(source) as src, DemoFile(copied) as out:
        assert out.demo_names == [f"demo_{i}" for i in range(14)]
        for i, name in enumerate(out.demo_names):
            original = src.demo_names[i % 6]
            assert out.length(name) == src.length(original)
            for key in ("better", "okay", "worse", "better_operator_1", "worse_operator_2"):
                assert (name in out.mask(key)) == (original in src.mask(key)), (name, key)
            before, after = src.obs(original, "robot0_eef_pos"), out.obs(name, "robot0_eef_pos")
            assert not np.array_equal(before, after)
            np.testing.assert_allclose(after, before, rtol=0, atol=0.01 * np.nanmax(np.abs(before)))  # NaN stays NaN
        assert not np.array_equal(out.actions("demo_0"), out.actions("demo_6"))  # two copies of one demo differ
    assert copied_dataset(source, copied, 14) == copied  # made once


def test_percentiles_are_of_the_sorted_values() -> None:
    values = [5.0, 1.0, 3.0, 2.0, 4.0]
    assert percentile(values, 0.5) == 3.0
    assert percentile(values, 0.99) == 5.0
    assert percentile(values, 0.0) == 1.0


def test_the_cpu_figure_is_the_machines_busy_time_per_answered_request() -> None:
    before = busy_cpu_seconds()
    started = time.process_time()
    while time.process_time() - started < 0.3:  # this process alone keeps a core busy
        pass
    assert busy_cpu_seconds() - before >= 0.25
    timings = Timings(ms={"a": [1.0, 2.0], "b": [3.0]}, dropped=5, busy_cpu_s=0.03)
    assert timings.answered == 3
    assert timings.cpu_ms_per_request == pytest.approx(10.0)  # dropped requests cost nothing and count nothing


def test_the_per_request_cost_counts_the_cpu_of_the_server_and_what_it_started() -> None:
    busy_then_sleep = "import time\nt = time.process_time()\nwhile time.process_time() - t < 0.4: pass\ntime.sleep(30)"
    child = subprocess.Popen([sys.executable, "-c", busy_then_sleep])
    try:
        tree = process_tree(os.getpid())
        assert tree[0] == os.getpid() and child.pid in tree
        deadline = time.monotonic() + 20
        while cpu_seconds([child.pid]) < 0.35 and time.monotonic() < deadline:
            time.sleep(0.05)
        spent = cpu_seconds([child.pid])
        assert 0.35 <= spent < 0.6  # the child's busy loop, not this process's time
        assert cpu_seconds(tree) >= spent
    finally:
        child.kill()
        child.wait()
    assert process_tree(child.pid) == [] and cpu_seconds([child.pid]) == 0.0  # gone: nothing, no error


async def _tiny_app(scope, receive, send) -> None:
    """401 without the bearer token `secret`; with it, 200 for /ok after 20 ms and 404 for anything else."""
    if scope["type"] != "http":
        return
    signed = dict(scope["headers"]).get(b"authorization") == b"Bearer secret"
    ok = scope["path"] == "/ok"
    if ok:
        await asyncio.sleep(0.02)
    body = b"{}"
    await send({"type": "http.response.start", "status": (200 if ok else 404) if signed else 401,
                "headers": [(b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})


@pytest.fixture
def tiny_server():
    import uvicorn

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(_tiny_app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started and time.monotonic() < deadline:
        time.sleep(0.02)
    yield f"http://127.0.0.1:{port}"
    server.should_exit = True
    thread.join(10)


def test_the_load_generator_sends_at_its_rate_counts_latency_from_the_schedule_and_names_failures(tiny_server):
    """What the load's rows rest on: every scheduled request is sent with the token, answers count their latency
    from their scheduled time (at least the server's 20 ms), refusals are failures by status, and the client's own
    CPU is part of the machine's."""
    mix = [("ok", 0.5, lambda c: _status(c.get("/ok"))), ("missing", 0.5, lambda c: _status(c.get("/missing")))]
    started = time.perf_counter()
    timings = asyncio.run(open_loop(tiny_server, "secret", mix, rate=40, seconds=1.0, max_in_flight=8,
                                    rng=random.Random(0)))
    assert time.perf_counter() - started >= 0.95  # sent over the second, not all at once
    assert timings.answered + sum(timings.errors.values()) + timings.dropped == 40
    assert timings.dropped == 0 and timings.answered > 5 and timings.errors["missing"] > 5
    assert timings.why == {"HTTP 404": timings.errors["missing"]}
    assert min(timings.ms["ok"]) >= 20
    assert 0 < timings.client_cpu_s <= timings.busy_cpu_s


def test_the_load_generator_drives_loopback_only() -> None:
    with pytest.raises(SystemExit, match="loopback"):
        asyncio.run(open_loop("http://example.com", "t", [], rate=1, seconds=1, max_in_flight=1,
                              rng=random.Random(0)))
