"""`discern serve` for real: uvicorn on a socket, the embedded default, the first-run sign-in URL, a
streamed upload, and a client that hangs up halfway through one."""

from __future__ import annotations

import hashlib
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest

from worker.demofile import DemoWriter


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    def __init__(self, data_dir: Path, extra_env: dict[str, str] | None = None) -> None:
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        env = {k: v for k, v in os.environ.items() if not k.startswith("DISCERN_")}
        env.update(DISCERN_DATA_DIR=str(data_dir), DISCERN_PORT=str(self.port), **(extra_env or {}))
        self.process = subprocess.Popen([sys.executable, "-m", "server.cli", "serve"], env=env, text=True,
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        self.stdout: queue.Queue[str] = queue.Queue()
        self.stderr: list[str] = []
        threading.Thread(target=self._pump, args=(self.process.stdout, self.stdout.put), daemon=True).start()
        threading.Thread(target=self._pump, args=(self.process.stderr, self.stderr.append), daemon=True).start()

    @staticmethod
    def _pump(stream, sink) -> None:  # type: ignore[no-untyped-def]
        for line in stream:
            sink(line)

    def wait_ready(self, timeout: float = 60) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            assert self.process.poll() is None, "".join(self.stderr)
            try:
                if httpx.get(f"{self.url}/api/v1/health", timeout=1).status_code == 200:
                    return
            except httpx.HTTPError:
                time.sleep(0.1)
        raise AssertionError(f"server did not come up: {''.join(self.stderr)}")

    def stdout_lines(self) -> list[str]:
        lines = []
        while not self.stdout.empty():
            lines.append(self.stdout.get())
        return lines

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()


@pytest.fixture
def data_dir(tmp_path: Path) -> Path:
    return tmp_path / "data"


@pytest.fixture
def server(data_dir: Path) -> Iterator[Server]:
    server = Server(data_dir)
    try:
        server.wait_ready()
        yield server
    finally:
        server.stop()


def _abort_upload(url: str, token: str, data: bytes) -> None:
    """Announce the whole file, send half of it, hang up."""
    host, port = url.removeprefix("http://").split(":")
    with socket.create_connection((host, int(port))) as s:
        head = (f"POST /api/v1/datasets?name=aborted.hdf5 HTTP/1.1\r\nHost: {host}\r\n"
                f"Authorization: Bearer {token}\r\nContent-Type: application/x-hdf5\r\n"
                f"Content-Length: {len(data)}\r\n\r\n")
        s.sendall(head.encode() + data[: len(data) // 2])
        time.sleep(0.3)  # let the server write some of it to its staging file


def write_image_file(path: Path, demos: int, steps: int) -> Path:
    """A valid robomimic file of incompressible camera frames, demos * steps * 21 KiB."""
    rng = np.random.default_rng(0)
    with DemoWriter(path, {"env_name": "Lift", "type": 1, "env_kwargs": {}}, compression=None) as writer:
        for _ in range(demos):
            writer.add_demo({"agentview_image": rng.integers(0, 256, size=(steps, 84, 84, 3), dtype=np.uint8),
                             "robot0_eef_pos": rng.normal(size=(steps, 3))}, rng.uniform(-1, 1, size=(steps, 7)))
    return path


def test_serve_end_to_end(server: Server, data_dir: Path, demo_file: Path, other_demo_file: Path) -> None:
    lines = server.stdout_lines()
    sign_in = [line for line in lines if line.startswith("Sign in: ")]
    assert len(sign_in) == 1, lines
    match = re.fullmatch(rf"Sign in: {re.escape(server.url)}/#token=(dsc_\S+)\n", sign_in[0])
    assert match, sign_in
    headers = {"Authorization": f"Bearer {match.group(1)}"}
    client = httpx.Client(base_url=server.url, headers=headers, timeout=30)
    assert client.get("/api/v1/me").json() == {"name": "admin", "role": "admin"}
    assert (data_dir / "discern.db").is_file()  # embedded default, migrated at start
    assert httpx.get(f"{server.url}/api/v1/datasets").status_code == 401

    # A streamed raw upload: chunked, straight from the file.
    def chunks() -> Iterator[bytes]:
        with open(demo_file, "rb") as f:
            while chunk := f.read(64 * 1024):
                yield chunk

    response = client.post("/api/v1/datasets", params={"name": "streamed"}, content=chunks(),
                           headers={"Content-Type": "application/x-hdf5"})
    assert response.status_code == 201, response.text
    assert response.json()["num_demos"] == 12

    blobs = sorted(p.name for p in (data_dir / "blobs").rglob("*") if p.is_file())
    _abort_upload(server.url, match.group(1), other_demo_file.read_bytes())
    deadline = time.monotonic() + 20
    while any((data_dir / "uploads").glob("*")) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert list((data_dir / "uploads").glob("*")) == []
    assert [d["name"] for d in client.get("/api/v1/datasets").json()] == ["streamed"]
    assert sorted(p.name for p in (data_dir / "blobs").rglob("*") if p.is_file()) == blobs

    # Multipart from a file object, and the OpenAPI documentation.
    with open(other_demo_file, "rb") as f:
        response = client.post("/api/v1/datasets", files={"file": ("other.hdf5", f, "application/x-hdf5")})
    assert response.status_code == 201, response.text
    assert client.get("/docs").status_code == 200
    assert "/api/v1/datasets" in client.get("/openapi.json").json()["paths"]

    # A file of many receive batches and writeback ranges keeps every byte, and both ways of sending it hash
    # the same: the multipart copy is found to be the raw one.
    big = write_image_file(data_dir.parent / "big.hdf5", demos=8, steps=250)
    assert big.stat().st_size > 40 * 2**20
    with open(big, "rb") as f:
        response = client.post("/api/v1/datasets", params={"name": "big"}, content=iter(lambda: f.read(1 << 16), b""),
                               headers={"Content-Type": "application/x-hdf5"})
    assert response.status_code == 201, response.text
    dataset = response.json()
    assert dataset["sha256"] == hashlib.sha256(big.read_bytes()).hexdigest()
    assert dataset["num_demos"] == 8
    stored = [p for p in (data_dir / "blobs").rglob("*") if p.is_file() and p.name not in blobs]
    assert [p.read_bytes() == big.read_bytes() for p in stored if p.stat().st_size == big.stat().st_size] == [True]
    with open(big, "rb") as f:
        again_multipart = client.post("/api/v1/datasets", files={"file": ("big.hdf5", f, "application/x-hdf5")})
    assert again_multipart.status_code == 200, again_multipart.text
    assert again_multipart.json()["id"] == dataset["id"]
    client.delete(f"/api/v1/datasets/{dataset['id']}").raise_for_status()

    # A second start on the same data: no new admin token, the first still works, the data is there.
    server.stop()
    again = Server(data_dir)
    try:
        again.wait_ready()
        assert not any(line.startswith("Sign in: ") for line in again.stdout_lines())
        datasets = httpx.get(f"{again.url}/api/v1/datasets", headers=headers).json()
        assert [d["name"] for d in datasets] == ["streamed", "other.hdf5"]
    finally:
        again.stop()


def _children(pid: int) -> list[int]:
    found = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        found += [int(c) for c in (task / "children").read_text().split()]
    return found


def test_serve_answers_from_several_processes_and_stops_them_all(data_dir: Path, demo_file: Path) -> None:
    """DISCERN_API_PROCESSES=2: two processes answer on one port (the embedded worker beside them), what one
    writes the other reads, and SIGINT ends every one of them."""
    server = Server(data_dir, {"DISCERN_API_PROCESSES": "2", "DISCERN_SERVE_WORKER": "false"})
    try:
        server.wait_ready()
        lines = server.stdout_lines()
        token = next(line.split("#token=")[1].strip() for line in lines if line.startswith("Sign in: "))
        assert "2 API processes answer requests" in "".join(server.stderr)
        client = httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {token}"}, timeout=30)
        with open(demo_file, "rb") as f:
            dataset = client.post("/api/v1/datasets", params={"name": "small"}, content=f.read(),
                                  headers={"Content-Type": "application/x-hdf5"}).json()
        url = f"/api/v1/datasets/{dataset['id']}/demos"
        # Fresh connections, so the kernel hands them to either process.
        for n in range(12):
            label = ("good", "okay", "bad")[n % 3]
            with httpx.Client(base_url=server.url, headers=client.headers, timeout=30) as fresh:
                assert fresh.put(f"{url}/demo_{n}/label", json={"label": label}).status_code == 200
            with httpx.Client(base_url=server.url, headers=client.headers, timeout=30) as fresh:
                assert fresh.get(f"{url}/demo_{n}").json()["label"] == label
        started = set(re.findall(r"Started server process \[(\d+)\]", "".join(server.stderr)))
        assert len(started) == 2 and {int(p) for p in started} <= set(_children(server.process.pid))
    finally:
        server.stop()
    assert server.process.returncode == 0, "".join(server.stderr)
    for pid in started:
        assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text()
