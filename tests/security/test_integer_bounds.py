"""Integers past what the database holds are a 422 naming the parameter, never a 500, and change nothing.

Regression tests for the nine routes a review found answering 500 (SQLite: "Python int too large to convert to
SQLite INTEGER"; PostgreSQL: "integer out of range" from 2**31 on, since ids are INTEGER and bound as such), plus
every other integer parameter, the request bodies' integers and a too-long token name the fuzzing found. Each
runs on SQLite and PostgreSQL (the `api` fixture).
"""

from __future__ import annotations

import dataclasses
import typing
from pathlib import Path
from typing import Any

import pytest

from server.auth.service import create_token
from server.bounds import INT32_MAX, INT64_MAX
from server.errors import Unprocessable
from server.models import Role
from tests.api.conftest import Api
from worker.l2d.config import LIMITS, L2DConfig

# 2**31: the first id PostgreSQL's INTEGER cannot hold; 2**63: the first int SQLite cannot bind; 10**30: far past.
HUGE = [2**31, 2**63, 10**30]


@pytest.fixture
def loaded(api: Api, demo_file: Path) -> tuple[Api, dict]:
    """An API holding a dataset with a label, so "unchanged" covers existing rows too."""
    dataset = api.upload(demo_file)
    response = api.client.put(f"/api/v1/datasets/{dataset['id']}/demos/demo_0/label", json={"label": "good"},
                              headers=api.labeler)
    assert response.status_code == 200, response.text
    return api, dataset


def _refused(response, parameter: str) -> None:  # type: ignore[no-untyped-def]
    assert response.status_code == 422, response.text
    detail = response.json()["detail"]
    assert parameter in detail, detail


# (method, URL template with {n} for the huge number and {ds} for the dataset's id, JSON body, the parameter)
CASES: list[tuple[str, str, dict[str, Any] | None, str]] = [
    ("GET", "/api/v1/datasets/{n}", None, "path.dataset_id"),
    ("GET", "/api/v1/exports/{n}/download", None, "path.export_id"),
    ("GET", "/api/v1/datasets/{ds}/demos?offset={n}", None, "query.offset"),
    ("GET", "/api/v1/jobs?offset={n}", None, "query.offset"),
    ("GET", "/api/v1/exports?offset={n}", None, "query.offset"),
    ("GET", "/api/v1/jobs/{n}/events", None, "path.job_id"),
    ("GET", "/api/v1/jobs/{n}/demos/demo_0/segments", None, "path.job_id"),
    ("POST", "/api/v1/datasets/{n}/label-imports", {}, "path.dataset_id"),
    ("PUT", "/api/v1/datasets/{n}/demos/demo_0/label", {"label": "bad"}, "path.dataset_id"),
]


@pytest.mark.parametrize(("method", "url", "body", "parameter"), CASES,
                         ids=[f"{m} {u.split('?')[0]}{'?offset' if '?' in u else ''}" for m, u, _, _ in CASES])
def test_the_nine_routes_refuse_huge_integers(loaded, method: str, url: str, body: dict | None,
                                              parameter: str) -> None:
    api, dataset = loaded
    before = api.snapshot()
    for n in HUGE:
        if parameter == "query.offset" and n < INT64_MAX:
            continue  # offsets are BIGINT: 2**31 is a fine (empty) page
        response = api.client.request(method, url.format(n=n, ds=dataset["id"]), json=body, headers=api.admin)
        _refused(response, parameter)
    assert api.snapshot() == before


def test_the_largest_values_allowed_work(loaded) -> None:
    """The bounds sit at the database's limits, not below them: the largest id is a plain 404 on both backends, the
    largest offset an empty page."""
    api, dataset = loaded
    before = api.snapshot()
    get = api.client.get
    assert get(f"/api/v1/datasets/{INT32_MAX}", headers=api.admin).status_code == 404
    assert get(f"/api/v1/jobs/{INT32_MAX}/demos/demo_0/segments", headers=api.admin).status_code == 404
    page = get(f"/api/v1/datasets/{dataset['id']}/demos", params={"offset": INT64_MAX}, headers=api.admin)
    assert page.status_code == 200, page.text
    assert page.json()["items"] == [] and page.json()["total"] == 12
    for url in ("/api/v1/jobs", "/api/v1/exports", "/api/v1/recordings"):
        assert get(url, params={"offset": INT64_MAX}, headers=api.admin).json()["items"] == []
    assert api.snapshot() == before


