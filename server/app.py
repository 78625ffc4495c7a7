"""The app factory: `create_app(settings)` wires the database, blob store, auth and routers together."""

from __future__ import annotations

import gc
import ipaddress
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from importlib.metadata import PackageNotFoundError, version

from fastapi import APIRouter, FastAPI
from fastapi.responses import JSONResponse
from sqlalchemy import text
from sqlalchemy.exc import SQLAlchemyError

from server import migrate
from server.auth.deps import RecentTokens
from server.auth.router import router as auth_router
from server.blobstore import BlobStore, blob_store_from_settings
from server.datasets.router import router as datasets_router
from server.datasets.service import UsageCheck
from server.datasets.upload import remove_stale_uploads
from server.db import Database, DatabaseDep
from server.demos.router import router as demos_router
from server.deps import API_PREFIX
from server.errors import install_handlers
from server.exports.router import router as exports_router
from server.jobs import service as jobs_service
from server.jobs.queue import JobQueue, make_queue
from server.jobs.router import router as jobs_router
from server.labels.router import router as labels_router
from server.limits import BodyLimitMiddleware, NulInUrlMiddleware, RequestSlotsMiddleware
from server.orphans import remove_orphan_blobs
from server.policy_checks.router import router as policy_checks_router
from server.recordings.router import router as recordings_router
from server.rerun_viewer import ViewerFiles, viewer_router
from server.settings import Settings, get_settings
from server.suggestions.router import router as suggestions_router
from server.videos import service as videos_service
from server.videos.router import router as videos_router
from server.web import web_files

UPLOAD_ROUTE = ("POST", f"{API_PREFIX}/datasets")
log = logging.getLogger(__name__)


class BindRefused(RuntimeError):
    """Listening beyond loopback with auth disabled would open the data to the network."""


def check_bind(host: str, auth_enabled: bool) -> None:
    if auth_enabled:
        return
    try:
        loopback = host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name other than localhost may resolve anywhere
        loopback = False
    if not loopback:
        raise BindRefused(
            f"refusing to listen on {host} with auth disabled (DISCERN_AUTH_ENABLED=false): anyone who can "
            "reach it could read and delete every dataset. Listen on 127.0.0.1, or enable auth."
        )


def open_database(settings: Settings) -> Database:
    """The database, migrated if this setup migrates at start, else checked to be up to date."""
    settings.data_dir.mkdir(parents=True, exist_ok=True)
    database = Database(settings.resolved_database_url())
    try:
        if settings.should_auto_migrate():
            migrate.upgrade(database.engine)
        else:
            migrate.check_up_to_date(database.engine)
    except BaseException:
        database.dispose()
        raise
    return database


def sweep_leftovers(settings: Settings, database: Database, blobs: BlobStore) -> None:
    """What a killed process left behind: partial uploads, blobs whose rows never committed. Housekeeping only,
    so a failure is logged and the service starts anyway."""
    try:
        remove_stale_uploads(settings.upload_dir, settings.upload_idle_timeout_seconds)
        remove_orphan_blobs(database, blobs, settings.orphan_blob_grace_seconds)
    except Exception:
        log.exception("the startup sweep of leftover uploads and blobs failed")


def _version() -> str:
    try:
        return version("discern")
    except PackageNotFoundError:
        return "0+unknown"


def freeze_startup_objects() -> None:
    """Move everything alive once the app is built (about 250,000 objects: the app, its modules) out of the
    garbage collector's reach. They live as long as the process, and walking them made every full collection
    a 100-260 ms pause inside some request (bench/api_load.py's p99). For a serving process only: what a
    frozen object later leaves in a reference cycle is never collected."""
    gc.collect()
    gc.freeze()


def app_for_api_process() -> FastAPI:
    """The app of one of several API processes (`DISCERN_API_PROCESSES` > 1; uvicorn imports this factory in
    each): built there from the environment, which `discern serve` filled in, its access log redacted."""
    from server.access_log import install_redaction

    app = create_app(get_settings())
    install_redaction()
    freeze_startup_objects()
    return app


def create_app(
    settings: Settings | None = None,
    *,
    database: Database | None = None,
    blobs: BlobStore | None = None,
    queue: JobQueue | None = None,
    dataset_usage_checks: list[UsageCheck] | None = None,
) -> FastAPI:
    """The HTTP app. Pass `database` / `blobs` / `queue` to reuse ones the caller manages (tests, the CLI)."""
    settings = settings or get_settings()
    database = database or open_database(settings)
    blobs = blobs or blob_store_from_settings(settings)
    queue = queue or make_queue(settings)
    sweep_leftovers(settings, database, blobs)

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> AsyncIterator[None]:
        yield
        database.dispose()
        queue.close()

    app = FastAPI(
        title="Discern",
        version=_version(),
        summary="Find the good demonstrations in a mixed-quality robot dataset from a few labels.",
        docs_url="/docs",
        openapi_url="/openapi.json",
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.database = database
    app.state.recent_tokens = RecentTokens()
    app.state.blobs = blobs
    app.state.queue = queue
    app.state.dataset_usage_checks = [jobs_service.dataset_in_use, *(dataset_usage_checks or [])]
    app.state.dataset_delete_hooks = [jobs_service.delete_dataset_jobs, videos_service.delete_dataset_videos]
    install_handlers(app)
    app.add_middleware(BodyLimitMiddleware, limit=settings.max_json_bytes, exempt={UPLOAD_ROUTE})
    app.add_middleware(RequestSlotsMiddleware, slots=settings.max_concurrent_requests, exempt={UPLOAD_ROUTE})
    app.add_middleware(NulInUrlMiddleware)

    api = APIRouter(prefix=API_PREFIX)

    @api.get("/health", tags=["health"])
    def health(db: DatabaseDep) -> JSONResponse:
        """Liveness and database reachability; the only route that needs no token."""
        try:
            with db.engine.connect() as connection:
                connection.execute(text("SELECT 1"))
        except SQLAlchemyError as exc:
            return JSONResponse({"status": "unavailable", "detail": f"database unreachable: {exc}"}, 503)
        return JSONResponse({"status": "ok", "version": app.version})

    api.include_router(auth_router)
    api.include_router(datasets_router)
    api.include_router(demos_router)
    api.include_router(suggestions_router)
    api.include_router(labels_router)
    api.include_router(jobs_router)
    api.include_router(exports_router)
    api.include_router(recordings_router)
    api.include_router(videos_router)
    api.include_router(policy_checks_router)
    app.include_router(api)
    app.include_router(viewer_router(ViewerFiles(settings.data_dir / "rerun-viewer")))
    ui = web_files(settings.web_dir)
    if ui is not None:
        app.mount("/", ui, name="web")  # last: API and viewer routes match first
    return app
