"""The browser UI: the static files of `web/`, served at `/` next to the API (no build step)."""

from __future__ import annotations

from pathlib import Path

from starlette.responses import Response
from starlette.staticfiles import StaticFiles
from starlette.types import Scope

WEB_DIR = Path(__file__).resolve().parent.parent / "web"


class WebFiles(StaticFiles):
    """Static files that the browser revalidates on every load (a 304 when unchanged), so a new release of
    the UI is never mixed with cached modules of the old one."""

    async def get_response(self, path: str, scope: Scope) -> Response:
        response = await super().get_response(path, scope)
        response.headers.setdefault("Cache-Control", "no-cache")
        return response


def web_files(directory: Path | None) -> WebFiles | None:
    """The UI's files, or None when the folder is missing (an API-only install)."""
    directory = directory or WEB_DIR
    if not (directory / "index.html").is_file():
        return None
    return WebFiles(directory=directory, html=True)
