from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, ConfigDict, Field

from server.labeler_labels import Consensus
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


class LabelBatch(BaseModel):
    model_config = ConfigDict(extra="forbid")

    demos: list[str] = Field(min_length=1, max_length=10_000, description="The demos to label, each once.")
    label: Label | None = Field(description="good, okay, bad, or null to clear them all.")


class LabelBatchOut(BaseModel):
    action_id: int = Field(description="The act's id: POST .../label-undo takes it back whole.")
    label: Label | None
    demos: list[str]
    counts: LabelCounts


class RestoredLabel(BaseModel):
    demo: str
    label: Label | None = Field(description="The label the demo has again.")


class KeptLabel(BaseModel):
    demo: str
    labeler: str = Field(description="Who labeled the demo since; their label stays.")


class UndoOut(BaseModel):
    action_id: int = Field(description="The undo's own id.")
    undid: int = Field(description="The id of the act it took back.")
    undid_kind: str = Field(description="label, batch or import.")
    restored: list[RestoredLabel]
    kept: list[KeptLabel]
    counts: LabelCounts


class LabelingSettings(BaseModel):
    blind_labeling: bool = Field(description="Labelers see no demo's source, operator or filter keys.")
    label_consensus: Consensus = Field(description="How a train job turns each labeler's label into one: latest "
                                                   "(the last label anyone gave), majority, unanimous.")
    consensus_meaning: str


class LabelingSettingsUpdate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    blind_labeling: bool | None = None
    label_consensus: Consensus | None = None


class PairAgreement(BaseModel):
    labelers: tuple[str, str]
    demos: int = Field(description="Demos both labeled.")
    agreement: float | None = Field(description="Share of those demos they gave the same label.")
    cohen_kappa: float | None = Field(description="Cohen's kappa over those demos; null when undefined (fewer "
                                                  "than two demos, or both gave one label throughout).")


class GroupAgreement(BaseModel):
    labelers: list[str]
    demos: int = Field(description="Demos every one of them labeled.")
    fleiss_kappa: float | None


class Disagreement(BaseModel):
    demo: str
    labels: dict[str, Label] = Field(description="Labeler -> label.")
    consensus: Label | None = Field(description="The label training uses under the dataset's rule; null: left out.")


class LabelerCount(BaseModel):
    name: str
    labeled: int


class AgreementOut(BaseModel):
    labelers: list[LabelerCount]
    pairs: list[PairAgreement]
    all_labelers: GroupAgreement | None = Field(description="Fleiss' kappa over the demos all labelers labeled "
                                                           "(two or more labelers).")
    label_consensus: Consensus
    training_demos: int = Field(description="Demos the dataset's consensus rule gives a label for training.")
    disagreements_total: int
    disagreements: list[Disagreement] = Field(description="Demos whose labelers disagree, by demo number; the "
                                                         "first `limit`.")
