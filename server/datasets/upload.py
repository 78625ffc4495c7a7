"""Receiving an upload: the request body streamed to a temporary file, hashed on the way, never held whole.

Two ways to send a file: the raw body (`Content-Type: application/x-hdf5`, name in `?name=`) or a
`multipart/form-data` form with a `file` part (and optionally a `name` field), parsed as it streams by
python-multipart's push parser. Chunks are gathered into 4 MiB batches that a worker thread parses and writes
while another hashes them, so the event loop stays free and memory stays flat whatever the file's size.

A client that stops sending is cut off after `DISCERN_UPLOAD_IDLE_TIMEOUT_SECONDS` without a byte (408). While
an upload is live, its process holds an advisory lock on a file beside its staging file, so the sweep a starting
server runs (`remove_stale_uploads`) removes only what a dead process left behind, however old a live one looks.
"""

from __future__ import annotations

import hashlib
import logging
import math
import os
import secrets
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import anyio
from python_multipart.exceptions import FormParserError
from python_multipart.multipart import MultipartParser, parse_options_header
from starlette.requests import ClientDisconnect, Request

from server.errors import (
    BadRequest,
    PayloadTooLarge,
    RequestTimeout,
    Unprocessable,
    UnsupportedMediaType,
)
from server.validation import check_name

try:
    import fcntl
except ImportError:  # not POSIX: no locks, the age alone decides (and an open file cannot be removed there)
    fcntl = None  # type: ignore[assignment]

log = logging.getLogger(__name__)

RAW_TYPES = {"application/x-hdf5", "application/x-hdf", "application/octet-stream"}
BATCH_BYTES = 4 << 20  # received bytes a worker thread takes at once: one batch in flight, one gathered
WRITEBACK_BYTES = 16 << 20  # how much is written before the kernel is asked to start putting it on disk
_FADVISE = getattr(os, "posix_fadvise", None)  # not on macOS or Windows: the fsync at the end does it all
_TEXT_FIELDS = {"name"}
_TEXT_LIMIT = 4096


@dataclass
class StagedUpload:
    """A fully received upload in the staging folder, not yet checked or stored."""

    path: Path
    name: str
    size: int
    sha256: str
    lock: _StagingLock | None = None

    def discard(self) -> None:
        self.path.unlink(missing_ok=True)
        if self.lock is not None:
            self.lock.release()


def _lock_path(part: Path) -> Path:
    return part.with_suffix(".lock")


class _StagingLock:
    """An exclusive flock on `upload-<id>.lock`, made before `upload-<id>.part` and held until the upload is
    stored or dropped: the startup sweep of another process leaves a staging file whose lock it cannot take.
    A file of its own: HDF5 flocks the file it checks, and would fail on one we hold locked."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fd: int | None = None
        if fcntl is not None:
            self._fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600)
            try:
                fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BaseException:
                self.release()
                raise

    def release(self) -> None:
        if self._fd is not None:
            self.path.unlink(missing_ok=True)  # before the lock goes, so no one takes it on a live name
            os.close(self._fd)
            self._fd = None


class _Sink:
    """The temporary file plus the running SHA-256 of what went into it.

    A batch is hashed on a thread of its own while it is written (both release the GIL), and the kernel is told
    to start writing each batch to disk as soon as it is in, so the fsync at the end waits for the last batch
    rather than for the whole file: on the 1 GiB upload bench these were most of the time an upload took beyond
    receiving it."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file = open(path, "xb")  # noqa: SIM115 - closed by finish/close
        self._hash = hashlib.sha256()
        self._hasher = ThreadPoolExecutor(1, thread_name_prefix="upload-sha256")
        self.size = 0
        self._written_back = 0  # the bytes whose writeback to disk has been started

    def write(self, pieces: Sequence[bytes | memoryview]) -> None:
        """Append a batch of pieces; returns once they are written and hashed."""
        hashing = self._hasher.submit(self._hash_all, pieces)
        try:
            for piece in pieces:
                self._file.write(piece)
                self.size += len(piece)
        finally:
            hashing.result()
        self._start_writeback()

    def _hash_all(self, pieces: Sequence[bytes | memoryview]) -> None:
        for piece in pieces:
            self._hash.update(piece)

    def _start_writeback(self) -> None:
        # POSIX_FADV_DONTNEED starts writeback of the range's dirty pages without waiting for it (Linux); pages
        # still dirty stay cached, so nothing is lost, and the upload does not fill the page cache either
        if _FADVISE is None or self.size - self._written_back < WRITEBACK_BYTES:
            return
        self._file.flush()
        _FADVISE(self._file.fileno(), self._written_back, self.size - self._written_back, os.POSIX_FADV_DONTNEED)
        self._written_back = self.size

    def finish(self) -> str:
        """Flush to disk (the file is about to become the stored dataset) and return the hex digest."""
        self._file.flush()
        os.fsync(self._file.fileno())
        self.close()
        return self._hash.hexdigest()

    def close(self) -> None:
        self._file.close()
        self._hasher.shutdown(wait=True)


