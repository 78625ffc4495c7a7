"""Bad input gets a clear 4xx naming the problem, and leaves the database and blob store as they were."""

from __future__ import annotations

from pathlib import Path

import anyio
import h5py
import numpy as np
import pytest

from tests.api.conftest import Api, make_settings, start_api

RAW = {"Content-Type": "application/x-hdf5"}


def _refused(api: Api, response, status: int, *phrases: str) -> None:  # type: ignore[no-untyped-def]
    assert response.status_code == status, response.text
    detail = response.json()["detail"]
    for phrase in phrases:
        assert phrase in detail, detail


@pytest.fixture
def loaded(api: Api, demo_file: Path) -> tuple[Api, dict]:
    """An API that already holds a dataset with a label, so "unchanged" covers existing rows too."""
    dataset = api.upload(demo_file)
    response = api.client.put(f"/api/v1/datasets/{dataset['id']}/demos/demo_0/label", json={"label": "good"},
                              headers=api.labeler)
    assert response.status_code == 200
    return api, dataset


def _no_data_group(path: Path) -> None:
    with h5py.File(path, "w") as f:
        f.create_group("mask")


def _mismatched_lengths(path: Path) -> None:
    with h5py.File(path, "w") as f:
        demo = f.create_group("data/demo_0")
        demo.create_dataset("actions", data=np.zeros((10, 7)))
        demo.create_dataset("obs/robot0_eef_pos", data=np.zeros((9, 3)))


def _no_demos(path: Path) -> None:
    with h5py.File(path, "w") as f:
        f.create_group("data")


def _mask_names_missing_demo(path: Path) -> None:
    with h5py.File(path, "w") as f:
        demo = f.create_group("data/demo_0")
        demo.create_dataset("actions", data=np.zeros((10, 7)))
        demo.create_dataset("obs/robot0_eef_pos", data=np.zeros((10, 3)))
        f.create_dataset("mask/better", data=np.array([b"demo_0", b"demo_5"]))


