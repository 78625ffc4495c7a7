"""Progress of a long CLI step on stderr: rich's live bar on a terminal, plain lines with an ETA anywhere else.

Rich draws a live bar only on a terminal; into a pipe, a log file or a cluster job's output it prints nothing
until the end, and a bar's carriage returns would fill a log. So there each step gets one line whenever it
passes another `step` of the way (10 % by default), whenever its stage changes (the message with its numbers
taken out: "critic step 200/1000" -> "critic step #/#"), and at least every `every` seconds while it reports,
saying how far it is, the latest message, the time so far and, from 5 % on, the time left at the pace so far;
then one line when it is done.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

ProgressFn = Callable[[float, str], None]  # (fraction done 0..1, message), as worker.l2d's
_NUMBER = re.compile(r"\d+(?:\.\d+)?(?:e[-+]?\d+)?")


def clock_text(seconds: float) -> str:
    """0:07, 1:02:03: rich's elapsed and remaining columns spell time the same way."""
    whole = max(0, round(seconds))
    hours, rest = divmod(whole, 3600)
    minutes, secs = divmod(rest, 60)
    return f"{hours}:{minutes:02d}:{secs:02d}" if hours else f"{minutes}:{secs:02d}"


class ProgressLines:
    """Plain progress lines for a console that is not a terminal; `update` is the ProgressFn to hand a step."""

    def __init__(self, console: Console, description: str, *, step: float = 0.1, every: float = 60.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if not 0 < step <= 1:
            raise ValueError(f"step must be in (0, 1], got {step}")
        self.console, self.description, self.step, self.every, self.clock = console, description, step, every, clock
        self.started = clock()
        self.last_line = self.started
        self.ticks = 1  # the next line is due at ticks * step of the way (counted, so no rounding creeps in)
        self.stage: str | None = None
        self.fraction = 0.0
        self._say(f"{description}: started")

    def _say(self, text: str) -> None:
        self.console.print(text, highlight=False, markup=False, soft_wrap=True)  # one line, never wrapped

    def update(self, fraction: float, message: str) -> None:
        now = self.clock()
        fraction = min(max(float(fraction), 0.0), 1.0)
        self.fraction = fraction
        stage = _NUMBER.sub("#", message)
        crossed = fraction >= self.ticks * self.step - 1e-9
        if not (crossed or stage != self.stage or now - self.last_line >= self.every):
            return
        self.stage = stage
        while self.ticks * self.step - 1e-9 <= fraction:
            self.ticks += 1
        elapsed = now - self.started
        # the time left assumes the rest goes at the pace so far; below 5 % that pace says little (warm-up)
        left = f", ~{clock_text(elapsed * (1 - fraction) / fraction)} left" if fraction >= 0.05 else ""
        shown = f" {message}" if message else ""
        self._say(f"{self.description}: {fraction:.0%}{shown}; {clock_text(elapsed)} elapsed{left}")
        self.last_line = now

    def finish(self) -> None:
        self._say(f"{self.description}: done in {clock_text(self.clock() - self.started)}")


@contextmanager
def progress_on(console: Console, description: str, *, step: float = 0.1) -> Iterator[ProgressFn]:
    """A ProgressFn for one step: a live bar where `console` is a terminal, else `ProgressLines`."""
    if console.is_terminal:
        columns = (TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.fields[message]}"),
                   TimeElapsedColumn(), TimeRemainingColumn())
        with Progress(*columns, console=console, transient=False) as progress:
            bar = progress.add_task(description, total=1.0, message="")
            yield lambda fraction, message: progress.update(bar, completed=fraction, message=message)
        return
    lines = ProgressLines(console, description, step=step)
    yield lines.update
    lines.finish()
