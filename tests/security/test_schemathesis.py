"""Schemathesis against the app's own OpenAPI document: no operation answers a 5xx, whatever it is sent.

The app runs in-process (schemathesis' ASGI transport: `case.call_and_validate(app=...)`, no server) on SQLite,
holding real rows for the generated requests to find: a dataset with labels, a succeeded train job with its
ranking and recording, and a succeeded export. Every operation gets schemathesis' coverage phase (boundary values,
one past each bound, wrong types, unexpected methods) and a seeded fuzzing phase of MAX_EXAMPLES requests, positive
and negative, and fails on any 5xx (`not_a_server_error`; an exception the app does not handle fails it too). Jobs
the requests submit are only queued: nothing consumes the queue after the setup, so no generated job runs. About
30 s on 2 cores.

The schema comes from `from_dict` at import, not `schemathesis.pytest.from_fixture`: that lazy loader sets
`request.node._nodeid`, which pytest 9 no longer has. PostgreSQL refuses some values SQLite takes (ids from 2**31
on); tests/security/test_integer_bounds.py checks those on both backends.
"""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import timedelta
from pathlib import Path

import hypothesis
import pytest
import schemathesis
from hypothesis import strategies as st
from schemathesis.checks import not_a_server_error

from server.app import create_app
from server.auth.service import list_tokens
from server.bounds import INT32_MAX, INT64_MAX
from tests.api.conftest import Api, make_settings, start_api, write_demo_file
from tests.api.jobtools import SMALL_FILE_KEYS, TINY

SEED = 20250115
MAX_EXAMPLES = 25  # fuzzing examples per operation, on top of the coverage phase's
DEADLINE = timedelta(seconds=20)  # per generated request, generous for 2 busy cores; a hung request fails


@dataclass
class Fuzzed:
    api: Api
    token_id: int  # the token the run authenticates with: revoking it would turn every later request into a 401
    dataset_id: int


def _ok(response, status: int = 200) -> dict:  # type: ignore[no-untyped-def]
    assert response.status_code == status, response.text
    return response.json()


@pytest.fixture(scope="module")
def fuzzed(tmp_path_factory: pytest.TempPathFactory, _sqlite_template: Path, demo_file: Path) -> Iterator[Fuzzed]:
    """One app for every operation (setting it up trains a model): each operation's requests see what the
    earlier ones left, as a long-running server would."""
    tmp_path = tmp_path_factory.mktemp("fuzzed")
    db = tmp_path / "discern.db"
    shutil.copyfile(_sqlite_template, db)
    api = start_api(make_settings(tmp_path, f"sqlite:///{db}"))
    post = api.client.post
    dataset = api.upload(demo_file)
    _ok(post(f"/api/v1/datasets/{dataset['id']}/label-imports", json={"filter_key": "familiar_known"},
             headers=api.admin))
    _ok(api.client.put(f"/api/v1/datasets/{dataset['id']}/demos/demo_1/label", json={"label": "bad"},
                       headers=api.labeler))
    queue = api.run_jobs_here()
    job = _ok(post("/api/v1/jobs", json={"dataset_id": dataset["id"], "hyperparameters": {
        **TINY, "obs_keys": SMALL_FILE_KEYS}}, headers=api.admin), 201)
    queue.run_pending()  # the training, then the recording of its ranking it queues
    _ok(post("/api/v1/exports", json={"job_id": job["id"], "top_k": 3}, headers=api.admin), 201)
    queue.run_pending()
    jobs = _ok(api.client.get("/api/v1/jobs", headers=api.admin))["items"]
    assert {j["status"] for j in jobs} == {"succeeded"}, jobs
    with api.database.transaction() as session:
        token_id = next(t.id for t in list_tokens(session) if t.name == "root")
    yield Fuzzed(api, token_id, dataset["id"])
    api.client.close()
    api.database.dispose()


def _openapi_document() -> dict:
    """The app's OpenAPI document, from a throwaway app: pytest needs the operations when it collects the tests,
    before any fixture runs. The document depends only on the routes, so it is the one the fixture's app serves."""
    with tempfile.TemporaryDirectory() as tmp:
        app = create_app(make_settings(Path(tmp), f"sqlite:///{tmp}/schema.db", auto_migrate=True))
        try:
            return app.openapi()
        finally:
            app.state.database.dispose()
            app.state.queue.close()