@pytest.mark.parametrize(
    ("make", "phrases"),
    [
        (lambda p, src: p.write_text("name,score\ndemo_0,1\n"), ["'bad.hdf5'", "not an HDF5 file"]),
        (lambda p, src: p.write_bytes(src.read_bytes()[: src.stat().st_size // 2]), ["'bad.hdf5'", "HDF5"]),
        (lambda p, src: _no_data_group(p), ["no 'data' group"]),
        (lambda p, src: _no_demos(p), ["no demo_* groups"]),
        (lambda p, src: _mismatched_lengths(p), ["demo_0", "obs/robot0_eef_pos has 9 steps but actions has 10"]),
        (lambda p, src: _mask_names_missing_demo(p), ["mask 'better'", "demo_5"]),
    ],
    ids=["not-hdf5", "truncated", "no-data-group", "no-demos", "mismatched-lengths", "mask-names-unknown-demo"],
)
@pytest.mark.parametrize("multipart", [False, True], ids=["raw", "multipart"])
def test_unusable_files_are_422(loaded, demo_file, tmp_path, make, phrases, multipart) -> None:
    api, _ = loaded
    bad = tmp_path / "bad.hdf5"
    make(bad, demo_file)
    before = api.snapshot()
    response = api.upload_response(bad, "bad.hdf5", multipart=multipart)
    _refused(api, response, 422, *phrases)
    assert str(api.settings.upload_dir) not in response.text  # the message names the upload, not a temp path
    assert api.snapshot() == before


def test_empty_body_is_422(loaded) -> None:
    api, _ = loaded
    before = api.snapshot()
    response = api.client.post("/api/v1/datasets?name=x.hdf5", content=b"", headers={**api.admin, **RAW})
    _refused(api, response, 422, "empty")
    assert api.snapshot() == before


def test_upload_over_the_limit_is_413(tmp_path, database_url, demo_file) -> None:
    size = demo_file.stat().st_size
    api = start_api(make_settings(tmp_path, database_url, max_upload_bytes=size - 1))
    try:
        before = api.snapshot()
        # announced by Content-Length: refused before reading
        _refused(api, api.upload_response(demo_file), 413, "larger than the limit", str(size - 1))
        # chunked, no Content-Length: refused while streaming
        data = demo_file.read_bytes()
        chunks = (data[i:i + 65536] for i in range(0, len(data), 65536))
        response = api.client.post("/api/v1/datasets?name=x.hdf5", content=chunks, headers={**api.admin, **RAW})
        _refused(api, response, 413, "DISCERN_MAX_UPLOAD_BYTES")
        _refused(api, api.upload_response(demo_file, multipart=True), 413, "larger than the limit")
        assert api.snapshot() == before
    finally:
        api.client.close()
        api.database.dispose()


async def _send_partial(app, path: str, headers: list[tuple[bytes, bytes]], chunks: list[bytes]) -> list[dict]:  # type: ignore[no-untyped-def]
    """Drive the ASGI app as a server does when the client hangs up mid-body: some chunks, then disconnect."""
    messages = [{"type": "http.request", "body": c, "more_body": True} for c in chunks]
    messages.append({"type": "http.disconnect"})
    sent: list[dict] = []

    async def receive() -> dict:
        if messages:
            return messages.pop(0)
        await anyio.sleep_forever()
        raise AssertionError

    async def send(message: dict) -> None:
        sent.append(message)

    target, _, query = path.partition("?")
    scope = {"type": "http", "asgi": {"version": "3.0"}, "http_version": "1.1", "method": "POST",
             "scheme": "http", "path": target, "raw_path": target.encode(), "query_string": query.encode(),
             "root_path": "", "headers": headers, "client": ("127.0.0.1", 5000), "server": ("127.0.0.1", 8000),
             "state": {}}
    await app(scope, receive, send)
    return sent


def test_aborted_upload_leaves_nothing(loaded, demo_file) -> None:
    api, _ = loaded
    data = demo_file.read_bytes()
    token = api.admin["Authorization"].encode()
    before = api.snapshot()
    headers = [(b"authorization", token), (b"content-type", b"application/x-hdf5"),
               (b"content-length", str(len(data)).encode())]
    # Far enough in that one batch was already written to the staging file.
    sent = anyio.run(_send_partial, api.app, "/api/v1/datasets?name=x.hdf5", headers,
                     [data[i:i + 65536] for i in range(0, len(data) // 2, 65536)])
    assert sent[0]["status"] == 400
    assert b"aborted by the client" in sent[1]["body"]
    assert api.snapshot() == before


def test_body_shorter_than_its_content_length_is_400(loaded, demo_file) -> None:
    api, _ = loaded
    data = demo_file.read_bytes()
    before = api.snapshot()
    response = api.client.post("/api/v1/datasets?name=x.hdf5", content=iter([data[:1000]]),
                               headers={**api.admin, **RAW, "Content-Length": str(len(data))})
    _refused(api, response, 400, f"ended after 1000 of the {len(data)} bytes")
    assert api.snapshot() == before


@pytest.mark.parametrize("name", ["a/b.hdf5", "..\\evil.hdf5", "bad\x00name.hdf5", "..", "   ", "tab\there"],
                         ids=["slash", "backslash", "nul", "dotdot", "blank", "control"])
def test_bad_dataset_names_are_422(loaded, demo_file, name) -> None:
    api, _ = loaded
    before = api.snapshot()
    data = demo_file.read_bytes()
    raw = api.client.post("/api/v1/datasets", params={"name": name}, content=data, headers={**api.admin, **RAW})
    field = api.client.post("/api/v1/datasets", headers=api.admin, data={"name": name},
                            files={"file": ("fine.hdf5", data)})
    if "\x00" in name:
        _refused(api, raw, 400, "NUL character")  # in the URL: refused before anything is read
    else:
        _refused(api, raw, 422, "dataset name")
    _refused(api, field, 422, "dataset name")
    assert api.snapshot() == before


# (httpx percent-escapes control characters in file names, so NUL is covered by the name tests above.)
@pytest.mark.parametrize("filename", ["../up.hdf5", "dir/file.hdf5", "..\\up.hdf5"])
def test_bad_multipart_file_names_are_422(loaded, demo_file, filename) -> None:
    api, _ = loaded
    before = api.snapshot()
    response = api.client.post("/api/v1/datasets", headers=api.admin,
                               files={"file": (filename, demo_file.read_bytes())})
    _refused(api, response, 422, "file name")
    assert api.snapshot() == before


def test_other_bad_uploads(loaded, demo_file) -> None:
    api, _ = loaded
    data = demo_file.read_bytes()
    before = api.snapshot()
    post = api.client.post
    _refused(api, post("/api/v1/datasets", content=data, headers={**api.admin, **RAW}), 422, "?name=")
    _refused(api, post("/api/v1/datasets?name=x", content=data, headers={**api.admin, "Content-Type": "text/csv"}),
             415, "unsupported Content-Type text/csv", "application/x-hdf5", "multipart/form-data")
    _refused(api, post("/api/v1/datasets?name=x", content=data, headers=api.admin), 415, "Content-Type none")
    _refused(api, post("/api/v1/datasets", headers=api.admin, data={"name": "x"},
                       files={"other": ("f.hdf5", data)}), 422, "unexpected form field 'other'")
    _refused(api, post("/api/v1/datasets", headers=api.admin, files={"file": ("a.hdf5", data), "name": (None, "x"),
                                                                      "file2": ("b.hdf5", data)}),
             422, "unexpected form field 'file2'")
    boundary = "XyZ"
    form = (f"--{boundary}\r\nContent-Disposition: form-data; name=\"file\"; filename=\"f.hdf5\"\r\n\r\n").encode()
    truncated = form + data[:5000]  # no closing boundary
    _refused(api, post("/api/v1/datasets", content=truncated,
                       headers={**api.admin, "Content-Type": f"multipart/form-data; boundary={boundary}"}),
             400, "closing boundary")
    no_file = f"--{boundary}\r\nContent-Disposition: form-data; name=\"name\"\r\n\r\nx\r\n--{boundary}--\r\n"
    _refused(api, post("/api/v1/datasets", content=no_file.encode(),
                       headers={**api.admin, "Content-Type": f"multipart/form-data; boundary={boundary}"}),
             422, "no 'file' part")
    _refused(api, post("/api/v1/datasets", content=data,
                       headers={**api.admin, "Content-Type": "multipart/form-data"}), 400, "boundary")
    _refused(api, post("/api/v1/datasets", headers=api.admin, data={"name": "n" * 5000},
                       files={"file": ("f.hdf5", data)}), 422, "form field 'name' is longer than 4096 bytes")
    assert api.snapshot() == before


def test_unknown_label_values_are_422(loaded) -> None:
    api, dataset = loaded
    before = api.snapshot()
    url = f"/api/v1/datasets/{dataset['id']}/demos/demo_0/label"
    for body in ({"label": "great"}, {"label": 1}, {"label": "GOOD"}, {}, {"label": "good", "extra": 1}):
        response = api.client.put(url, json=body, headers=api.labeler)
        assert response.status_code == 422, (body, response.text)
        assert "label" in response.json()["detail"] or "extra" in response.json()["detail"]
    response = api.client.put(url, json={"label": "great"}, headers=api.labeler)
    assert response.json()["detail"] == "label: Input should be 'good', 'okay' or 'bad'"
    response = api.client.put(url, content=b"{not json", headers={**api.labeler, "Content-Type": "application/json"})
    assert response.status_code == 422
    response = api.client.post(f"/api/v1/datasets/{dataset['id']}/label-imports",
                               json={"mapping": {"better": "excellent"}}, headers=api.admin)
    _refused(api, response, 422, "mapping.better")
    assert api.snapshot() == before


def test_unknown_ids_are_404(loaded) -> None:
    api, dataset = loaded
    before = api.snapshot()
    ds = dataset["id"]
    get, h = api.client.get, api.admin
    _refused(api, get("/api/v1/datasets/999", headers=h), 404, "no dataset with id 999")
    _refused(api, get("/api/v1/datasets/999/demos", headers=h), 404, "no dataset with id 999")
    _refused(api, get("/api/v1/datasets/999/demos/demo_0", headers=h), 404, "no dataset with id 999")
    _refused(api, get(f"/api/v1/datasets/{ds}/demos/demo_99", headers=h), 404, f"dataset {ds} has no demo 'demo_99'")
    _refused(api, get(f"/api/v1/datasets/{ds}/demos/demo_99/trajectory", headers=h), 404, "no demo 'demo_99'")
    _refused(api, get(f"/api/v1/datasets/{ds}/demos/demo_99/labels", headers=h), 404, "no demo 'demo_99'")
    _refused(api, get("/api/v1/datasets/999/label-counts", headers=h), 404, "no dataset with id 999")
    _refused(api, api.client.put(f"/api/v1/datasets/{ds}/demos/demo_99/label", json={"label": "good"}, headers=h),
             404, "no demo 'demo_99'")
    _refused(api, api.client.put("/api/v1/datasets/999/demos/demo_0/label", json={"label": "good"}, headers=h),
             404, "no dataset with id 999")
    _refused(api, api.client.delete(f"/api/v1/datasets/{ds}/demos/demo_99/label", headers=h), 404, "demo_99")
    _refused(api, api.client.post("/api/v1/datasets/999/label-imports", json={}, headers=h), 404, "999")
    _refused(api, api.client.delete("/api/v1/datasets/999", headers=h), 404, "no dataset with id 999")
    _refused(api, api.client.delete("/api/v1/tokens/999", headers=h), 404, "no token with id 999")
    # a path in a demo name is a route that is not there; a NUL anywhere in the URL is refused up front
    _refused(api, get(f"/api/v1/datasets/{ds}/demos/demo_0%00", headers=h), 400, "NUL character")
    _refused(api, get(f"/api/v1/datasets/{ds}/demos?source=a%00b", headers=h), 400, "NUL character")
    _refused(api, get(f"/api/v1/datasets/{ds}/demos/..%2Fdemo_0", headers=h), 404, "no such resource")
    # an id that is not a number
    assert get("/api/v1/datasets/abc", headers=h).status_code == 422
    assert api.snapshot() == before


def test_oversized_json_is_413(loaded) -> None:
    api, dataset = loaded
    before = api.snapshot()
    url = f"/api/v1/datasets/{dataset['id']}/demos/demo_0/label"
    huge = b'{"label": "good", "pad": "' + b"x" * (2 * 1024 * 1024) + b'"}'
    response = api.client.put(url, content=huge, headers={**api.labeler, "Content-Type": "application/json"})
    _refused(api, response, 413, "larger than the limit of 1048576 bytes")
    chunked = iter([huge[i:i + 65536] for i in range(0, len(huge), 65536)])
    response = api.client.put(url, content=chunked, headers={**api.labeler, "Content-Type": "application/json"})
    _refused(api, response, 413, "DISCERN_MAX_JSON_BYTES")
    response = api.client.post("/api/v1/tokens", content=huge, headers={**api.admin,
                                                                         "Content-Type": "application/json"})
    _refused(api, response, 413, "larger than the limit")
    assert api.snapshot() == before


def test_bad_queries_are_4xx(loaded) -> None:
    api, dataset = loaded
    before = api.snapshot()
    ds, get, h = dataset["id"], api.client.get, api.admin
    _refused(api, get(f"/api/v1/datasets/{ds}/demos?filter_key=nope", headers=h), 422,
             "no filter key 'nope'", "better")
    _refused(api, get(f"/api/v1/datasets/{ds}/demos?sort=score", headers=h), 422, "sort")
    _refused(api, get(f"/api/v1/datasets/{ds}/demos?limit=0", headers=h), 422, "limit")
    _refused(api, get(f"/api/v1/datasets/{ds}/demos?label=great", headers=h), 422, "label")
    _refused(api, get(f"/api/v1/datasets/{ds}/demos/demo_0/trajectory?keys=obs/nope", headers=h), 422,
             "no array 'obs/nope'", "obs/robot0_eef_pos")
    _refused(api, get(f"/api/v1/datasets/{ds}/demos/demo_0/trajectory?stride=0", headers=h), 422, "stride")
    _refused(api, api.client.post(f"/api/v1/datasets/{ds}/label-imports", json={"mapping": {"best": "good"}},
                                  headers=h), 422, "no filter key 'best'")
    _refused(api, api.client.post(f"/api/v1/datasets/{ds}/label-imports", json={"filter_key": "nope"},
                                  headers=h), 422, "no filter key 'nope'")
    _refused(api, api.client.post(f"/api/v1/datasets/{ds}/label-imports", json={"mapping": {}}, headers=h),
             422, "mapping is empty")
    _refused(api, api.client.post(f"/api/v1/datasets/{ds}/label-imports",
                                  json={"mapping": {"better": "good", "familiar_known": "bad"}}, headers=h),
             422, "two different labels", "demo_0")
    _refused(api, api.client.post("/api/v1/tokens", json={"name": "x\x00y", "role": "labeler"}, headers=h),
             422, "NUL")
    _refused(api, api.client.post("/api/v1/tokens", json={"name": "x", "role": "owner"}, headers=h), 422, "role")
    _refused(api, api.client.post("/api/v1/tokens", json={"name": "lena", "role": "labeler"}, headers=h),
             409, "already exists")
    assert api.snapshot() == before


def test_trajectory_over_the_value_limit_is_413(tmp_path, database_url, demo_file) -> None:
    api = start_api(make_settings(tmp_path, database_url, max_trajectory_values=90))
    try:
        dataset = api.upload(demo_file)
        url = f"/api/v1/datasets/{dataset['id']}/demos/demo_0/trajectory"  # 20 steps
        get = api.client.get
        # 20 x 8x8x3 image values, estimated from the index before anything is read
        _refused(api, get(url, params={"keys": "obs/agentview_image"}, headers=api.admin), 413,
                 "3840 values asked for, more than the limit of 90", "larger stride")
        # states (20 x 5): their width is only known once read
        _refused(api, get(url, params={"keys": "states"}, headers=api.admin), 413, "100 values")
        assert get(url, params={"keys": "obs/robot0_eef_pos"}, headers=api.admin).status_code == 200  # 60
        assert get(url, params={"keys": "states", "stride": 2}, headers=api.admin).status_code == 200  # 50
    finally:
        api.client.close()
        api.database.dispose()
