"""Every job kind in a module of its own: its submit rules, its body and its stored output side by side.

They stand on the machinery every kind shares: `store` (the row's life: claim, heartbeat, finish, fail),
`context` (what a body gets, and storing a job's one file), `service` (read, cancel, enqueue after commit) and
`runner` (claim, heartbeat, stop, failure, clean-up), which runs a claimed job by its kind's entry in `BODIES`.
A new kind is a module here and a line below. The kinds never import the runner: the API loads their submit rules.
"""

from __future__ import annotations

from collections.abc import Callable

from server.jobs.context import JobContext
from server.jobs.kinds import export, ranking, recording
from server.models import JobKind

BODIES: dict[JobKind, Callable[[JobContext], None]] = {
    JobKind.train: ranking.train,
    JobKind.score: ranking.score,
    JobKind.export: export.run,
    JobKind.recording: recording.run,
}
