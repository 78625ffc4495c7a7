from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, Field

from server.models import Dataset, Label


class ArrayShape(BaseModel):
    shape: list[int] = Field(description="Shape of one time step.")
    dtype: str


class FilterKeyOut(BaseModel):
    name: str
    size: int = Field(description="Number of demos in the filter key.")


class DatasetOut(BaseModel):
    id: int
    name: str
    sha256: str
    size_bytes: int
    num_demos: int
    total_steps: int
    env_name: str | None
    obs_keys: dict[str, ArrayShape]
    filter_keys: list[FilterKeyOut]
    sources: list[str] = Field(description="Demo sources found in the file's `*_operator_N` filter keys.")
    label_counts: dict[str, int] = Field(description="Demos per label now, `unlabeled` and `total`.")
    default_label_mapping: dict[str, Label] = Field(description=(
        "The file's quality filter keys (better/okay/worse, good/bad), each with the label it stands for: what "
        "`POST /datasets/{id}/label-imports` imports when given no mapping; empty when the file has none."))
    created_at: datetime
    created_by: str
    blind_labeling: bool = Field(description="Labelers see no demo's source, operator or filter keys (the default); "
                                             "admins always do. Set by PUT /datasets/{id}/labeling-settings.")
    hidden: bool = Field(description="True when this answer leaves out sources, filter keys and the label mapping, "
                                     "because the caller labels blind.")
    label_consensus: str = Field(description="How a train job turns each labeler's label into one: latest, "
                                             "majority or unanimous.")

    @classmethod
    def build(cls, dataset: Dataset, sources: list[str], label_counts: dict[str, int],
              default_label_mapping: dict[str, Label], *, blind: bool) -> DatasetOut:
        if blind:  # the names of the file's groups say which demos are good: none of them for a blind labeler
            sources, default_label_mapping = [], {}
        return cls(
            id=dataset.id,
            name=dataset.name,
            sha256=dataset.sha256,
            size_bytes=dataset.size_bytes,
            num_demos=dataset.num_demos,
            total_steps=dataset.total_steps,
            env_name=dataset.env_name,
            obs_keys=dataset.obs_keys,
            filter_keys=[] if blind else [FilterKeyOut(name=k.name, size=k.size) for k in dataset.filter_keys],
            sources=sources,
            label_counts=label_counts,
            default_label_mapping=default_label_mapping,
            created_at=dataset.created_at,
            created_by=dataset.created_by,
            blind_labeling=dataset.blind_labeling,
            hidden=blind,
            label_consensus=dataset.label_consensus,
        )
