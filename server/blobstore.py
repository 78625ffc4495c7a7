"""Where uploaded files live: a local directory by default, an S3-compatible bucket to share between machines.

Keys are relative, '/'-separated paths chosen by the server (`datasets/<uuid>.hdf5`), never by users.
HDF5 needs a seekable local file, so readers ask for `local_path(key)`: the file itself for a local store,
a cached download for S3.
"""

from __future__ import annotations

import os
import re
import secrets
import shutil
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any
from urllib.parse import urlparse

if TYPE_CHECKING:
    from server.settings import Settings

_KEY = re.compile(r"[A-Za-z0-9._-]+(/[A-Za-z0-9._-]+)*")


class BlobNotFound(KeyError):
    """No blob under that key."""


@dataclass(frozen=True)
class BlobEntry:
    """One stored blob as a listing sees it: `stored_at` (POSIX seconds) tells how old it is, so a sweep can
    leave alone a blob another process has just put and is about to name in a committed row."""

    key: str
    size: int
    stored_at: float


def check_key(key: str) -> str:
    if not _KEY.fullmatch(key) or any(part in (".", "..") for part in key.split("/")):
        raise ValueError(f"invalid blob key {key!r}")
    return key


class BlobStore(ABC):
    """The operations the service needs; every backend passes the same contract tests."""

    @abstractmethod
    def put_file(self, key: str, path: Path) -> None:
        """Store a finished local file under key, consuming it (the file may be moved). Readers never see a
        partial blob."""

    @abstractmethod
    def delete(self, key: str) -> None:
        """Remove a blob; a missing one is not an error (deletes follow commits and may be retried)."""

    @abstractmethod
    def exists(self, key: str) -> bool: ...

    @abstractmethod
    def size(self, key: str) -> int: ...

    @abstractmethod
    def keys(self, prefix: str = "") -> list[str]:
        """All keys under prefix, sorted."""

    @abstractmethod
    def entries(self, prefix: str = "") -> list[BlobEntry]:
        """All blobs under prefix with their size and when they were stored, sorted by key."""

    @abstractmethod
    def local_path(self, key: str) -> Path:
        """A local file with the blob's bytes, for h5py. Raises BlobNotFound."""

    @abstractmethod
    def iter_bytes(self, key: str, chunk_size: int = 1 << 20, *, start: int = 0,
                   stop: int | None = None) -> Iterator[bytes]:
        """The blob's bytes [start, stop) in chunks, for streamed (and ranged) downloads."""


class LocalBlobStore(BlobStore):
    """Blobs as files under a root directory; put is a rename when the file is on the same filesystem."""

    def __init__(self, root: Path) -> None:
        self.root = Path(root).resolve()
        self.root.mkdir(parents=True, exist_ok=True)

    def __repr__(self) -> str:
        return f"LocalBlobStore({str(self.root)!r})"

    def _path(self, key: str) -> Path:
        return self.root / check_key(key)

    def put_file(self, key: str, path: Path) -> None:
        target = self._path(key)
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.parent / f".{target.name}.{secrets.token_hex(6)}.tmp"
        try:
            try:
                os.replace(path, tmp)
            except OSError:  # another filesystem: copy, then drop the source
                shutil.copyfile(path, tmp)
                Path(path).unlink()
            os.utime(tmp)  # a rename keeps the source's mtime; the blob's age counts from now, as on S3
            os.replace(tmp, target)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise

    def delete(self, key: str) -> None:
        path = self._path(key)
        path.unlink(missing_ok=True)
        # Drop now-empty folders up to the root, so a deleted dataset leaves nothing behind.
        parent = path.parent
        while parent != self.root and parent.is_dir() and not any(parent.iterdir()):
            parent.rmdir()
            parent = parent.parent

    def exists(self, key: str) -> bool:
        return self._path(key).is_file()

    def size(self, key: str) -> int:
        try:
            return self._path(key).stat().st_size
        except FileNotFoundError:
            raise BlobNotFound(key) from None

    def keys(self, prefix: str = "") -> list[str]:
        found = []
        for path in self.root.rglob("*"):
            if path.is_file() and not path.name.startswith("."):
                key = path.relative_to(self.root).as_posix()
                if key.startswith(prefix):
                    found.append(key)
        return sorted(found)

    def entries(self, prefix: str = "") -> list[BlobEntry]:
        found = []
        for key in self.keys(prefix):
            try:
                stat = self._path(key).stat()
            except FileNotFoundError:  # deleted since it was listed
                continue
            found.append(BlobEntry(key, stat.st_size, stat.st_mtime))
        return found

    def local_path(self, key: str) -> Path:
        path = self._path(key)
        if not path.is_file():
            raise BlobNotFound(key)
        return path

    def iter_bytes(self, key: str, chunk_size: int = 1 << 20, *, start: int = 0,
                   stop: int | None = None) -> Iterator[bytes]:
        with open(self.local_path(key), "rb") as f:
            f.seek(start)
            left = None if stop is None else max(stop - start, 0)
            while left is None or left > 0:
                chunk = f.read(chunk_size if left is None else min(chunk_size, left))
                if not chunk:
                    return
                if left is not None:
                    left -= len(chunk)
                yield chunk


