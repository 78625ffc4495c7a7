from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Query, Response
from fastapi.responses import JSONResponse

from server.auth.deps import PrincipalDep
from server.bounds import Id, Index
from server.datasets.blind import is_blind, refuse_revealing_query
from server.datasets.service import get_dataset
from server.db import SessionDep
from server.demos import service
from server.demos.schemas import DemoDetail, DemoOut, DemoPage, Trajectory
from server.deps import BlobsDep, SettingsDep
from server.models import Label
from server.paging import PageDep
from server.seen_labels import label_view

router = APIRouter(prefix="/datasets/{dataset_id}/demos", tags=["demos"])

_SORT = "^-?(" + "|".join(service.SORT_KEYS) + ")$"


@router.get("", response_model=DemoPage)
def list_demos(
    dataset_id: Id,
    session: SessionDep,
    principal: PrincipalDep,
    page: PageDep,
    sort: Annotated[str, Query(pattern=_SORT, description="name (numeric), length, label or source; "
                                                          "'-' in front for descending.")] = "name",
    label: Annotated[list[Label] | None, Query(description="Only demos with these labels (repeatable).")] = None,
    unlabeled: Annotated[bool | None, Query(description="true: unlabeled demos (besides `label`); "
                                                        "false: labeled ones.")] = None,
    source: Annotated[str | None, Query(max_length=255)] = None,
    filter_key: Annotated[str | None, Query(max_length=255, description="Only demos in this filter key.")] = None,
) -> DemoPage:
    """A page of the dataset's demos; a labeler of a blind dataset gets no sources, may not filter or sort by
    source or filter key (403), and sees, filters and sorts by their own labels."""
    dataset = get_dataset(session, dataset_id)
    refuse_revealing_query(dataset, principal, source=source, filter_key=filter_key, sort=sort)
    view = label_view(dataset, principal)
    items, total = service.list_demos(session, dataset_id, offset=page.offset, limit=page.limit, sort=sort,
                                      labels=label or [], unlabeled=unlabeled, source=source,
                                      filter_key=filter_key, shown_label=view.column)
    blind, shown = is_blind(dataset, principal), view.labels_of(session, items)
    return page.answer(DemoPage, [DemoOut.shown(d, blind, shown[d.id]) for d in items], total)


@router.get("/{demo}", response_model=DemoDetail)
def get_demo(dataset_id: Id, demo: str, session: SessionDep, principal: PrincipalDep) -> DemoDetail:
    """One demo with its filter keys; for a labeler of a blind dataset, with neither source nor filter keys, and
    their own label."""
    row = service.get_demo(session, dataset_id, demo)
    dataset = get_dataset(session, dataset_id)
    blind = is_blind(dataset, principal)
    shown = label_view(dataset, principal).label_of(session, row)
    return DemoDetail.model_validate({**DemoOut.shown(row, blind, shown).model_dump(),
                                      "filter_keys": [] if blind else service.demo_filter_keys(session, row)})


@router.get("/{demo}/trajectory", response_model=Trajectory)
def get_trajectory(
    dataset_id: Id,
    demo: str,
    session: SessionDep,
    blobs: BlobsDep,
    settings: SettingsDep,
    _: PrincipalDep,
    keys: Annotated[list[str] | None, Query(description="actions, rewards, dones, states or obs/<key>; "
                                                        "repeat or separate by commas. Default: actions and "
                                                        "the low-dimensional observations.")] = None,
    stride: Annotated[int, Query(ge=1, le=1_000_000, description="Every stride-th time step.")] = 1,
    start: Annotated[Index, Query(description="The first time step (default 0).")] = 0,
    stop: Annotated[Index | None, Query(description="The time step to stop before (default: the end).")] = None,
) -> JSONResponse:
    """Arrays of one demo for plotting: every stride-th step of the window [start, stop). Only those steps are
    read from the file, and a request past DISCERN_MAX_TRAJECTORY_VALUES is refused (413) before any is."""
    row = service.get_demo(session, dataset_id, demo)
    wanted = [k.strip() for part in (keys or []) for k in part.split(",") if k.strip()]
    window = service.Window(start, row.length if stop is None else min(stop, row.length), stride)
    data = service.trajectory(blobs, get_dataset(session, dataset_id), row, wanted, window,
                              settings.max_trajectory_values)
    return JSONResponse(data)  # already plain lists: skip re-validating up to millions of numbers


@router.get("/{demo}/frames/{key}/{step}", response_class=Response,
            responses={200: {"content": {"image/jpeg": {}}, "description": "The frame."},
                       404: {"description": "No such demo, image obs or step."}})
def get_frame(
    dataset_id: Id,
    demo: str,
    key: str,
    session: SessionDep,
    blobs: BlobsDep,
    settings: SettingsDep,
    _: PrincipalDep,
    step: Annotated[Index, Path(description="The time step, from 0.")],
) -> Response:
    """One image observation (an obs key such as `agentview_image`) at one time step, as JPEG; an `<img>` asks
    for it with `?access_token=`. The file never changes, so browsers may keep it."""
    row = service.get_demo(session, dataset_id, demo)
    image = service.frame_jpeg(blobs, get_dataset(session, dataset_id), row, key, step, settings.max_frame_bytes)
    return Response(image, media_type="image/jpeg", headers={"Cache-Control": "private, max-age=86400"})
