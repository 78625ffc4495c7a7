"""The Rerun web viewer, served by Discern itself at `/rerun/`, of exactly the installed rerun-sdk's build.

The viewer's files (an index page, its JS and a ~40 MB wasm) live inside the `rerun` binary that rerun-sdk
ships, which serves them with `rerun --serve-web`. Keeping a second server running and proxying it would add a
process to supervise and a port per API replica; instead, the first request for the viewer starts that server
once, copies its files into the data directory (under the SDK's version) and stops it. From then on they are
plain static files on Discern's own origin, so the viewer fetches recordings without any CORS setup.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import tempfile
import threading
import time
import urllib.error
import urllib.request
from importlib.metadata import version
from pathlib import Path

from fastapi import APIRouter, Request
from fastapi.responses import FileResponse, RedirectResponse

from server.errors import NotFound, ServiceUnavailable

FILES = {
    "index.html": "text/html; charset=utf-8",
    "re_viewer.js": "text/javascript; charset=utf-8",
    "re_viewer_bg.wasm": "application/wasm",
    "sw.js": "text/javascript; charset=utf-8",
    "favicon.ico": "image/x-icon",
    "apple-touch-icon.png": "image/png",
}
START_SECONDS = 60.0


class ViewerUnavailable(RuntimeError):
    """The rerun binary could not be run or did not serve its viewer."""


def rerun_binary() -> Path:
    """The binary inside rerun-sdk's `rerun_cli` package (the `rerun` script only wraps it)."""
    import rerun_cli

    return Path(rerun_cli.__file__).parent / "rerun"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _fetch(url: str) -> bytes:
    with urllib.request.urlopen(url, timeout=60) as response:
        return response.read()


def _copy_from_binary(target: Path) -> None:
    port = _free_port()
    command = [str(rerun_binary()), "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(port),
               "--port", str(_free_port())]
    try:
        process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    except OSError as exc:
        raise ViewerUnavailable(f"cannot run {command[0]}: {exc}") from exc
    try:
        deadline = time.monotonic() + START_SECONDS
        while True:
            try:
                _fetch(f"http://127.0.0.1:{port}/")
                break
            except (urllib.error.URLError, OSError):
                if process.poll() is not None:
                    error = process.stderr.read().decode(errors="replace")[-500:] if process.stderr else ""
                    raise ViewerUnavailable(f"`rerun --serve-web` exited with code {process.returncode}: "
                                            f"{error}") from None
                if time.monotonic() > deadline:
                    raise ViewerUnavailable(f"`rerun --serve-web` did not answer in {START_SECONDS:g} s") from None
                time.sleep(0.2)
        for name in FILES:
            (target / name).write_bytes(_fetch(f"http://127.0.0.1:{port}/{name}"))
    finally:
        process.kill()
        process.wait()


class ViewerFiles:
    """The viewer's files in `root/<rerun-sdk version>/`, copied out of the binary on first use."""

    def __init__(self, root: Path) -> None:
        self.directory = root / version("rerun-sdk")
        self._lock = threading.Lock()

    def path(self, name: str) -> Path:
        if name not in FILES:
            raise NotFound(f"the Rerun viewer has no file {name!r}")
        if not (self.directory / "index.html").exists():
            with self._lock:
                if not (self.directory / "index.html").exists():
                    self._extract()
        return self.directory / name

    def _extract(self) -> None:
        self.directory.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=".viewer-", dir=self.directory.parent))
        try:
            _copy_from_binary(staging)
            try:
                staging.rename(self.directory)  # atomic; another process may have won the race
            except OSError:
                if not (self.directory / "index.html").exists():
                    raise
        except ViewerUnavailable as exc:
            raise ServiceUnavailable(f"the Rerun web viewer is unavailable: {exc}") from exc
        finally:
            shutil.rmtree(staging, ignore_errors=True)


def viewer_router(files: ViewerFiles) -> APIRouter:
    """`/rerun/` and its files; open `/rerun/?url=<recording URL>` to load a recording."""
    router = APIRouter(prefix="/rerun", include_in_schema=False)

    @router.get("")
    def viewer_root(request: Request) -> RedirectResponse:
        query = f"?{request.url.query}" if request.url.query else ""
        return RedirectResponse(f"/rerun/{query}", status_code=308)

    @router.get("/")
    def viewer_index() -> FileResponse:
        return FileResponse(files.path("index.html"), media_type=FILES["index.html"],
                            headers={"Cache-Control": "no-cache"})

    @router.get("/{name}")
    def viewer_file(name: str) -> FileResponse:
        return FileResponse(files.path(name), media_type=FILES[name],
                            headers={"Cache-Control": "public, max-age=86400"})

    return router
