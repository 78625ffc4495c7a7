"""App-wide dependencies (settings, blob store, job queue, dataset hooks), swappable per app in tests.

They only read app state, so they are `async def`: FastAPI runs a plain `def` dependency in the thread pool,
one hop per dependency per request, and those hops were a good part of what a small request cost.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request

from server.blobstore import BlobStore
from server.datasets.service import DeleteHook, UsageCheck
from server.jobs.queue import JobQueue
from server.settings import Settings

API_PREFIX = "/api/v1"


async def get_settings_dep(request: Request) -> Settings:
    return request.app.state.settings


async def get_blobs(request: Request) -> BlobStore:
    return request.app.state.blobs


async def get_usage_checks(request: Request) -> list[UsageCheck]:
    return request.app.state.dataset_usage_checks


async def get_delete_hooks(request: Request) -> list[DeleteHook]:
    return request.app.state.dataset_delete_hooks


async def get_queue(request: Request) -> JobQueue:
    return request.app.state.queue


SettingsDep = Annotated[Settings, Depends(get_settings_dep)]
BlobsDep = Annotated[BlobStore, Depends(get_blobs)]
UsageChecksDep = Annotated[list[UsageCheck], Depends(get_usage_checks)]
DeleteHooksDep = Annotated[list[DeleteHook], Depends(get_delete_hooks)]
QueueDep = Annotated[JobQueue, Depends(get_queue)]
