from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from server.auth.deps import PrincipalDep
from server.bounds import MAX_PAGE, Id
from server.datasets.blind import is_blind, refuse_revealing_query
from server.datasets.service import get_dataset
from server.db import DatabaseDep
from server.demos.schemas import DemoOut
from server.deps import BlobsDep, SettingsDep
from server.models import Label
from server.paging import PageDep
from server.seen_labels import label_view
from server.suggestions import service
from server.suggestions.label_next import label_next
from server.suggestions.schemas import LabelNext, LabelNextItem, SuggestedDemoOut, SuggestedOrderPage, SuggestMethod
from worker.suggested_order import DESCRIPTIONS

router = APIRouter(prefix="/datasets/{dataset_id}", tags=["suggested order"])


@router.get("/label-next", response_model=LabelNext)
def get_label_next(
    dataset_id: Id,
    database: DatabaseDep,
    blobs: BlobsDep,
    settings: SettingsDep,
    principal: PrincipalDep,
    limit: Annotated[int, Query(ge=1, le=MAX_PAGE, description="How many suggestions.")] = 20,
    method: Annotated[SuggestMethod, Query(description="The label-free order used before any job has ranked "
                                                       "the dataset.")] = "sparc",
) -> LabelNext:
    """The unlabeled demos to label next, so each label teaches the most: before any ranking, demos spread over a
    label-free order; after a train or score job, the demos its model is least sure of (nearest a GMM boundary).
    A labeler of a blind dataset is suggested the demos they have not labeled."""
    with database.transaction(write=False) as session:
        view = label_view(get_dataset(session, dataset_id), principal)
    found = label_next(database, blobs, dataset_id, view, limit=limit, method=method,
                       max_values=settings.max_suggested_order_values)
    return LabelNext(dataset_id=dataset_id, basis=found.basis, job_id=found.job_id,  # type: ignore[arg-type]
                     method=found.method, note=found.note, unlabeled=found.unlabeled,
                     items=[LabelNextItem(demo=s.demo, why=s.why, uncertainty=s.uncertainty) for s in found.items])


@router.get("/suggested-order", response_model=SuggestedOrderPage,
            responses={413: {"description": "The dataset is larger than DISCERN_MAX_SUGGESTED_ORDER_VALUES."},
                       422: {"description": "Unknown method, unknown filter key, or the obs key it reads missing."}})
def get_suggested_order(
    dataset_id: Id,
    database: DatabaseDep,
    blobs: BlobsDep,
    settings: SettingsDep,
    principal: PrincipalDep,
    page: PageDep,
    method: Annotated[SuggestMethod, Query(description="A label-free method; sparc (default): smoothest "
                                                       "end-effector motion first.")] = "sparc",
    label: Annotated[list[Label] | None, Query(description="Only demos with these labels (repeatable).")] = None,
    unlabeled: Annotated[bool | None, Query(description="true: unlabeled demos (besides `label`); "
                                                        "false: labeled ones.")] = None,
    source: Annotated[str | None, Query(max_length=255)] = None,
    filter_key: Annotated[str | None, Query(max_length=255, description="Only demos in this filter key.")] = None,
) -> SuggestedOrderPage:
    """The dataset's demos best first by a label-free method, usable before any demo is labeled, with the demo
    listing's filters. The first request computes the order from the stored file (in a worker thread, so the
    server keeps answering) and keeps it; later pages and filters read it back."""
    with database.transaction(write=False) as session:
        dataset = get_dataset(session, dataset_id)
        blind, view = is_blind(dataset, principal), label_view(dataset, principal)
        refuse_revealing_query(dataset, principal, source=source, filter_key=filter_key)
    filters = service.Filters(labels=label or [], unlabeled=unlabeled, source=source, filter_key=filter_key,
                              shown_label=view.column)
    rows, total = service.suggested_order(database, blobs, dataset_id, method, filters, offset=page.offset,
                                          limit=page.limit, max_values=settings.max_suggested_order_values)
    with database.transaction(write=False) as session:
        shown = view.labels_of(session, (d for _, d in rows))
    items = [SuggestedDemoOut.model_validate({**DemoOut.shown(d, blind, shown[d.id]).model_dump(), "rank": s.rank,
                                              "score": s.score, "problem": s.problem}) for s, d in rows]
    return page.answer(SuggestedOrderPage, items, total, dataset_id=dataset_id, method=method,
                       description=DESCRIPTIONS[method])
