"""Receiving an upload: the request body streamed to a temporary file, hashed on the way, never held whole.

Two ways to send a file: the raw body (`Content-Type: application/x-hdf5`, name in `?name=`) or a
`multipart/form-data` form with a `file` part (and optionally a `name` field), parsed as it streams by
python-multipart's push parser. Chunks are gathered into ~1 MiB batches that a worker thread parses,
hashes and writes, so the event loop stays free and memory stays flat whatever the file's size.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import anyio
from python_multipart.exceptions import FormParserError
from python_multipart.multipart import MultipartParser, parse_options_header
from starlette.requests import ClientDisconnect, Request

from server.errors import (
    BadRequest,
    PayloadTooLarge,
    Unprocessable,
    UnsupportedMediaType,
)
from server.validation import check_name

RAW_TYPES = {"application/x-hdf5", "application/x-hdf", "application/octet-stream"}
BATCH_BYTES = 1 << 20
_TEXT_FIELDS = {"name"}
_TEXT_LIMIT = 4096
STALE_AFTER_S = 24 * 3600


@dataclass
class StagedUpload:
    """A fully received upload in the staging folder, not yet checked or stored."""

    path: Path
    name: str
    size: int
    sha256: str

    def discard(self) -> None:
        self.path.unlink(missing_ok=True)


class _Sink:
    """The temporary file plus the running SHA-256 of what went into it."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file = open(path, "xb")  # noqa: SIM115 - closed by finish/close
        self._hash = hashlib.sha256()
        self.size = 0

    def write(self, data: bytes | memoryview) -> None:
        self._file.write(data)
        self._hash.update(data)
        self.size += len(data)

    def finish(self) -> str:
        """Flush to disk (the file is about to become the stored dataset) and return the hex digest."""
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()
        return self._hash.hexdigest()

    def close(self) -> None:
        self._file.close()


class _RawBody:
    def __init__(self, sink: _Sink) -> None:
        self.sink = sink

    def feed(self, chunks: Sequence[bytes]) -> None:
        for chunk in chunks:
            self.sink.write(chunk)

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
            self.sink.write(memoryview(data)[start:end])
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


async def _pump(request: Request, body: _RawBody | _MultipartBody, limit: int) -> int:
    """Receive the body while a worker thread parses, hashes and writes the previous batch (both cores busy),
    holding at most a batch in flight and one being gathered. Returns the number of bytes received."""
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
            try:
                async for chunk in request.stream():
                    received += len(chunk)
                    if received > limit:
                        raise _too_large(limit)
                    batch.append(chunk)
                    pending += len(chunk)
                    if pending >= BATCH_BYTES:
                        await send.send(batch)
                        batch, pending = [], 0
            except ClientDisconnect:
                raise BadRequest(f"upload aborted by the client after {received} bytes") from None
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


async def receive_upload(request: Request, staging: Path, limit: int, name: str | None) -> StagedUpload:
    """Stream the request body into staging/; any failure removes the partial file and raises a 4xx."""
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
    sink = _Sink(staging / f"upload-{secrets.token_hex(8)}.part")
    body = _RawBody(sink) if mime_type in RAW_TYPES else _MultipartBody(params[b"boundary"], sink)
    try:
        received = await _pump(request, body, limit)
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
        raise
    return StagedUpload(path=sink.path, name=final_name, size=sink.size, sha256=digest)


def remove_stale_uploads(staging: Path, older_than_s: float = STALE_AFTER_S) -> int:
    """Drop partial files a crashed process left behind (live uploads are younger than a day)."""
    if not staging.is_dir():
        return 0
    cutoff = time.time() - older_than_s
    removed = 0
    for path in staging.glob("upload-*.part"):
        try:
            if path.stat().st_mtime < cutoff:
                path.unlink()
                removed += 1
        except FileNotFoundError:
            pass
    return removed
