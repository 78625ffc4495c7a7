from __future__ import annotations

from fastapi import APIRouter

from server.auth.deps import AdminDep, PrincipalDep
from server.bounds import Id
from server.db import SessionDep
from server.labels import service
from server.labels.schemas import (
    DemoLabel,
    LabelCounts,
    LabelEventOut,
    LabelImport,
    LabelImportOut,
    LabelSet,
)
from server.models import IndexedDemo, LabelEvent

router = APIRouter(prefix="/datasets/{dataset_id}", tags=["labels"])


def _out(demo: IndexedDemo, event: LabelEvent) -> DemoLabel:
    return DemoLabel(demo=demo.name, label=demo.label, event=LabelEventOut.model_validate(event))


@router.put("/demos/{demo}/label", response_model=DemoLabel)
def put_label(dataset_id: Id, demo: str, body: LabelSet, session: SessionDep, principal: PrincipalDep
              ) -> DemoLabel:
    """Label a demo (or clear it with null); recorded with the token's name and the time."""
    return _out(*service.set_label(session, dataset_id, demo, body.label, principal))


@router.delete("/demos/{demo}/label", response_model=DemoLabel)
def clear_label(dataset_id: Id, demo: str, session: SessionDep, principal: PrincipalDep) -> DemoLabel:
    return _out(*service.set_label(session, dataset_id, demo, None, principal))


@router.get("/demos/{demo}/labels", response_model=list[LabelEventOut])
def label_history(dataset_id: Id, demo: str, session: SessionDep, _: PrincipalDep) -> list[LabelEventOut]:
    """Every labeling act on the demo, oldest first; the last one is the current label."""
    return [LabelEventOut.model_validate(e) for e in service.history(session, dataset_id, demo)]


@router.get("/label-counts", response_model=LabelCounts)
def label_counts(dataset_id: Id, session: SessionDep, _: PrincipalDep) -> LabelCounts:
    return LabelCounts(**service.counts(session, dataset_id))


@router.post("/label-imports", response_model=LabelImportOut)
def import_labels(dataset_id: Id, body: LabelImport, session: SessionDep, principal: AdminDep) -> LabelImportOut:
    """Set labels from the file's filter keys, e.g. to set up the paper's known/unknown splits."""
    result = service.import_from_masks(session, dataset_id, body.mapping, body.filter_key, body.clear_others,
                                       principal)
    return LabelImportOut(labeled=result.labeled, unchanged=result.unchanged, cleared=result.cleared,
                          counts=LabelCounts(**service.counts(session, dataset_id)))