class S3BlobStore(BlobStore):
    """Blobs as objects in a bucket (AWS S3, MinIO, Ceph, ...), downloaded once into a local cache to read."""

    def __init__(self, bucket: str, prefix: str, client: Any, cache_dir: Path) -> None:
        self.bucket = bucket
        self.prefix = prefix.strip("/")
        self.client = client
        self.cache_dir = Path(cache_dir)

    def __repr__(self) -> str:
        return f"S3BlobStore(bucket={self.bucket!r}, prefix={self.prefix!r})"

    def _object(self, key: str) -> str:
        check_key(key)
        return f"{self.prefix}/{key}" if self.prefix else key

    def _missing(self, exc: Exception) -> bool:
        code = str(getattr(exc, "response", {}).get("Error", {}).get("Code", ""))
        return code in ("404", "NoSuchKey", "NotFound")

    def put_file(self, key: str, path: Path) -> None:
        # upload_file switches to multipart uploads for big files; the object appears only when complete.
        self.client.upload_file(str(path), self.bucket, self._object(key))
        Path(path).unlink(missing_ok=True)

    def delete(self, key: str) -> None:
        self.client.delete_object(Bucket=self.bucket, Key=self._object(key))
        cached = self.cache_dir / key
        cached.unlink(missing_ok=True)

    def _head(self, key: str) -> dict[str, Any] | None:
        from botocore.exceptions import ClientError

        try:
            return self.client.head_object(Bucket=self.bucket, Key=self._object(key))
        except ClientError as exc:
            if self._missing(exc):
                return None
            raise

    def exists(self, key: str) -> bool:
        return self._head(key) is not None

    def size(self, key: str) -> int:
        head = self._head(key)
        if head is None:
            raise BlobNotFound(key)
        return int(head["ContentLength"])

    def keys(self, prefix: str = "") -> list[str]:
        base = f"{self.prefix}/" if self.prefix else ""
        found = []
        for page in self.client.get_paginator("list_objects_v2").paginate(Bucket=self.bucket, Prefix=base + prefix):
            found += [item["Key"][len(base):] for item in page.get("Contents", [])]
        return sorted(found)

    def entries(self, prefix: str = "") -> list[BlobEntry]:
        """From the listing itself: S3's LastModified is when the object's upload completed."""
        base = f"{self.prefix}/" if self.prefix else ""
        found = []
        for page in self.client.get_paginator("list_objects_v2").paginate(Bucket=self.bucket, Prefix=base + prefix):
            found += [BlobEntry(item["Key"][len(base):], int(item["Size"]), item["LastModified"].timestamp())
                      for item in page.get("Contents", [])]
        return sorted(found, key=lambda e: e.key)

    def local_path(self, key: str) -> Path:
        cached = self.cache_dir / check_key(key)
        size = self.size(key)  # also: BlobNotFound for a deleted blob, even when a stale copy is cached
        if cached.is_file() and cached.stat().st_size == size:
            return cached
        cached.parent.mkdir(parents=True, exist_ok=True)
        tmp = cached.parent / f".{cached.name}.{secrets.token_hex(6)}.tmp"
        try:
            self.client.download_file(self.bucket, self._object(key), str(tmp))
            os.replace(tmp, cached)
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        return cached

    def iter_bytes(self, key: str, chunk_size: int = 1 << 20, *, start: int = 0,
                   stop: int | None = None) -> Iterator[bytes]:
        from botocore.exceptions import ClientError

        extra = {}
        if start > 0 or stop is not None:
            if stop is not None and stop <= start:
                return
            extra["Range"] = f"bytes={start}-{'' if stop is None else stop - 1}"
        try:
            body = self.client.get_object(Bucket=self.bucket, Key=self._object(key), **extra)["Body"]
        except ClientError as exc:
            if self._missing(exc):
                raise BlobNotFound(key) from None
            raise
        try:
            yield from body.iter_chunks(chunk_size)
        finally:
            body.close()


def blob_store_from_settings(settings: Settings) -> BlobStore:
    """The store named by `DISCERN_BLOB_URL`: a path or file:// URL, or s3://bucket/prefix."""
    url = settings.resolved_blob_url()
    parsed = urlparse(url)
    if parsed.scheme == "s3":
        if not parsed.netloc:
            raise ValueError(f"blob URL {url!r} names no bucket: expected s3://bucket/prefix")
        import boto3

        secret = settings.s3_secret_access_key
        client = boto3.client(
            "s3",
            endpoint_url=settings.s3_endpoint_url,
            region_name=settings.s3_region,
            aws_access_key_id=settings.s3_access_key_id,
            aws_secret_access_key=secret.get_secret_value() if secret else None,
        )
        return S3BlobStore(parsed.netloc, parsed.path, client, settings.blob_cache_dir)
    if parsed.scheme == "file":
        return LocalBlobStore(Path(parsed.path))
    if parsed.scheme and len(parsed.scheme) > 1:  # not a Windows drive letter
        raise ValueError(f"unsupported blob URL {url!r}: use a directory, file:///dir or s3://bucket/prefix")
    return LocalBlobStore(Path(url))