def test_every_other_integer_parameter_is_bounded(loaded) -> None:
    api, dataset = loaded
    before = api.snapshot()
    ds, n, h = dataset["id"], 2**63, api.admin
    request = api.client.request
    for method, url, parameter in [
        ("DELETE", f"/api/v1/tokens/{n}", "path.token_id"),
        ("DELETE", f"/api/v1/datasets/{n}", "path.dataset_id"),
        ("GET", f"/api/v1/datasets/{n}/demos/demo_0", "path.dataset_id"),
        ("GET", f"/api/v1/datasets/{n}/label-counts", "path.dataset_id"),
        ("GET", f"/api/v1/datasets/{ds}/demos/demo_0/frames/agentview_image/{n}", "path.step"),
        ("GET", f"/api/v1/jobs?dataset_id={n}", "query.dataset_id"),
        ("GET", f"/api/v1/jobs/{n}", "path.job_id"),
        ("POST", f"/api/v1/jobs/{n}/cancel", "path.job_id"),
        ("GET", f"/api/v1/jobs/{n}/ranking", "path.job_id"),
        ("GET", f"/api/v1/jobs/{ds}/ranking?offset={n}", "query.offset"),
        ("GET", f"/api/v1/exports/{n}", "path.export_id"),
        ("GET", f"/api/v1/exports?job_id={n}", "query.job_id"),
        ("GET", f"/api/v1/recordings/{n}", "path.recording_id"),
        ("GET", f"/api/v1/recordings/{n}/recording.rrd", "path.recording_id"),
        ("GET", f"/api/v1/recordings?job_id={n}", "query.job_id"),
        ("GET", f"/api/v1/jobs/{n}/recording.rrd", "path.job_id"),
        ("GET", f"/api/v1/jobs/{n}/demos/demo_0/recording.rrd", "path.job_id"),
    ]:
        _refused(request(method, url, headers=h), parameter)
    post = api.client.post
    for url, body, parameter in [
        ("/api/v1/jobs", {"dataset_id": n}, "dataset_id"),
        ("/api/v1/jobs", {"dataset_id": ds, "target_dataset_id": n}, "target_dataset_id"),
        ("/api/v1/jobs", {"kind": "score", "dataset_id": ds, "model_job_id": n}, "model_job_id"),
        ("/api/v1/jobs", {"dataset_id": ds, "hyperparameters": {"seed": n}}, "seed: must be at most 4294967295"),
        ("/api/v1/jobs", {"dataset_id": ds, "hyperparameters": {"critic_steps": n}}, "critic_steps: must be at most"),
        ("/api/v1/jobs", {"dataset_id": ds, "hyperparameters": {"tremor_pairs": 1e300}}, "tremor_pairs"),
        ("/api/v1/exports", {"job_id": n, "top_k": 1}, "job_id"),
        ("/api/v1/exports", {"job_id": 1, "top_k": n}, "top_k"),
        ("/api/v1/recordings", {"job_id": n}, "job_id"),
    ]:
        _refused(post(url, json=body, headers=h), parameter)
    assert api.snapshot() == before


def test_every_integer_hyperparameter_has_an_upper_bound() -> None:
    hints = typing.get_type_hints(L2DConfig)
    ints = {f.name for f in dataclasses.fields(L2DConfig) if hints[f.name] in (int, int | None)}
    assert {name for name in ints if name not in LIMITS or LIMITS[name].maximum is None} == set()


def test_a_token_name_longer_than_its_column_is_422(loaded) -> None:
    """Found by the schemathesis run on PostgreSQL: not an integer but the same kind of failure, a 101-200
    character token name passed validation and PostgreSQL refused it (varchar(100)) with a 500."""
    api, _ = loaded
    before = api.snapshot()
    response = api.client.post("/api/v1/tokens", json={"name": "n" * 101, "role": "labeler"}, headers=api.admin)
    _refused(response, "name")
    with api.database.transaction() as session, pytest.raises(Unprocessable, match="at most 100"):
        create_token(session, "n" * 150, Role.labeler)  # the CLI's way in
    assert api.snapshot() == before
    response = api.client.post("/api/v1/tokens", json={"name": "n" * 100, "role": "labeler"}, headers=api.admin)
    assert response.status_code == 201, response.text
