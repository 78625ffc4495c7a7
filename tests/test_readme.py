"""The README as a new user meets it (issue 18): small, its first command installs only what running needs, its
commands fit 80 columns, and it suggests only tools that ship with Discern."""

from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def _blocks(text: str) -> list[list[str]]:
    return [block.splitlines() for block in re.findall(r"```bash\n(.*?)```", text, flags=re.DOTALL)]


def test_the_readme_stays_small_and_its_first_command_installs_no_test_extras() -> None:
    text = README.read_text()
    assert len(text.encode()) < 10 * 1024
    first = " ".join(_blocks(text)[0])
    assert "pip install -e ." in first and "[test]" not in first and "discern quickstart" in first
    assert "h5ls" not in text  # not installed on a fresh machine; `discern info` says what a file holds
    assert "discern info" in text


def test_the_readmes_commands_fit_80_columns() -> None:
    long = [line for block in _blocks(README.read_text()) for line in block if len(line) > 80]
    assert not long
