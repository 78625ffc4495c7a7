"""Shared by the service benchmarks: a big valid robomimic file, and `discern serve` in a subprocess.

Not a benchmark itself; bench/upload_throughput.py, bench/upload_memory.py and bench/job_latency.py use it.
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from worker.demofile import DemoWriter

STEP_BYTES = 84 * 84 * 3  # one uint8 camera frame per step: incompressible, like real image datasets


def make_big_file(path: Path, size_bytes: int, steps_per_demo: int = 500) -> Path:
    """A valid robomimic file of about size_bytes: random 84x84x3 frames, written demo by demo (flat memory)."""
    if path.exists() and abs(path.stat().st_size - size_bytes) < 0.05 * size_bytes:
        return path
    rng = np.random.default_rng(0)
    demos = max(1, round(size_bytes / (steps_per_demo * STEP_BYTES)))
    with DemoWriter(path, {"env_name": "Bench", "type": 1, "env_kwargs": {}}, compression=None) as writer:
        for _ in range(demos):
            writer.add_demo(
                {"agentview_image": rng.integers(0, 256, size=(steps_per_demo, 84, 84, 3), dtype=np.uint8),
                 "robot0_eef_pos": rng.normal(size=(steps_per_demo, 3))},
                rng.uniform(-1, 1, size=(steps_per_demo, 7)),
            )
        writer.set_mask("better", writer.demo_names[: demos // 2])
    return path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Service:
    """`discern serve` on a fresh data directory; its admin token comes from the first-run sign-in URL."""

    def __init__(self, data_dir: Path, extra_env: dict[str, str] | None = None, *, worker: bool = False,
                 cwd: Path | None = None) -> None:
        """`cwd`: run the server package of that checkout (an older commit, to compare) instead of this one."""
        self.port = _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.data_dir = data_dir
        env = {k: v for k, v in os.environ.items() if not k.startswith("DISCERN_")}
        env.update(DISCERN_DATA_DIR=str(data_dir), DISCERN_PORT=str(self.port), DISCERN_MAX_UPLOAD_BYTES=str(2**40),
                   **(extra_env or {}))
        self.env = env
        command = [sys.executable, "-m", "server.cli", "serve", "--worker" if worker else "--no-worker"]
        self.process = subprocess.Popen(command, env=env, text=True, stdout=subprocess.PIPE,
                                        stderr=subprocess.DEVNULL, cwd=cwd)
        assert self.process.stdout is not None
        self.token = ""
        deadline = time.monotonic() + 120
        for line in self.process.stdout:
            match = re.match(r"Sign in: .*#token=(\S+)", line)
            if match:
                self.token = match.group(1)
                break
            if time.monotonic() > deadline:
                break
        if not self.token:
            self.stop()
            raise RuntimeError("discern serve printed no sign-in URL")
        threading.Thread(target=self.process.stdout.read, daemon=True).start()
        self._wait_ready(deadline)

    def _wait_ready(self, deadline: float) -> None:
        while time.monotonic() < deadline:
            if self.curl(["-o", "/dev/null", "-w", "%{http_code}", f"{self.url}/api/v1/health"],
                         check=False).stdout == "200":
                return
            time.sleep(0.1)
        raise RuntimeError("discern serve did not come up")

    def curl(self, args: list[str], *, check: bool = True) -> subprocess.CompletedProcess[str]:
        """curl as the client: it streams files from disk in C, so the client is not what is measured."""
        return subprocess.run(["curl", "-sS", "-H", f"Authorization: Bearer {self.token}", *args],
                              capture_output=True, text=True, check=check)

    def upload(self, path: Path, mode: str) -> tuple[float, str]:
        """Seconds for one upload (raw or multipart) and the HTTP status, the response fully read."""
        if mode == "raw":
            args = ["-X", "POST", "-T", str(path), "-H", "Content-Type: application/x-hdf5",
                    f"{self.url}/api/v1/datasets?name={path.name}"]
        else:
            args = ["-F", f"file=@{path};type=application/x-hdf5", f"{self.url}/api/v1/datasets"]
        start = time.perf_counter()
        done = self.curl(["-o", "/dev/null", "-w", "%{http_code}", "-H", "Expect:", *args])
        return time.perf_counter() - start, done.stdout

    def delete_all(self) -> None:
        """Remove uploaded datasets, so the next upload of the same bytes is stored again (not deduplicated)."""
        import json

        listed = json.loads(self.curl([f"{self.url}/api/v1/datasets"]).stdout)
        for dataset in listed:
            self.curl(["-X", "DELETE", f"{self.url}/api/v1/datasets/{dataset['id']}"])

    def rss_bytes(self) -> tuple[int, int]:
        """(current, peak) resident set size of the server process."""
        status = Path(f"/proc/{self.process.pid}/status").read_text()
        fields = dict(re.findall(r"^(VmRSS|VmHWM):\s+(\d+) kB", status, re.MULTILINE))
        return int(fields["VmRSS"]) * 1024, int(fields["VmHWM"]) * 1024

    def stop(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()


def require_curl() -> None:
    if shutil.which("curl") is None:
        raise SystemExit("these benchmarks use curl as the HTTP client: apt-get install curl")
