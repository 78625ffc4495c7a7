"""Every job kind in a module of its own: its submit rules, its body and its stored output side by side.

They stand on the machinery every kind shares: `store` (the row's life: claim, heartbeat, finish, fail),
`context` (what a body gets, and storing a job's one file), `service` (read, cancel, enqueue after commit) and
`runner` (claim, heartbeat, stop, failure, clean-up), which runs a claimed job by its kind's entry in `BODIES`.
The two ranking kinds, `train` and `score`, share `ranking_common` (the submit checks of datasets and demos
to rank, and ranking and storing them), which is no kind of its own. A new kind is a module here and a line
below. The kinds never import the runner: the API loads their submit rules.
"""

from __future__ import annotations

from collections.abc import Callable

from sqlalchemy.orm import Session

from server.auth.service import Principal
from server.errors import Unprocessable
from server.jobs.context import JobContext
from server.jobs.kinds import export, policy, recording, sample, score, train, video
from server.jobs.queue import JobQueue
from server.jobs.schemas import JobCreate
from server.models import Job, JobKind

BODIES: dict[JobKind, Callable[[JobContext], None]] = {
    JobKind.train: train.run,
    JobKind.score: score.run,
    JobKind.export: export.run,
    JobKind.recording: recording.run,
    JobKind.video: video.run,
    JobKind.sample: sample.run,
    JobKind.policy: policy.run,
}


def submit(session: Session, queue: JobQueue, body: JobCreate, principal: Principal) -> Job:
    """POST /jobs: a train job (the default) or a score job; exports and recordings have endpoints of their own."""
    if body.kind == JobKind.export:
        raise Unprocessable("kind: exports are made with POST /api/v1/exports")
    if body.kind == JobKind.recording:
        raise Unprocessable("kind: recordings are made with POST /api/v1/recordings")
    if body.kind == JobKind.video:
        raise Unprocessable("kind: videos are made with POST /api/v1/datasets/{id}/videos, or by asking for one")
    if body.kind == JobKind.sample:
        raise Unprocessable("kind: the sample dataset is made with POST /api/v1/datasets/sample")
    if body.kind == JobKind.policy:
        raise Unprocessable("kind: policy checks are made with POST /api/v1/policy-checks")
    if body.kind == JobKind.train:
        return train.submit(session, queue, body, principal)
    return score.submit(session, queue, body, principal)