class _RawBody:
    def __init__(self, sink: _Sink) -> None:
        self.sink = sink

    def feed(self, chunks: Sequence[bytes]) -> None:
        self.sink.write(chunks)

    def finish(self) -> None:
        pass

    @property
    def name(self) -> str | None:
        return None


class _MultipartBody:
    """Routes the `file` part into the sink and keeps small text fields; refuses anything else."""

    def __init__(self, boundary: bytes, sink: _Sink) -> None:
        self.sink = sink
        self.fields: dict[str, bytearray] = {}
        self.filename: str | None = None
        self.file_seen = False
        self.ended = False
        self._target: str | None = None
        self._header_field = bytearray()
        self._header_value = bytearray()
        self._headers: dict[str, str] = {}
        self._file_pieces: list[memoryview] = []  # the file's bytes in the batch being parsed
        self.parser = MultipartParser(boundary, {
            "on_part_begin": self._part_begin,
            "on_header_field": self._header_field_data,
            "on_header_value": self._header_value_data,
            "on_header_end": self._header_end,
            "on_headers_finished": self._headers_finished,
            "on_part_data": self._part_data,
            "on_part_end": self._part_end,
            "on_end": self._end,
        })

    # python-multipart callbacks
    def _part_begin(self) -> None:
        self._headers = {}
        self._target = None

    def _header_field_data(self, data: bytes, start: int, end: int) -> None:
        self._header_field += data[start:end]

    def _header_value_data(self, data: bytes, start: int, end: int) -> None:
        self._header_value += data[start:end]

    def _header_end(self) -> None:
        self._headers[self._header_field.decode("latin-1").lower()] = self._header_value.decode("latin-1")
        self._header_field.clear()
        self._header_value.clear()

    def _headers_finished(self) -> None:
        disposition = self._headers.get("content-disposition")
        if disposition is None:
            raise BadRequest("a part of the multipart body has no Content-Disposition header")
        _, params = parse_options_header(disposition)
        field = params.get(b"name", b"").decode("utf-8", "replace")
        if field == "file":
            if self.file_seen:
                raise Unprocessable("the form has more than one 'file' part; upload one file per request")
            self.file_seen = True
            filename = params.get(b"filename")
            if filename is not None:
                self.filename = check_name(filename.decode("utf-8", "replace"), "file name")
            self._target = "file"
        elif field in _TEXT_FIELDS:
            self.fields[field] = bytearray()
            self._target = field
        else:
            raise Unprocessable(
                f"unexpected form field {field!r}: send the HDF5 file as 'file' and optionally a 'name'"
            )

    def _part_data(self, data: bytes, start: int, end: int) -> None:
        if self._target == "file":
            self._file_pieces.append(memoryview(data)[start:end])  # a view of the chunk, which stays as it is
            return
        assert self._target is not None
        value = self.fields[self._target]
        value += data[start:end]
        if len(value) > _TEXT_LIMIT:
            raise Unprocessable(f"form field {self._target!r} is longer than {_TEXT_LIMIT} bytes")

    def _part_end(self) -> None:
        self._target = None

    def _end(self) -> None:
        self.ended = True

    # driven by receive_upload
    def feed(self, chunks: Sequence[bytes]) -> None:
        try:
            for chunk in chunks:
                self.parser.write(chunk)
        except FormParserError as exc:
            raise BadRequest(f"malformed multipart body: {exc}") from None
        pieces, self._file_pieces = self._file_pieces, []
        if pieces:
            self.sink.write(pieces)

    def finish(self) -> None:
        try:
            self.parser.finalize()
        except FormParserError as exc:
            raise BadRequest(f"malformed multipart body: {exc}") from None
        if not self.ended:
            raise BadRequest("the multipart body ended before its closing boundary")
        if not self.file_seen:
            raise Unprocessable("the form has no 'file' part: send the HDF5 file in a field named 'file'")

    @property
    def name(self) -> str | None:
        if "name" in self.fields:
            return self.fields["name"].decode("utf-8", "replace")
        return self.filename


