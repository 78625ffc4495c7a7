"""The browser's files: the UI at `/` beside the API, and the Rerun web viewer at `/rerun/`, copied once out of
the installed rerun-sdk's binary and then served as static files of Discern's own origin."""

from __future__ import annotations

import re
import subprocess
from importlib.metadata import version
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.rerun_viewer import rerun_binary
from tests.api.conftest import make_settings


def _client(tmp_path: Path, **settings) -> TestClient:  # type: ignore[no-untyped-def]
    url = f"sqlite:///{tmp_path / 'discern.db'}"
    return TestClient(create_app(make_settings(tmp_path, url, auto_migrate=True, **settings)))


def test_the_ui_is_served_at_the_root_and_the_api_keeps_its_json_errors(tmp_path: Path) -> None:
    web = tmp_path / "web"
    (web / "js").mkdir(parents=True)
    (web / "index.html").write_text("<!doctype html><title>Discern</title><script type=module src=js/app.js>")
    (web / "js" / "app.js").write_text("export const ready = true;\n")
    with _client(tmp_path, web_dir=web) as client:
        page = client.get("/")
        assert page.status_code == 200 and "<title>Discern</title>" in page.text
        assert page.headers["content-type"].startswith("text/html")
        assert page.headers["cache-control"] == "no-cache"  # a new release is never mixed with old modules
        script = client.get("/js/app.js")
        assert script.status_code == 200 and "javascript" in script.headers["content-type"]
        again = client.get("/js/app.js", headers={"If-None-Match": script.headers["etag"]})
        assert again.status_code == 304
        assert client.get("/js/missing.js").status_code == 404
        unknown = client.get("/api/v1/nothing-here")
        assert unknown.status_code == 404 and "detail" in unknown.json()
        assert client.get("/api/v1/health").json()["status"] == "ok"
        assert client.get("/api/v1/datasets").status_code == 401  # the UI's files are public, the data is not


def test_an_install_without_the_ui_still_serves_the_api(tmp_path: Path) -> None:
    with _client(tmp_path, web_dir=tmp_path / "no-such-folder") as client:
        assert client.get("/").status_code == 404
        assert client.get("/api/v1/health").status_code == 200


def test_the_repository_ships_the_ui(tmp_path: Path) -> None:
    """The default web_dir is the repository's web/ folder, which must hold the page."""
    with _client(tmp_path) as client:
        page = client.get("/")
        assert page.status_code == 200 and "<html" in page.text.lower()


@pytest.mark.slow
def test_the_rerun_viewer_of_the_sdks_own_build_is_served_same_origin(tmp_path: Path) -> None:
    listing = subprocess.run([str(rerun_binary()), "--version"], check=True, capture_output=True, text=True,
                             timeout=60).stdout
    assert f"rerun-cli {version('rerun-sdk')} " in listing
    commit = re.search(r"\b([0-9a-f]{7,40}), built", listing).group(1)
    with _client(tmp_path) as client:
        index = client.get("/rerun/")
        assert index.status_code == 200 and "re_viewer_bg.wasm" in index.text
        assert client.get("/rerun", params={"url": "x.rrd"}, follow_redirects=False).headers["location"] == \
            "/rerun/?url=x.rrd"
        wasm = client.get("/rerun/re_viewer_bg.wasm")
        assert wasm.status_code == 200 and wasm.headers["content-type"] == "application/wasm"
        assert wasm.content[:4] == b"\0asm" and commit.encode() in wasm.content
        assert client.get("/rerun/re_viewer.js").status_code == 200
        unknown = client.get("/rerun/secrets.txt")
        assert unknown.status_code == 404 and "no file 'secrets.txt'" in unknown.json()["detail"]
    cached = tmp_path / "data" / "rerun-viewer" / version("rerun-sdk")
    assert (cached / "re_viewer_bg.wasm").read_bytes() == wasm.content
    assert not [p for p in cached.parent.iterdir() if p.name.startswith(".viewer-")]  # no staging left behind
    # A second server (or a restart) serves the copy without running the binary again.
    (cached / "index.html").write_text("<html>the cached copy</html>")
    with _client(tmp_path) as client:
        assert client.get("/rerun/").text == "<html>the cached copy</html>"
