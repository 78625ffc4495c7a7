"""The sample dataset, offered where there is no dataset yet: what it is, and asking a worker to make it.

Making it is a job (`server/jobs/kinds/sample.py`: generated in the simulator, then stored as its upload would
be), so the page follows its progress; asking again while one is queued or running answers that one.
"""

from __future__ import annotations

from fastapi import APIRouter, status
from pydantic import BaseModel, ConfigDict, Field
from sqlalchemy import select

from server.auth.deps import AdminDep, PrincipalDep
from server.db import SessionDep
from server.deps import QueueDep, SettingsDep
from server.jobs.kinds import sample
from server.jobs.schemas import JobOut
from server.models import Role, Token

router = APIRouter(tags=["datasets"])


class SampleCreate(BaseModel):
    """Which sample to make; both default to what the page offers."""

    model_config = ConfigDict(extra="forbid")

    task: str | None = Field(default=None, max_length=64, description="`lift` (default), `can` or `square`.")
    per_operator: int | None = Field(default=None, ge=1, le=50, description=(
        "Demos per operator (six operators); default DISCERN_SAMPLE_PER_OPERATOR (4: 24 demos)."))


class SampleOut(BaseModel):
    task: str
    per_operator: int
    operators: int = Field(description="Scripted operators, two per quality level (better, okay, worse).")
    demos: int
    seed: int
    description: str = Field(description="What the sample is, in a sentence.")
    job: JobOut | None = Field(description="The sample job queued or running now, if there is one.")
    admins: list[str] = Field(description="Who may add it (the admin tokens' names), for a labeler to ask.")


def _described(spec: sample.SampleSpec, job: JobOut | None, admins: list[str]) -> SampleOut:
    description = (f"{spec.demos} simulated {spec.task.capitalize()} demos from {spec.operators} scripted operators "
                   "of known quality (two good, two okay, two bad); its filter keys say which, so labels can be "
                   "imported from them.")
    return SampleOut(task=spec.task, per_operator=spec.per_operator, operators=spec.operators, demos=spec.demos,
                     seed=spec.seed, description=description, job=job, admins=admins)


@router.get("/sample", response_model=SampleOut)
def describe_sample(session: SessionDep, settings: SettingsDep, _: PrincipalDep) -> SampleOut:
    """The sample `POST /datasets/sample` makes by default, and its job while one is queued or running."""
    active = sample.active_job(session)
    admins = list(session.scalars(select(Token.name).where(Token.role == Role.admin).order_by(Token.id)))
    return _described(sample.spec_for(settings), JobOut.build(active) if active is not None else None, admins)


@router.post("/sample", response_model=JobOut, status_code=status.HTTP_202_ACCEPTED,
             responses={409: {"description": "A sample job for another sample is queued or running."},
                        422: {"description": "No such task, or demos per operator out of range."}})
def make_sample(session: SessionDep, queue: QueueDep, settings: SettingsDep, principal: AdminDep,
                body: SampleCreate | None = None) -> JobOut:
    """Queue the making of the sample dataset (the job's `metrics.dataset_id` names it once it has succeeded;
    the same file again gives the dataset made before), or return the sample job already queued or running."""
    asked = body or SampleCreate()
    spec = sample.spec_for(settings, asked.task, asked.per_operator)
    return JobOut.build(sample.submit(session, queue, principal, spec))
