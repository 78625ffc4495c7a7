"""Fixtures of the browser tests: one `discern serve` (SQLite, its own worker) for the module, Debian's chromium
driven by Playwright, and a fresh 1280x800 page per test.

Never a downloaded browser (`playwright install` is not used): without /usr/bin/chromium the tests skip.
Screenshots go to DISCERN_SCREENSHOT_DIR when it is set (`DISCERN_SCREENSHOT_DIR=docs/screenshots` refreshes
the committed ones), else to a temporary folder, so a plain test run leaves the work tree alone.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

from tests.api.test_api_server import Server

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]
VIEWPORT = {"width": 1280, "height": 800}
# Progress rows written often, so a few seconds of training show several steps.
SERVER_ENV = {"DISCERN_JOB_HEARTBEAT_SECONDS": "0.2"}


@dataclass
class Site:
    """The running server, its first admin token, and an API client that uses it."""

    server: Server
    token: str
    api: httpx.Client

    @property
    def url(self) -> str:
        return self.server.url


@contextmanager
def serving(data_dir: Path, env: dict[str, str]) -> Iterator[Site]:
    """`discern serve` on `data_dir` with `env` added, signed in with the admin token it prints."""
    server = Server(data_dir, env)
    try:
        server.wait_ready()
        token = next(re.search(r"#token=(\S+)", line)[1]  # type: ignore[index]
                     for line in server.stdout_lines() if line.startswith("Sign in: "))
        with httpx.Client(base_url=server.url, headers={"Authorization": f"Bearer {token}"}, timeout=60) as api:
            yield Site(server, token, api)
    finally:
        server.stop()


@pytest.fixture(scope="session")
def site(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Site]:
    with serving(tmp_path_factory.mktemp("browser") / "data", SERVER_ENV) as running:
        yield running


@pytest.fixture(scope="package")  # closed after these tests: a live sync Playwright blocks any later one
def browser() -> Iterator[object]:
    from playwright.sync_api import sync_playwright  # the test modules skip before this without it

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=str(CHROMIUM), headless=True, args=CHROMIUM_ARGS)
        yield browser
        browser.close()


@pytest.fixture
def page(browser) -> Iterator[object]:  # type: ignore[no-untyped-def]
    """A fresh context (empty localStorage) at 1280x800; an uncaught script error fails the test."""
    context = browser.new_context(viewport=VIEWPORT, accept_downloads=True, color_scheme="light")
    page = context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda error: errors.append(str(error)))
    page.set_default_timeout(20_000)
    yield page
    context.close()
    assert not errors, f"script errors on the page: {errors}"


@pytest.fixture(scope="session")
def screenshots(tmp_path_factory: pytest.TempPathFactory) -> Path:
    chosen = os.environ.get("DISCERN_SCREENSHOT_DIR")
    folder = Path(chosen) if chosen else tmp_path_factory.mktemp("screenshots")
    folder.mkdir(parents=True, exist_ok=True)
    return folder
