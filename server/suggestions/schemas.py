from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, Field

from server.demos.schemas import DemoOut
from server.paging import Page
from worker.methods import LABEL_FREE

SuggestMethod = Literal[LABEL_FREE]  # type: ignore[valid-type]  # the names, checked by FastAPI (422 otherwise)


class SuggestedDemoOut(DemoOut):
    rank: int = Field(description="1 is the best; demos the method could not score come last.")
    score: float | None = Field(description="Higher is better (sparc: the SPARC value, negative, 0 is smoothest; "
                                            "jerk: minus the mean jerk in m/s^3; psd: minus the share of velocity "
                                            "power above 3 Hz); null when the method could not score the demo.")
    problem: str | None = Field(description="Why the demo has no score (too short, a key missing, NaN values).")


class SuggestedOrderPage(Page[SuggestedDemoOut]):
    dataset_id: int
    method: str
    description: str = Field(description="What the order means, in a line.")


class LabelNextItem(BaseModel):
    demo: str
    why: str = Field(description="Why it is suggested, in words.")
    uncertainty: float | None = Field(description="After a ranking: 1 on a GMM boundary (or at the cut), 0 as "
                                                  "far from one as the ranking goes; null for a label-free order.")


class LabelNext(BaseModel):
    dataset_id: int
    basis: Literal["ranking", "order", "dataset order"] = Field(
        description="ranking: the latest job's least sure demos; order: a label-free order (no job yet); "
                    "dataset order: neither was possible.")
    job_id: int | None
    method: str | None
    note: str = Field(description="What the suggestions are, in a sentence.")
    unlabeled: int = Field(description="Unlabeled demos the basis covers.")
    items: list[LabelNextItem]
