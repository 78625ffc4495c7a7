"""Discern's settings, read from the environment (prefix `DISCERN_`) and an optional `.env` file."""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path

from pydantic import Field, SecretStr, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from worker.hdf5_guard import FileLimits

GiB = 1024**3
MiB = 1024**2


class Settings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="DISCERN_", env_file=".env", extra="ignore")

    data_dir: Path = Path("discern-data")
    """Where the embedded default keeps its files: datasets, generated demos, the database and blobs."""

    database_url: str | None = None
    """SQLAlchemy URL; unset means SQLite in `data_dir/discern.db`. Production:
    `postgresql+psycopg://user:password@host:5432/discern`."""

    auto_migrate: bool | None = None
    """Apply migrations when the server starts. Unset means yes on SQLite (the embedded default) and no
    elsewhere, where `discern db upgrade` is a deliberate deployment step; the server then refuses to start
    on a schema that is not up to date."""

    blob_url: str | None = None
    """Where uploaded files live: a directory (`/srv/blobs` or `file:///srv/blobs`) or an S3-compatible
    bucket (`s3://bucket/prefix`). Unset means `data_dir/blobs`."""

    s3_endpoint_url: str | None = None
    """Endpoint of an S3-compatible store (MinIO, Ceph, ...); unset means AWS."""

    s3_region: str | None = None
    s3_access_key_id: str | None = None
    """Unset means boto3's usual credential chain (AWS_* variables, ~/.aws, instance roles)."""
    s3_secret_access_key: SecretStr | None = None

    max_upload_bytes: int = Field(default=50 * GiB, ge=1)
    """Largest accepted upload request body; bigger ones get 413 without being stored."""

    max_json_bytes: int = Field(default=1 * MiB, ge=1)
    """Largest accepted body of every request other than an upload."""

    max_concurrent_requests: int = Field(default=16, ge=1, le=32)
    """Requests handled at once (uploads aside); the rest wait their turn. At most 32, fewer than the 40 threads
    routes run in, so one holding SQLite's write lock always finds a thread to commit in (server/limits.py)."""

    max_trajectory_values: int = Field(default=2_000_000, ge=1)
    """Most numbers one trajectory response may carry (ask for fewer keys or a larger stride beyond it)."""

    max_frame_bytes: int = Field(default=64 * MiB, ge=1)
    """Largest image one frame request may decode (height x width x channels x bytes per value)."""

    max_suggested_order_values: int = Field(default=100_000_000, ge=1)
    """Most numbers (the observations a label-free method reads, and the actions, over every demo) that computing
    a dataset's suggested order may read; a larger dataset is refused (413) rather than hold an API thread."""

    # What an uploaded file may declare, checked from its metadata before any array is read (a small file can
    # declare terabytes of compressed zeros); see worker/hdf5_guard.FileLimits.
    max_array_bytes: int = Field(default=4 * GiB, ge=1)
    """Uncompressed bytes of one dataset in an uploaded file."""
    max_chunk_bytes: int = Field(default=64 * MiB, ge=1)
    """Uncompressed bytes of one HDF5 chunk: reading one value decompresses its whole chunk."""
    max_demos: int = Field(default=50_000, ge=1)
    """Demos in one uploaded file."""
    max_objects: int = Field(default=2_000_000, ge=1)
    """Groups and datasets in one uploaded file."""
    max_attribute_bytes: int = Field(default=16 * MiB, ge=1)
    """Stored bytes of one HDF5 attribute (env_args, a demo's model XML)."""

    upload_idle_timeout_seconds: float = Field(default=60.0, gt=0)
    """An upload that sends no body bytes for this long is aborted (408) and its partial file removed, so a
    stalled client cannot hold a connection and a staging file forever. Staging files older than this that no
    live upload holds are removed when the server starts."""

    orphan_blob_grace_seconds: float = Field(default=3600.0, ge=0)
    """At start the server removes dataset and job blobs that no row names, once they are older than this:
    another process stores a blob just before committing its row, so a young unnamed blob may be on its way."""

    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=0, le=65535)

    auth_enabled: bool = True
    """Require bearer tokens. Disabling it is only allowed while the server listens on loopback."""

    public_url: str | None = None
    """Base URL people open in a browser, for the sign-in link; unset means http://host:port."""

    redis_url: str | None = None
    """The job queue: unset means a SQLite file in `data_dir` (one machine); `redis://host:6379/0` lets workers
    on many machines share one queue."""

    queue_name: str = Field(default="discern", min_length=1, max_length=100)
    """Name of the queue inside that store, so several deployments can share one Redis."""

    job_heartbeat_seconds: float = Field(default=1.0, gt=0)
    """How often a running job writes its progress and heartbeat (and notices it was cancelled)."""

    job_stale_seconds: float = Field(default=60.0, gt=0)
    """A running job whose heartbeat is older than this has lost its worker: it is queued again (or failed,
    after `job_max_attempts` claims). Keep it well above `job_heartbeat_seconds` and any clock skew."""

    job_max_attempts: int = Field(default=3, ge=1)
    """How many workers may claim one job before a job whose workers keep dying is failed."""

    api_processes: int = Field(default=1, ge=1, le=64)
    """Processes `discern serve` answers requests in (uvicorn's workers, sharing one socket). One process runs
    Python on one core at a time: about 4 ms of CPU a request caps it near 250 requests a second, so a busy
    team, or a machine with cores to spare, gives it more. Each has its own connections and request slots."""

    serve_worker: bool = True
    """`discern serve` starts one worker process next to the API (the embedded default). Off where workers
    run on their own (`discern worker`, the compose file)."""

    worker_nice: int = Field(default=10, ge=0, le=19)
    """How far `discern worker` (the embedded one too) lowers its CPU priority at start (os.nice), for itself
    and the processes its jobs start. Training takes every core it is given; at a lower priority it still
    does, but the API beside it on the same machine is served first, so a labeler does not wait on a fit."""

    worker_alive_file: Path | None = None
    """A file `discern worker` touches while it runs, for container health checks; unset means none."""

    record_rankings: bool = True
    """Each succeeded train or score job queues a Rerun recording of its whole ranking (no rendered frames,
    the dataset's image obs if it has any): seconds for hundreds of demos, and "Open in Rerun" needs it."""

    max_active_recordings_per_user: int = Field(default=3, ge=1)
    """Most recordings one person may have queued or running at once (429 beyond); the ones queued
    automatically after a ranking do not count."""

    max_recording_image_size: int = Field(default=256, ge=8, le=1024)
    """Largest `image_size` (rendered frames' width and height) a recording may ask for (422 beyond)."""

    max_recording_frames: int = Field(default=1000, ge=1, le=100_000)
    """Most frames per demo a recording may ask for (422 beyond); one that asks for no limit gets this one."""

    agreement_folds: int = Field(default=3, ge=0, le=10)
    """Folds of the label check (cross-validation over the labelled demos) a train job runs when its request
    does not say (`agreement_folds` in POST /jobs); 0 turns the check off. Each fold is a reduced fit, so the
    check adds about a third to a default job's time (docs/agreement.md)."""

    @field_validator("agreement_folds")
    @classmethod
    def _folds_cross_validate(cls, value: int) -> int:
        if value == 1:
            raise ValueError("cross-validation needs at least 2 folds; 0 turns the check off")
        return value

    render_videos_after_upload: bool = False
    """Each new upload queues a video job for all its demos (`POST /datasets/{id}/videos` does it by hand), so
    every demo plays at once when a person opens it. Off by default: rendering from states cost 0.31 s a step at
    128 px here (two cores shared with other work, load 8), so a dataset of 200 demos of 150 steps takes minutes
    on every core; with it off, a demo's video is made when someone first opens that demo (the page shows the progress)."""

    video_size: int = Field(default=128, ge=32, le=1024, multiple_of=2)
    """Width and height in pixels of videos rendered from states (image obs keep their own size)."""

    video_stride: int = Field(default=1, ge=1, le=1000)
    """Every how many steps a video frame is taken (1: every step, in the demo's own time)."""

    video_workers: int = Field(default=0, ge=0, le=256)
    """Worker processes one video job renders on; 0 means one per core."""

    policy_workers: int | None = Field(default=None, ge=0, le=256)
    """Processes a policy check rolls its episodes out on; unset means one per core (at most one per episode),
    0 runs them in the job's own process."""

    sample_per_operator: int = Field(default=4, ge=1, le=50)
    """Demos per operator (six operators) of the sample dataset the page offers on an empty server, when the
    request does not say: 4 makes quickstart's 24 Lift demos, about a minute to generate on two cores."""

    sample_workers: int = Field(default=0, ge=0, le=256)
    """Simulator processes a sample job generates on; 0 means one per core (at most six)."""

    web_dir: Path | None = None
    """The browser UI's static files; unset means the `web/` folder beside the server package."""

    def file_limits(self) -> FileLimits:
        """The declared sizes an uploaded file may have."""
        return FileLimits(max_array_bytes=self.max_array_bytes, max_chunk_bytes=self.max_chunk_bytes,
                          max_demos=self.max_demos, max_objects=self.max_objects,
                          max_attribute_bytes=self.max_attribute_bytes)

    def resolved_database_url(self) -> str:
        if self.database_url:
            return self.database_url
        return f"sqlite:///{(self.data_dir / 'discern.db').resolve()}"

    def resolved_blob_url(self) -> str:
        return self.blob_url or str((self.data_dir / "blobs").resolve())

    def should_auto_migrate(self) -> bool:
        if self.auto_migrate is not None:
            return self.auto_migrate
        return self.resolved_database_url().startswith("sqlite")

    @property
    def upload_dir(self) -> Path:
        """Staging area for uploads in progress, next to the local blob store so the final move is a rename."""
        return self.data_dir / "uploads"

    @property
    def queue_path(self) -> Path:
        """The SQLite queue of the embedded default."""
        return self.data_dir / "queue.db"

    @property
    def work_dir(self) -> Path:
        """Scratch space of workers (models and exports being written), next to the local blob store so storing
        a finished file is a rename."""
        return self.data_dir / "work"

    @property
    def samples_dir(self) -> Path:
        """Generated sample datasets (`discern quickstart`, the sample job), kept so a second ask reuses them."""
        return self.data_dir / "samples"

    @property
    def sweep_seconds(self) -> float:
        """How often a worker looks for jobs whose heartbeat went stale."""
        return min(max(self.job_stale_seconds / 2, 0.5), 30.0)

    @property
    def blob_cache_dir(self) -> Path:
        """Local copies of remote blobs, since HDF5 needs a seekable local file."""
        return self.data_dir / "blob-cache"

    def base_url(self) -> str:
        if self.public_url:
            return self.public_url.rstrip("/")
        host = self.host
        if host in ("0.0.0.0", "::", ""):  # listening everywhere: this machine answers on loopback too
            host = "127.0.0.1"
        if ":" in host:
            host = f"[{host}]"
        return f"http://{host}:{self.port}"


@lru_cache
def get_settings() -> Settings:
    return Settings()
