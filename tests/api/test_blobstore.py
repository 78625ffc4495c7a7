"""The blob store contract, on a local folder and on a real S3-compatible HTTP server (moto's)."""

from __future__ import annotations

from pathlib import Path

import boto3
import pytest

from server.blobstore import (
    BlobNotFound,
    LocalBlobStore,
    S3BlobStore,
    blob_store_from_settings,
)
from tests.api.conftest import S3_CREDENTIALS, make_settings, start_api

CREDENTIALS = S3_CREDENTIALS


def _bucket(endpoint: str, name: str) -> None:
    client = boto3.client("s3", endpoint_url=endpoint, region_name="us-east-1",
                          aws_access_key_id="discern-test", aws_secret_access_key="discern-test-secret")
    client.create_bucket(Bucket=name)


@pytest.fixture(params=["local", "s3"])
def store(request: pytest.FixtureRequest, tmp_path: Path):  # type: ignore[no-untyped-def]
    if request.param == "local":
        return LocalBlobStore(tmp_path / "blobs")
    endpoint = request.getfixturevalue("s3_endpoint")
    bucket = f"contract-{request.node.name.split('[')[0].replace('_', '-')[:40]}"
    _bucket(endpoint, bucket)
    settings = make_settings(tmp_path, None, blob_url=f"s3://{bucket}/some/prefix", s3_endpoint_url=endpoint,
                             **CREDENTIALS)
    store = blob_store_from_settings(settings)
    assert isinstance(store, S3BlobStore)
    return store


def _file(tmp_path: Path, name: str, data: bytes) -> Path:
    path = tmp_path / name
    path.write_bytes(data)
    return path


def test_put_read_list_delete(store, tmp_path) -> None:
    payload = bytes(range(256)) * 5000  # 1.28 MB: more than one read chunk
    assert store.keys() == []
    source = _file(tmp_path, "a.bin", payload)
    store.put_file("datasets/a.hdf5", source)
    assert not source.exists()  # consumed
    store.put_file("datasets/b.hdf5", _file(tmp_path, "b.bin", b"bee"))
    store.put_file("other/c.bin", _file(tmp_path, "c.bin", b"c"))
    assert store.keys() == ["datasets/a.hdf5", "datasets/b.hdf5", "other/c.bin"]
    assert store.keys("datasets/") == ["datasets/a.hdf5", "datasets/b.hdf5"]
    assert store.exists("datasets/a.hdf5")
    assert store.size("datasets/a.hdf5") == len(payload)
    assert store.local_path("datasets/a.hdf5").read_bytes() == payload
    assert b"".join(store.iter_bytes("datasets/a.hdf5", chunk_size=100_000)) == payload

    store.put_file("datasets/b.hdf5", _file(tmp_path, "b2.bin", b"replaced"))  # same key: replaced whole
    assert store.local_path("datasets/b.hdf5").read_bytes() == b"replaced"

    store.delete("datasets/a.hdf5")
    store.delete("datasets/a.hdf5")  # deleting twice is fine
    assert not store.exists("datasets/a.hdf5")
    assert store.keys() == ["datasets/b.hdf5", "other/c.bin"]
    with pytest.raises(BlobNotFound):
        store.local_path("datasets/a.hdf5")  # also when a cached copy would still be around
    with pytest.raises(BlobNotFound):
        store.size("datasets/a.hdf5")
    with pytest.raises(BlobNotFound):
        b"".join(store.iter_bytes("datasets/a.hdf5"))


@pytest.mark.parametrize("key", ["../escape", "/abs", "a//b", "a/../b", "", "a/./b", "sp ace"])
def test_keys_cannot_leave_the_store(store, tmp_path, key) -> None:
    with pytest.raises(ValueError, match="invalid blob key"):
        store.put_file(key, _file(tmp_path, "x", b"x"))


def test_store_from_url(tmp_path) -> None:
    default = blob_store_from_settings(make_settings(tmp_path, None))
    assert isinstance(default, LocalBlobStore)
    assert default.root == (tmp_path / "data" / "blobs").resolve()
    by_url = blob_store_from_settings(make_settings(tmp_path, None, blob_url=f"file://{tmp_path}/shared"))
    assert isinstance(by_url, LocalBlobStore) and by_url.root == (tmp_path / "shared").resolve()
    s3 = blob_store_from_settings(make_settings(tmp_path, None, blob_url="s3://bucket/a/b", **CREDENTIALS))
    assert isinstance(s3, S3BlobStore) and (s3.bucket, s3.prefix) == ("bucket", "a/b")
    with pytest.raises(ValueError, match="names no bucket"):
        blob_store_from_settings(make_settings(tmp_path, None, blob_url="s3:///prefix"))
    with pytest.raises(ValueError, match="unsupported blob URL"):
        blob_store_from_settings(make_settings(tmp_path, None, blob_url="ftp://host/x"))


def test_the_service_on_s3(tmp_path, database_url, s3_endpoint, demo_file) -> None:
    """Upload, read a trajectory through the download cache, reject bad input, delete: all on S3."""
    _bucket(s3_endpoint, "service")
    settings = make_settings(tmp_path, database_url, blob_url="s3://service/discern", s3_endpoint_url=s3_endpoint,
                             **CREDENTIALS)
    api = start_api(settings)
    try:
        dataset = api.upload(demo_file)
        (key,) = api.app.state.blobs.keys()
        raw = boto3.client("s3", endpoint_url=s3_endpoint, region_name="us-east-1",
                           aws_access_key_id="discern-test", aws_secret_access_key="discern-test-secret")
        stored = raw.get_object(Bucket="service", Key=f"discern/{key}")["Body"].read()
        assert stored == demo_file.read_bytes()
        trajectory = api.client.get(f"/api/v1/datasets/{dataset['id']}/demos/demo_3/trajectory",
                                    params={"keys": "actions"}, headers=api.labeler)
        assert trajectory.status_code == 200, trajectory.text
        assert trajectory.json()["arrays"]["actions"]["shape"] == [29, 7]

        before = api.snapshot()
        bad = _file(tmp_path, "bad.hdf5", b"not hdf5 at all")
        assert api.upload_response(bad).status_code == 422
        assert api.snapshot() == before

        assert api.client.delete(f"/api/v1/datasets/{dataset['id']}", headers=api.admin).status_code == 204
        assert api.app.state.blobs.keys() == []
        assert raw.list_objects_v2(Bucket="service").get("KeyCount", 0) == 0
    finally:
        api.client.close()
        api.database.dispose()


def test_ranged_reads(store, tmp_path) -> None:
    payload = bytes(range(256)) * 5000
    store.put_file("exports/x.hdf5", _file(tmp_path, "x.bin", payload))

    def read(**kwargs) -> bytes:  # type: ignore[no-untyped-def]
        return b"".join(store.iter_bytes("exports/x.hdf5", chunk_size=70_000, **kwargs))

    assert read(start=1000, stop=250_000) == payload[1000:250_000]
    assert read(start=len(payload) - 7) == payload[-7:]
    assert read(stop=3) == payload[:3]
    assert read(start=5, stop=5) == b""
    assert read() == payload
