from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, ConfigDict, Field

from server.models import Label


class LabelSet(BaseModel):
    model_config = ConfigDict(extra="forbid")

    label: Label | None = Field(description="good, okay, bad, or null to clear.")


class LabelEventOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    label: Label | None
    labeler: str
    origin: str = Field(description="`api`, `mask:<filter key>` for imports, `import:cleared`.")
    created_at: datetime


class DemoLabel(BaseModel):
    demo: str
    label: Label | None
    event: LabelEventOut


class LabelCounts(BaseModel):
    good: int
    okay: int
    bad: int
    unlabeled: int
    total: int


class LabelImport(BaseModel):
    model_config = ConfigDict(extra="forbid")

    mapping: dict[str, Label] | None = Field(
        default=None,
        description="Filter key -> label. Default: each of the file's quality keys, as the CLI reads them: "
                    "better or good -> good, okay -> okay, worse or bad -> bad.",
    )
    filter_key: str | None = Field(default=None, description="Only label demos in this filter key, "
                                                             "e.g. familiar_known.")
    clear_others: bool = Field(default=False, description="Remove the label of every demo this import "
                                                          "does not label.")


class LabelImportOut(BaseModel):
    labeled: int
    unchanged: int
    cleared: int
    counts: LabelCounts
