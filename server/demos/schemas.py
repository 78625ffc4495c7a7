from __future__ import annotations

import json
from functools import lru_cache
from typing import Any

from pydantic import BaseModel, ConfigDict, Field

from server.datasets.schemas import ArrayShape
from server.models import Label
from server.paging import Page


class DemoOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    name: str
    length: int = Field(description="Number of time steps (actions).")
    source: str | None = Field(description="The `*_operator_N` filter key the demo is in, if any.")
    label: Label | None = Field(description="The latest label anyone gave; for a labeler of a blind dataset, "
                                            "their own.")
    obs: dict[str, ArrayShape]
    action: ArrayShape

    @classmethod
    def shown(cls, demo: Any, blind: bool, label: Label | None) -> DemoOut:
        """The demo as the caller may see it: without its source when they label blind (`server.datasets.blind`),
        with the label they are shown (`server.seen_labels`: a blind labeler's own). Its shapes come parsed (a
        demo read alone) or as their stored JSON text (a page's rows, `list_demos`)."""
        obs, action = demo.obs, demo.action
        if isinstance(obs, str):
            obs, action = obs_shapes(obs), action_shape(action)
        return cls.model_validate({"id": demo.id, "name": demo.name, "length": demo.length, "label": label,
                                   "source": None if blind else demo.source, "obs": obs, "action": action})


@lru_cache(maxsize=1024)
def obs_shapes(stored: str) -> dict[str, ArrayShape]:
    """A demo's obs shapes from their stored JSON text, parsed and checked once per distinct text: nearly every
    demo of a dataset has the same, and parsing and checking them for each of a page's 50 demos was a good part
    of what the page cost (bench/api_load.py's per-request rows). The models are shared between answers, which
    only read them."""
    return {key: ArrayShape.model_validate(shape) for key, shape in json.loads(stored).items()}


@lru_cache(maxsize=1024)
def action_shape(stored: str) -> ArrayShape:
    return ArrayShape.model_validate_json(stored)


class DemoDetail(DemoOut):
    filter_keys: list[str]


DemoPage = Page[DemoOut]


class TrajectoryArray(BaseModel):
    shape: list[int]
    dtype: str
    data: list[Any]


class Trajectory(BaseModel):
    demo: str
    length: int
    stride: int
    start: int = Field(description="The first time step of the window.")
    stop: int = Field(description="The time step the window stops before.")
    steps: list[int] = Field(description="The time step of each row.")
    arrays: dict[str, TrajectoryArray]
