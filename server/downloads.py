"""Stored files over HTTP: streamed from the blob store with Content-Length, one byte range per request.

Exports (large HDF5 files, resumable downloads) and recordings (`.rrd` files a viewer fetches) both answer this
way; `HEAD` gives the headers alone.
"""

from __future__ import annotations

import hashlib
import re

from fastapi import Request, Response, status
from fastapi.responses import StreamingResponse

from server.blobstore import BlobStore

CHUNK = 1 << 20
_RANGE = re.compile(r"bytes=(\d*)-(\d*)")


class RangeNotSatisfiable(Exception):
    pass


def byte_range(header: str | None, size: int) -> tuple[int, int] | None:
    """[start, stop) of a single `Range: bytes=a-b` / `a-` / `-n` header; None means send the whole file
    (no header, or one this server does not serve: several ranges, other units, malformed, which RFC 9110
    lets a server ignore). RangeNotSatisfiable when it starts past the end."""
    if not header:
        return None
    match = _RANGE.fullmatch(header.strip())
    if match is None or not (match[1] or match[2]):
        return None
    if match[1]:
        start = int(match[1])
        last = int(match[2]) if match[2] else None
        if last is not None and last < start:
            return None
        if start >= size:
            raise RangeNotSatisfiable
        return start, size if last is None else min(last, size - 1) + 1
    suffix = int(match[2])
    if suffix == 0 or size == 0:
        raise RangeNotSatisfiable
    return max(size - suffix, 0), size


def etag(key: str, size: int) -> str:
    """Blob keys are never reused for other contents, so key and size identify the bytes."""
    return f'"{hashlib.sha256(key.encode()).hexdigest()[:20]}-{size}"'


def blob_response(request: Request, blobs: BlobStore, key: str, size: int, *, media_type: str,
                  headers: dict[str, str]) -> Response:
    """The blob, or the byte range the request asks for (206), or 416 for a range past its end."""
    tag = etag(key, size)
    headers = {"Accept-Ranges": "bytes", "ETag": tag, **headers}
    if_range = request.headers.get("if-range")
    wanted = request.headers.get("range") if if_range in (None, tag) else None
    try:
        span = byte_range(wanted, size)
    except RangeNotSatisfiable:
        return Response(status_code=416, headers={**headers, "Content-Range": f"bytes */{size}"})
    start, stop = span or (0, size)
    headers["Content-Length"] = str(stop - start)
    code = status.HTTP_200_OK
    if span is not None:
        code = status.HTTP_206_PARTIAL_CONTENT
        headers["Content-Range"] = f"bytes {start}-{stop - 1}/{size}"
    if request.method == "HEAD":
        return Response(status_code=code, headers=headers, media_type=media_type)
    return StreamingResponse(blobs.iter_bytes(key, CHUNK, start=start, stop=stop), status_code=code,
                             headers=headers, media_type=media_type)
