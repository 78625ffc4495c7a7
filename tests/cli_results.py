"""What the CLI tests read off a typer run."""

from __future__ import annotations

from typing import Any


def one_error_line(result: Any) -> str:
    """A refusal as scripts rely on it: exit status 2, nothing on stdout, one line on stderr (returned)."""
    assert result.exit_code == 2, result.output
    assert result.stdout == ""
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    return lines[0]