def _hdf5_bodies() -> st.SearchStrategy[bytes]:
    """Raw upload bodies (schemathesis has no generator for application/x-hdf5): a small valid file, the same file
    cut short, bytes behind an HDF5 signature, and any bytes."""
    with tempfile.TemporaryDirectory() as tmp:
        valid = write_demo_file(Path(tmp) / "fuzz.hdf5", n_demos=3, seed=7).read_bytes()
    return st.one_of(st.sampled_from([valid, valid[: len(valid) // 2]]),
                     st.binary(max_size=256).map(lambda tail: b"\x89HDF\r\n\x1a\n" + tail), st.binary(max_size=256))


schemathesis.openapi.media_type("application/x-hdf5", _hdf5_bodies())
CONFIG = schemathesis.Config.from_dict({
    "seed": SEED,
    "generation": {"mode": "all", "max-examples": MAX_EXAMPLES, "deterministic": True, "database": "none",
                   "with-security-parameters": False},
    "phases": {"examples": {"enabled": False}, "coverage": {"enabled": True}, "fuzzing": {"enabled": True},
               "stateful": {"enabled": False}},
    "checks": {"enabled": False, "not_a_server_error": {"enabled": True}},
    # An event stream of a job that never finishes (one a request queued) would never end.
    "request-timeout": 5,
    # An upload is checked, stored and indexed before it answers: on loaded CI cores the first took over 5 s.
    "operations": [{"include-name": "POST /api/v1/datasets", "request-timeout": 60}],
})
DOCUMENT = _openapi_document()
schema = schemathesis.openapi.from_dict(DOCUMENT, config=CONFIG)


def _destroys_the_fixture(case, fuzzed: Fuzzed) -> bool:  # type: ignore[no-untyped-def]
    """Revoking the run's own token or deleting its dataset would leave every later operation nothing to find.
    (The coverage phase sends path parameters as strings, the fuzzing phase as numbers.)"""
    params = {name: str(value) for name, value in (case.path_parameters or {}).items()}
    if case.method.upper() != "DELETE":
        return False
    return (case.operation.path == "/api/v1/tokens/{token_id}" and params["token_id"] == str(fuzzed.token_id)) or (
        case.operation.path == "/api/v1/datasets/{dataset_id}" and params["dataset_id"] == str(fuzzed.dataset_id))


@hypothesis.settings(deadline=DEADLINE, max_examples=MAX_EXAMPLES, derandomize=True, database=None,
                     suppress_health_check=list(hypothesis.HealthCheck))
@schema.parametrize()
def test_no_operation_answers_5xx(case, fuzzed: Fuzzed) -> None:  # type: ignore[no-untyped-def]
    hypothesis.assume(not _destroys_the_fixture(case, fuzzed))
    case.call_and_validate(app=fuzzed.api.app, headers=fuzzed.api.admin, checks=[not_a_server_error])


def _integers(node: object, where: str) -> Iterator[tuple[str, dict]]:
    """Every integer schema under node, named by where it is; `$ref`s into the components are followed."""
    if isinstance(node, list):
        for item in node:
            yield from _integers(item, where)
    elif isinstance(node, dict):
        if "$ref" in node:
            yield from _integers(DOCUMENT["components"]["schemas"][node["$ref"].rsplit("/", 1)[1]], where)
            return
        if node.get("type") == "integer":
            yield where, node
        for key, value in node.items():
            if key == "properties":
                for name, field in value.items():
                    yield from _integers(field, f"{where}.{name}")
            else:
                yield from _integers(value, where)


def test_every_integer_a_request_sends_is_bounded() -> None:
    """The fuzzing above sends one past each bound, but seldom a huge number where there is no bound at all: this
    is what catches a parameter or body field that lost its bound. Ids stop at INTEGER's limit, the rest at BIGINT's."""
    found = []
    for path, methods in DOCUMENT["paths"].items():
        for method, operation in methods.items():
            label = f"{method.upper()} {path}"
            for parameter in operation.get("parameters", []):
                found += _integers(parameter["schema"], f"{label} {parameter['in']}.{parameter['name']}")
            found += _integers(operation.get("requestBody", {}), f"{label} body")
    assert len(found) > 40
    unbounded = [where for where, node in found if "minimum" not in node or "maximum" not in node]
    too_high = [where for where, node in found
                if node.get("maximum", 0) > (INT32_MAX if where.endswith("_id") else INT64_MAX)]
    assert unbounded == [] and too_high == []