def _declared_length(request: Request) -> int | None:
    value = request.headers.get("content-length")
    if value is None:
        return None
    try:
        length = int(value)
    except ValueError:
        raise BadRequest(f"Content-Length {value!r} is not a number") from None
    if length < 0:
        raise BadRequest(f"Content-Length {value!r} is negative")
    return length


def _too_large(limit: int) -> PayloadTooLarge:
    return PayloadTooLarge(f"upload is larger than the limit of {limit} bytes (DISCERN_MAX_UPLOAD_BYTES)")


def _idle(timeout: float, received: int) -> RequestTimeout:
    return RequestTimeout(f"upload aborted: no data arrived for {timeout:g} s (DISCERN_UPLOAD_IDLE_TIMEOUT_SECONDS) "
                          f"after {received} bytes", headers={"Connection": "close"})


async def _pump(request: Request, body: _RawBody | _MultipartBody, limit: int, idle_timeout: float) -> int:
    """Receive the body while a worker thread parses, hashes and writes the previous batch (both cores busy),
    holding at most a batch in flight and one being gathered. Returns the number of bytes received. Each wait
    for the next chunk is bounded by idle_timeout, so a client that stalls cannot hold the upload open."""
    send, batches = anyio.create_memory_object_stream[list[bytes]](max_buffer_size=1)
    received = 0

    async def write_batches() -> None:
        async with batches:
            async for batch in batches:
                await anyio.to_thread.run_sync(body.feed, batch)

    async def receive() -> None:
        nonlocal received
        async with send:
            batch: list[bytes] = []
            pending = 0
            chunks = request.stream()
            # One scope whose deadline moves on with each chunk: a scope per chunk cost a tenth of the time it
            # takes to receive a GiB. Only waiting for the client counts, not waiting for the writer.
            with anyio.CancelScope() as idle:
                try:
                    while True:
                        idle.deadline = anyio.current_time() + idle_timeout
                        try:
                            chunk = await anext(chunks)
                        except StopAsyncIteration:
                            break
                        received += len(chunk)
                        if received > limit:
                            raise _too_large(limit)
                        batch.append(chunk)
                        pending += len(chunk)
                        if pending >= BATCH_BYTES:
                            idle.deadline = math.inf
                            await send.send(batch)
                            batch, pending = [], 0
                except ClientDisconnect:
                    raise BadRequest(f"upload aborted by the client after {received} bytes") from None
            if idle.cancelled_caught:
                raise _idle(idle_timeout, received)
            if batch:
                await send.send(batch)

    try:
        async with anyio.create_task_group() as tasks:
            tasks.start_soon(write_batches)
            await receive()
    except BaseExceptionGroup as group:  # one side failed and the other was cancelled: raise that failure
        errors = [e for e in _leaves(group) if not isinstance(e, anyio.get_cancelled_exc_class())]
        raise (errors[0] if errors else group) from None
    return received


def _leaves(group: BaseExceptionGroup) -> list[BaseException]:
    found: list[BaseException] = []
    for exc in group.exceptions:
        found += _leaves(exc) if isinstance(exc, BaseExceptionGroup) else [exc]
    return found


