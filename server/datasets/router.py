from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request, Response, status
from sqlalchemy.orm import Session
from starlette.concurrency import run_in_threadpool

from server.auth.deps import AdminDep, PrincipalDep
from server.auth.service import Principal
from server.bounds import Id
from server.datasets import sample, service
from server.datasets.blind import is_blind
from server.datasets.schemas import DatasetOut
from server.datasets.upload import receive_upload
from server.db import SessionDep
from server.deps import BlobsDep, DeleteHooksDep, QueueDep, SettingsDep, UsageChecksDep
from server.jobs.kinds.video import queue_after_upload
from server.models import Dataset

router = APIRouter(prefix="/datasets", tags=["datasets"])
router.include_router(sample.router)  # first: /datasets/sample before /datasets/{dataset_id}

_UPLOAD_BODY = {
    "requestBody": {
        "required": True,
        "description": "The robomimic HDF5 file: the raw body, or a form with a `file` part.",
        "content": {
            "application/x-hdf5": {"schema": {"type": "string", "format": "binary"}},
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "required": ["file"],
                    "properties": {
                        "file": {"type": "string", "format": "binary"},
                        "name": {"type": "string", "description": "Dataset name (default: the file name)."},
                    },
                }
            },
        },
    }
}


@router.post(
    "",
    response_model=DatasetOut,
    status_code=status.HTTP_201_CREATED,
    openapi_extra=_UPLOAD_BODY,
    responses={
        200: {"model": DatasetOut, "description": "These bytes were uploaded before: the existing dataset."},
        400: {"description": "Aborted or malformed upload."},
        413: {"description": "Larger than DISCERN_MAX_UPLOAD_BYTES."},
        415: {"description": "Neither application/x-hdf5 nor multipart/form-data."},
        422: {"description": "Not a usable robomimic file; the message names the problem."},
    },
)
async def upload_dataset(
    request: Request,
    response: Response,
    session: SessionDep,
    blobs: BlobsDep,
    settings: SettingsDep,
    queue: QueueDep,
    principal: AdminDep,
    name: Annotated[str | None, Query(max_length=1000, description="Dataset name; required for a raw body.")] = None,
) -> DatasetOut:
    """Upload a robomimic HDF5 file, streamed to disk, checked, stored and indexed in one transaction (with its
    demos' video job, where DISCERN_RENDER_VIDEOS_AFTER_UPLOAD is on)."""
    staged = await receive_upload(request, settings.upload_dir, settings.max_upload_bytes, name,
                                  settings.upload_idle_timeout_seconds)

    def store() -> tuple[DatasetOut, bool]:
        dataset, created = service.add_dataset(session, blobs, staged, principal, settings.file_limits())
        if created:
            queue_after_upload(session, queue, blobs, settings, principal, dataset)
        return _described(session, [dataset], principal)[0], created

    try:
        out, created = await run_in_threadpool(store)
    finally:
        staged.discard()
    if not created:
        response.status_code = status.HTTP_200_OK
    return out


def _described(session: Session, datasets: list[Dataset], principal: Principal) -> list[DatasetOut]:
    """Datasets with their sources, label counts and default label mapping, two grouped queries however many there
    are; for a labeler of a blind dataset without its sources, filter keys and mapping (`server.datasets.blind`)."""
    sources = service.sources_of(session, [d.id for d in datasets])
    counts = service.label_counts_of(session, {d.id: d.num_demos for d in datasets})
    return [DatasetOut.build(d, sources[d.id], counts[d.id], service.default_mapping({k.name for k in d.filter_keys}),
                             blind=is_blind(d, principal)) for d in datasets]


@router.get("", response_model=list[DatasetOut])
def list_datasets(session: SessionDep, principal: PrincipalDep) -> list[DatasetOut]:
    return _described(session, service.list_datasets(session), principal)


@router.get("/{dataset_id}", response_model=DatasetOut)
def get_dataset(dataset_id: Id, session: SessionDep, principal: PrincipalDep) -> DatasetOut:
    return _described(session, [service.get_dataset(session, dataset_id)], principal)[0]


@router.delete("/{dataset_id}", status_code=status.HTTP_204_NO_CONTENT,
               responses={409: {"description": "A job is using the dataset."}})
def delete_dataset(dataset_id: Id, session: SessionDep, blobs: BlobsDep, checks: UsageChecksDep,
                   hooks: DeleteHooksDep, _: AdminDep) -> None:
    """Delete a dataset: its rows, labels included, its stored file, and the jobs that read it with their
    rankings, models and exports."""
    service.delete_dataset(session, blobs, dataset_id, checks, hooks)
