"""Policy checks from the API's side: a request handed to the policy job's submit rules, then find one, list
them, cancel one, and where a rollout video is."""

from __future__ import annotations

import re

from sqlalchemy.orm import Session

from server.auth.service import Principal
from server.errors import NotFound
from server.jobs.kinds import policy
from server.jobs.queue import JobQueue
from server.jobs.service import cancel, get_job, list_children, stored_output
from server.models import Job, JobKind
from server.policy_checks.schemas import PolicyCheckCreate

KINDS = (JobKind.policy,)
_VIDEO = re.compile(r"rollout_(\d{1,6})\.mp4")


def create_check(session: Session, queue: JobQueue, body: PolicyCheckCreate, principal: Principal) -> Job:
    return policy.submit(session, queue, principal, export_id=body.export_id, job_id=body.job_id, top_k=body.top_k,
                         episodes=body.episodes, seed=body.seed, hyperparameters=body.hyperparameters,
                         compare=body.compare, videos=body.videos, horizon=body.horizon)


def get_check(session: Session, check_id: int) -> Job:
    return get_job(session, check_id, KINDS, "policy check")


def list_checks(session: Session, *, offset: int, limit: int, source_id: int | None) -> tuple[list[Job], int]:
    return list_children(session, JobKind.policy, offset=offset, limit=limit, job_id=source_id)


def cancel_check(session: Session, check_id: int, principal: Principal) -> Job:
    return cancel(session, check_id, principal, KINDS, "policy check")


def video(session: Session, check_id: int, name: str) -> tuple[str, int]:
    """The blob key and size of one of a succeeded check's rollout videos; 404 for one it did not film."""
    job = get_check(session, check_id)
    stored_output(job, "policy check", "watch its rollouts")  # 409 while it runs, or when it failed
    match = _VIDEO.fullmatch(name)
    filmed = {v["episode"]: v["bytes"] for v in (job.metrics or {}).get("videos", [])}
    if match is None or int(match[1]) not in filmed:
        raise NotFound(f"policy check {check_id} filmed no {name!r}"
                       + (f"; its videos: {', '.join(policy.video_name(e) for e in sorted(filmed))}" if filmed
                          else " (ask for videos when making one)"))
    episode = int(match[1])
    return policy.video_key(job, episode), filmed[episode]