async def receive_upload(request: Request, staging: Path, limit: int, name: str | None,
                         idle_timeout: float = 60.0) -> StagedUpload:
    """Stream the request body into staging/; any failure removes the partial file and raises a 4xx (408 after
    idle_timeout seconds without a byte)."""
    mime, params = parse_options_header(request.headers.get("content-type", ""))
    mime_type = mime.decode("latin-1")
    if mime_type in RAW_TYPES:
        if name is None:
            raise Unprocessable("a raw upload needs a name: add ?name=<dataset name> to the URL")
    elif mime_type == "multipart/form-data":
        if not params.get(b"boundary"):
            raise BadRequest("multipart/form-data without a boundary parameter")
    else:
        shown = mime_type or "none"
        raise UnsupportedMediaType(
            f"unsupported Content-Type {shown}: send the HDF5 file as application/x-hdf5 (raw body) "
            "or as multipart/form-data with a 'file' part"
        )
    if name is not None:
        name = check_name(name, "dataset name")
    declared = _declared_length(request)
    if declared is not None and declared > limit:
        raise _too_large(limit)

    staging.mkdir(parents=True, exist_ok=True)
    part = staging / f"upload-{secrets.token_hex(8)}.part"
    lock = _StagingLock(_lock_path(part))
    try:
        sink = _Sink(part)
    except BaseException:
        lock.release()
        raise
    body = _RawBody(sink) if mime_type in RAW_TYPES else _MultipartBody(params[b"boundary"], sink)
    try:
        received = await _pump(request, body, limit, idle_timeout)
        if declared is not None and received != declared:
            raise BadRequest(f"upload ended after {received} of the {declared} bytes its Content-Length announced")
        await anyio.to_thread.run_sync(body.finish)
        final_name = name if name is not None else body.name
        if final_name is None:
            raise Unprocessable("the dataset needs a name: add a 'name' field or a filename to the 'file' part")
        final_name = check_name(final_name, "dataset name")
        if sink.size == 0:
            raise Unprocessable(f"{final_name!r} is empty (0 bytes): not an HDF5 file")
        digest = await anyio.to_thread.run_sync(sink.finish)
    except BaseException:
        sink.close()
        sink.path.unlink(missing_ok=True)
        lock.release()
        raise
    return StagedUpload(path=sink.path, name=final_name, size=sink.size, sha256=digest, lock=lock)


def _remove_if_dead(part: Path | None, lock: Path) -> int | None:
    """Remove a staging file (or a lock without one) that no live upload holds: the bytes removed, or None when
    it is live or already gone."""
    try:
        if fcntl is None:  # no locks were made: the age alone decided
            size = part.stat().st_size if part is not None else 0
            if part is not None:
                part.unlink()
            return size
        try:
            fd = os.open(lock, os.O_RDONLY)
        except FileNotFoundError:  # a live upload makes its lock first: without one, the file is dead
            fd = None
        try:
            if fd is not None:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # BlockingIOError: live, in another process
            size = 0
            if part is not None:
                size = part.stat().st_size
                part.unlink()
            lock.unlink(missing_ok=True)
            return size
        finally:
            if fd is not None:
                os.close(fd)
    except OSError:
        return None


def _older(path: Path, cutoff: float) -> bool:
    try:
        return path.stat().st_mtime < cutoff
    except FileNotFoundError:
        return False


def remove_stale_uploads(staging: Path, older_than_s: float) -> tuple[int, int]:
    """Drop the partial files a killed process left behind: older than older_than_s (the idle timeout) and
    locked by no live upload. The lock, not the age, protects a live upload of another process that is between
    two batches or being checked (minutes, for a big file). Returns (files, bytes) removed."""
    if not staging.is_dir():
        return 0, 0
    cutoff = time.time() - older_than_s
    removed = removed_bytes = 0
    for part in staging.glob("upload-*.part"):
        if _older(part, cutoff):
            size = _remove_if_dead(part, _lock_path(part))
            if size is not None:
                removed += 1
                removed_bytes += size
    for lock in staging.glob("upload-*.lock"):  # killed between making the lock and the staging file
        if not lock.with_suffix(".part").exists() and _older(lock, cutoff):
            _remove_if_dead(None, lock)
    if removed:
        log.warning("removed %d stale upload staging file(s), %d bytes, from %s", removed, removed_bytes, staging)
    return removed, removed_bytes
