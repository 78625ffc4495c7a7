from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query
from sqlalchemy.orm import Session

from server.auth.deps import AdminDep, PrincipalDep
from server.auth.service import Principal
from server.bounds import MAX_PAGE, Id
from server.datasets.blind import is_blind, origin_shown
from server.datasets.service import get_dataset
from server.db import SessionDep
from server.labeler_labels import RULE_TEXT
from server.labels import service
from server.labels.agreement import agreement
from server.labels.schemas import (
    AgreementOut,
    DemoLabel,
    Disagreement,
    GroupAgreement,
    KeptLabel,
    LabelBatch,
    LabelBatchOut,
    LabelCounts,
    LabelerCount,
    LabelEventOut,
    LabelImport,
    LabelImportOut,
    LabelingSettings,
    LabelingSettingsUpdate,
    LabelSet,
    PairAgreement,
    RestoredLabel,
    UndoOut,
)
from server.models import IndexedDemo, LabelEvent
from server.seen_labels import label_view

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
def label_history(dataset_id: Id, demo: str, session: SessionDep, principal: PrincipalDep) -> list[LabelEventOut]:
    """Every labeling act on the demo, oldest first; the last one is the current label. A labeler of a blind
    dataset reads only their own acts (another's label would be copied), an imported label's origin as `mask`."""
    events = [LabelEventOut.model_validate(e) for e in service.history(session, dataset_id, demo)]
    blind = is_blind(get_dataset(session, dataset_id), principal)
    return [e.model_copy(update={"origin": origin_shown(e.origin, blind)}) for e in events
            if not blind or e.labeler == principal.name]


@router.get("/label-counts", response_model=LabelCounts)
def label_counts(dataset_id: Id, session: SessionDep, principal: PrincipalDep) -> LabelCounts:
    """Demos per label; for a labeler of a blind dataset, per label of their own."""
    return LabelCounts(**_counts(session, dataset_id, principal))


def _counts(session: Session, dataset_id: int, principal: Principal) -> dict[str, int]:
    return label_view(get_dataset(session, dataset_id), principal).counts(session)


@router.post("/label-imports", response_model=LabelImportOut)
def import_labels(dataset_id: Id, body: LabelImport, session: SessionDep, principal: AdminDep) -> LabelImportOut:
    """Set labels from the file's filter keys, e.g. to set up the paper's known/unknown splits."""
    result = service.import_from_masks(session, dataset_id, body.mapping, body.filter_key, body.clear_others,
                                       principal)
    return LabelImportOut(labeled=result.labeled, unchanged=result.unchanged, cleared=result.cleared,
                          counts=LabelCounts(**_counts(session, dataset_id, principal)))


@router.post("/label-batches", response_model=LabelBatchOut,
             responses={422: {"description": "A demo the dataset lacks, or named twice: nothing is labeled."}})
def label_batch(dataset_id: Id, body: LabelBatch, session: SessionDep, principal: PrincipalDep) -> LabelBatchOut:
    """Give many demos one label in one act, all or none (the page's multi-select); one undo takes it back."""
    action, demos = service.set_labels(session, dataset_id, body.demos, body.label, principal)
    return LabelBatchOut(action_id=action.id, label=body.label, demos=[d.name for d in demos],
                         counts=LabelCounts(**_counts(session, dataset_id, principal)))


@router.post("/label-undo", response_model=UndoOut,
             responses={409: {"description": "Nothing of the caller's is left to undo."}})
def undo_label(dataset_id: Id, session: SessionDep, principal: PrincipalDep) -> UndoOut:
    """Take back the caller's latest label act on this dataset (one label, a batch or an import): each demo gets
    back the label it had before, unless someone else has labeled it since. Again undoes the act before. A labeler
    of a blind dataset is told the labels of their own the demos have again."""
    result = service.undo_last(session, dataset_id, principal)
    view = label_view(get_dataset(session, dataset_id), principal)
    shown = view.labels_of(session, (d for d, _ in result.restored)) if view.labeler else {}
    return UndoOut(action_id=result.action.id, undid=result.undone.id, undid_kind=result.undone.kind,
                   restored=[RestoredLabel(demo=d.name, label=shown.get(d.id, label)) for d, label in result.restored],
                   kept=[KeptLabel(demo=demo, labeler=labeler) for demo, labeler in result.kept],
                   counts=LabelCounts(**view.counts(session)))


def _settings(blind: bool, consensus: str) -> LabelingSettings:
    return LabelingSettings(blind_labeling=blind, label_consensus=consensus,  # type: ignore[arg-type]
                            consensus_meaning=RULE_TEXT[consensus])


@router.get("/labeling-settings", response_model=LabelingSettings)
def labeling_settings(dataset_id: Id, session: SessionDep, _: PrincipalDep) -> LabelingSettings:
    dataset = get_dataset(session, dataset_id)
    return _settings(dataset.blind_labeling, dataset.label_consensus)


@router.put("/labeling-settings", response_model=LabelingSettings)
def set_labeling_settings(dataset_id: Id, body: LabelingSettingsUpdate, session: SessionDep, _: AdminDep
                          ) -> LabelingSettings:
    """Switch blind labeling (on by default) and choose the consensus rule train jobs read labels by."""
    return _settings(*service.set_settings(session, dataset_id, body.blind_labeling, body.label_consensus))


@router.get("/label-agreement", response_model=AgreementOut)
def label_agreement(dataset_id: Id, session: SessionDep, _: PrincipalDep,
                    limit: Annotated[int, Query(ge=1, le=MAX_PAGE, description="Disagreements listed.")] = 100,
                    ) -> AgreementOut:
    """How well the labelers agree (Cohen's kappa per pair, Fleiss' for all) and the demos they disagree on."""
    found = agreement(session, dataset_id)
    return AgreementOut(
        labelers=[LabelerCount(name=n, labeled=c) for n, c in found.labelers.items()],
        pairs=[PairAgreement(labelers=p.labelers, demos=p.demos, agreement=p.agreement, cohen_kappa=p.cohen_kappa)
               for p in found.pairs],
        all_labelers=None if found.group is None else GroupAgreement(
            labelers=found.group[0], demos=found.group[1], fleiss_kappa=found.group[2]),
        label_consensus=found.rule,  # type: ignore[arg-type]
        training_demos=found.training_demos,
        disagreements_total=len(found.disagreements),
        disagreements=[Disagreement(demo=d, labels=given, consensus=c) for d, given, c in found.disagreements[:limit]],
    )
