"""The whole path "Open in Rerun" takes, in a real browser: Discern's own `/rerun/` viewer fetches a job's
per-demo recording from the API with the token in the query, and draws the score plot.

Debian's chromium driven by Playwright (never a downloaded browser). The viewer draws with WebGL, which
headless chromium without a GPU gives only through SwiftShader, hence the two SwiftShader flags.
"""

from __future__ import annotations

import io
import socket
import threading
import time
from pathlib import Path
from urllib.parse import quote

import httpx
import numpy as np
import pytest
import uvicorn

from server.app import create_app
from server.jobs.runner import JobRunner
from tests.api.conftest import make_settings, write_demo_file
from tests.api.jobtools import SMALL_FILE_KEYS, TINY
from worker.recording import CRITIC_COLOR, LABEL_COLORS

CHROMIUM = Path("/usr/bin/chromium")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
         "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium (apt-get install chromium)")]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_viewer_served_by_discern_draws_a_jobs_recording(tmp_path: Path) -> None:
    from PIL import Image
    from playwright.sync_api import sync_playwright

    from server.auth.service import create_token
    from server.models import Role

    settings = make_settings(tmp_path, f"sqlite:///{tmp_path / 'discern.db'}", auto_migrate=True)
    app = create_app(settings)
    queue = app.state.queue
    queue.bind(JobRunner(app.state.database, app.state.blobs, settings, enqueue=queue.enqueue))
    with app.state.database.transaction() as session:
        _, token = create_token(session, "root", Role.admin)
    port = _free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    base = f"http://127.0.0.1:{port}"
    try:
        with httpx.Client(base_url=f"{base}/api/v1", headers={"Authorization": f"Bearer {token}"},
                          timeout=60) as api:
            deadline = time.monotonic() + 30
            while not server.started:
                assert time.monotonic() < deadline, "uvicorn did not start"
                time.sleep(0.1)
            path = write_demo_file(tmp_path / "small.hdf5")
            dataset = api.post("/datasets", params={"name": "small.hdf5"}, content=path.read_bytes(),
                               headers={"Content-Type": "application/x-hdf5"}).json()
            api.post(f"/datasets/{dataset['id']}/label-imports", json={"filter_key": "familiar_known"})
            job = api.post("/jobs", json={"dataset_id": dataset["id"],
                                          "hyperparameters": {**TINY, "obs_keys": SMALL_FILE_KEYS}}).json()
            queue.run_pending()
            best = api.get(f"/jobs/{job['id']}/ranking").json()["items"][0]["demo"]
            recording = api.post("/recordings", json={"job_id": job["id"], "demos": [best]}).json()
            queue.run_pending()
            assert api.get(f"/recordings/{recording['id']}").json()["status"] == "succeeded"

        rrd = f"{base}/api/v1/jobs/{job['id']}/demos/{best}/recording.rrd?access_token={token}"
        width, height = 1400, 900
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=FLAGS)
            page = browser.new_page(viewport={"width": width, "height": height})
            page.goto(f"{base}/rerun/?url={quote(rrd, safe='')}")
            deadline = time.monotonic() + 300  # a 40 MB wasm compiled on a busy CPU
            while True:
                time.sleep(5)
                pixels = np.asarray(Image.open(io.BytesIO(page.screenshot(timeout=120_000))).convert("RGB")).astype(int)

                def count(color, pixels=pixels):  # type: ignore[no-untyped-def]
                    return int((np.abs(pixels - np.array(color)).max(axis=-1) <= 12).sum())

                line = count(CRITIC_COLOR)
                points = sum(count(color) for color in LABEL_COLORS.values())
                if line > 300 and points > 50:
                    break
                if time.monotonic() > deadline:
                    page.screenshot(path=str(tmp_path / "viewer.png"))
                    raise AssertionError(f"no score plot drawn (line {line} px, points {points} px); "
                                         f"screenshot: {tmp_path / 'viewer.png'}")
            browser.close()
    finally:
        server.should_exit = True
        thread.join(timeout=30)
        app.state.database.dispose()
