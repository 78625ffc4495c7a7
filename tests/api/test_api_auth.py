"""Tokens and roles: every route but health needs a token; admin-only routes refuse labelers."""

from __future__ import annotations

import re
import time

import pytest
from typer.testing import CliRunner

from server.app import BindRefused, check_bind
from server.auth.deps import RecentTokens
from server.auth.service import Principal, ensure_first_admin, hash_token
from server.models import Role, Token
from tests.api.conftest import Api, make_settings, start_api

# Routes a labeler may call: reading and labeling. Everything else is admin-only.
LABELER_ROUTES = {
    ("GET", "/api/v1/me"),
    ("GET", "/api/v1/datasets"),
    ("GET", "/api/v1/datasets/sample"),
    ("GET", "/api/v1/datasets/{dataset_id}"),
    ("GET", "/api/v1/datasets/{dataset_id}/demos"),
    ("GET", "/api/v1/datasets/{dataset_id}/demos/{demo}"),
    ("GET", "/api/v1/datasets/{dataset_id}/demos/{demo}/trajectory"),
    ("GET", "/api/v1/datasets/{dataset_id}/demos/{demo}/labels"),
    ("GET", "/api/v1/datasets/{dataset_id}/label-counts"),
    ("GET", "/api/v1/datasets/{dataset_id}/suggested-order"),
    ("GET", "/api/v1/datasets/{dataset_id}/label-next"),
    ("GET", "/api/v1/datasets/{dataset_id}/label-agreement"),
    ("GET", "/api/v1/datasets/{dataset_id}/labeling-settings"),
    ("PUT", "/api/v1/datasets/{dataset_id}/demos/{demo}/label"),
    ("DELETE", "/api/v1/datasets/{dataset_id}/demos/{demo}/label"),
    ("GET", "/api/v1/jobs"),
    ("GET", "/api/v1/jobs/hyperparameters"),
    ("GET", "/api/v1/exports"),
    ("GET", "/api/v1/recordings"),
    ("GET", "/api/v1/policy-checks"),
}
# Reading a job's results (and recording them): a labeler may, and tests/api/test_jobs.py reads them all with a labeler's token
# (they need a finished job, which the tests here do not make).
LABELER_JOB_READS = {
    ("GET", "/api/v1/jobs/{job_id}"),
    ("GET", "/api/v1/jobs/{job_id}/events"),
    ("GET", "/api/v1/jobs/{job_id}/ranking"),
    ("GET", "/api/v1/jobs/{job_id}/demos/{demo}/segments"),
    ("GET", "/api/v1/exports/{export_id}"),
    ("GET", "/api/v1/exports/{export_id}/download"),
    ("GET", "/api/v1/datasets/{dataset_id}/demos/{demo}/frames/{key}/{step}"),  # test_api_demos.py
    # Recordings only show a ranking that exists, so any role may make one or stop one
    # (tests/api/test_recordings.py does both with a labeler's token).
    ("POST", "/api/v1/recordings"),
    ("POST", "/api/v1/recordings/{recording_id}/cancel"),
    ("GET", "/api/v1/recordings/{recording_id}"),
    ("GET", "/api/v1/recordings/{recording_id}/recording.rrd"),
    ("GET", "/api/v1/jobs/{job_id}/recording.rrd"),
    ("GET", "/api/v1/jobs/{job_id}/demos/{demo}/recording.rrd"),
    # Batch labels and undo are labeling: tests/api/test_team_labeling.py makes both with a labeler's token.
    ("POST", "/api/v1/datasets/{dataset_id}/label-batches"),
    ("POST", "/api/v1/datasets/{dataset_id}/label-undo"),
    # A demo's video: watching it is labeling, and the first look queues its rendering
    # (tests/api/test_videos.py reads both with a labeler's token).
    ("GET", "/api/v1/datasets/{dataset_id}/demos/{demo}/video"),
    ("GET", "/api/v1/datasets/{dataset_id}/demos/{demo}/video.mp4"),
    # A policy check's results and rollout videos are reads (tests/api/test_policy_checks.py reads them with a
    # labeler's token); making or stopping one is an admin's.
    ("GET", "/api/v1/policy-checks/{check_id}"),
    ("GET", "/api/v1/policy-checks/{check_id}/videos/{name}"),
}
PUBLIC_ROUTES = {("GET", "/api/v1/health")}


def _routes(api: Api) -> list[tuple[str, str]]:
    """Every API route, from the OpenAPI document (which lists what the app serves)."""
    paths = api.app.openapi()["paths"]
    return sorted((method.upper(), path) for path, methods in paths.items() for method in methods
                  if path.startswith("/api/v1"))


def _call(api: Api, method: str, path: str, headers: dict[str, str]):  # type: ignore[no-untyped-def]
    url = path.replace("{dataset_id}", "1").replace("{demo}", "demo_0").replace("{token_id}", "1")
    url = url.replace("{job_id}", "1").replace("{export_id}", "1").replace("{recording_id}", "1")
    url = url.replace("{check_id}", "1").replace("{name}", "rollout_0.mp4")
    url = url.replace("{key}", "agentview_image").replace("{step}", "0")
    body = {"label": "good"} if method == "PUT" else {"name": "someone", "role": "labeler"}
    kwargs = {"json": body} if method in ("PUT", "POST") else {}
    return api.client.request(method, url, headers=headers, **kwargs)


def test_the_route_table_is_the_one_these_tests_know(api: Api) -> None:
    """A new route must be classified here, so the role checks below cover it."""
    routes = set(_routes(api))
    assert LABELER_ROUTES <= routes
    assert PUBLIC_ROUTES <= routes
    assert LABELER_JOB_READS <= routes
    admin_only = routes - LABELER_ROUTES - LABELER_JOB_READS - PUBLIC_ROUTES
    assert admin_only == {
        ("POST", "/api/v1/datasets"), ("DELETE", "/api/v1/datasets/{dataset_id}"),
        ("POST", "/api/v1/datasets/sample"),
        ("POST", "/api/v1/datasets/{dataset_id}/label-imports"),
        ("PUT", "/api/v1/datasets/{dataset_id}/labeling-settings"),
        ("POST", "/api/v1/datasets/{dataset_id}/videos"),
        ("GET", "/api/v1/tokens"), ("POST", "/api/v1/tokens"), ("DELETE", "/api/v1/tokens/{token_id}"),
        ("POST", "/api/v1/jobs"), ("POST", "/api/v1/jobs/{job_id}/cancel"),
        ("POST", "/api/v1/exports"), ("POST", "/api/v1/exports/{export_id}/cancel"),
        ("POST", "/api/v1/policy-checks"), ("POST", "/api/v1/policy-checks/{check_id}/cancel"),
    }


def test_every_route_but_health_is_401_without_a_valid_token(api: Api, demo_file) -> None:
    api.upload(demo_file)
    before = api.snapshot()
    for method, path in _routes(api):
        if (method, path) in PUBLIC_ROUTES:
            continue
        for headers, phrase in (({}, "missing bearer token"),
                                ({"Authorization": "Bearer dsc_not-a-real-token"}, "invalid bearer token"),
                                ({"Authorization": "Basic cm9vdDpyb290"}, "missing bearer token"),
                                ({"Authorization": f"Bearer {'x' * 64}"}, "invalid bearer token")):
            response = _call(api, method, path, headers)
            assert response.status_code == 401, (method, path, headers, response.text)
            assert phrase in response.json()["detail"]
            assert response.headers["www-authenticate"] == "Bearer"
    assert api.snapshot() == before
    health = api.client.get("/api/v1/health")
    assert health.status_code == 200
    assert health.json()["status"] == "ok"


def test_admin_routes_are_403_for_a_labeler(api: Api, demo_file) -> None:
    api.upload(demo_file)
    before = api.snapshot()
    for method, path in _routes(api):
        if (method, path) in LABELER_ROUTES | LABELER_JOB_READS | PUBLIC_ROUTES:
            continue
        response = _call(api, method, path, api.labeler)
        assert response.status_code == 403, (method, path, response.text)
        assert response.json()["detail"] == "this needs the admin role; token 'lena' has role labeler"
    upload = api.client.post("/api/v1/datasets?name=x", content=demo_file.read_bytes(),
                             headers={**api.labeler, "Content-Type": "application/x-hdf5"})
    assert upload.status_code == 403
    assert api.snapshot() == before


def test_a_labeler_can_read_and_label(api: Api, demo_file) -> None:
    api.upload(demo_file)
    for method, path in sorted(LABELER_ROUTES):
        response = _call(api, method, path, api.labeler)
        assert response.status_code == 200, (method, path, response.text)
    assert api.client.get("/api/v1/me", headers=api.labeler).json() == {"name": "lena", "role": "labeler"}


def test_tokens_over_http(api: Api) -> None:
    created = api.client.post("/api/v1/tokens", json={"name": "Ada", "role": "labeler"}, headers=api.admin)
    assert created.status_code == 201, created.text
    body = created.json()
    assert body["name"] == "Ada" and body["role"] == "labeler"
    assert re.fullmatch(r"dsc_[A-Za-z0-9_-]{43}", body["token"])
    assert body["token"].startswith(body["prefix"])
    ada = {"Authorization": f"Bearer {body['token']}"}
    assert api.client.get("/api/v1/me", headers=ada).json() == {"name": "Ada", "role": "labeler"}

    listed = api.client.get("/api/v1/tokens", headers=api.admin).json()
    assert [t["name"] for t in listed] == ["root", "lena", "Ada"]
    assert all("token" not in t for t in listed)
    # only the hash is stored
    with api.database.transaction(write=False) as session:
        stored = {t.name: t.token_hash for t in session.query(Token)}
    assert stored["Ada"] == hash_token(body["token"])
    assert body["token"] not in repr(api.snapshot())

    assert api.client.delete(f"/api/v1/tokens/{body['id']}", headers=api.admin).status_code == 204
    gone = api.client.get("/api/v1/me", headers=ada)
    assert gone.status_code == 401
    assert "invalid bearer token" in gone.json()["detail"]


def test_auth_disabled_acts_as_admin(tmp_path, database_url) -> None:
    api = start_api(make_settings(tmp_path, database_url, auth_enabled=False))
    try:
        assert api.client.get("/api/v1/me").json() == {"name": "anonymous", "role": "admin"}
        assert api.client.get("/api/v1/tokens").status_code == 200
    finally:
        api.client.close()
        api.database.dispose()


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.5", "::", "example.org", "10.0.0.1"])
def test_no_binding_beyond_loopback_without_auth(host) -> None:
    with pytest.raises(BindRefused, match="refusing to listen on .* with auth disabled"):
        check_bind(host, auth_enabled=False)
    check_bind(host, auth_enabled=True)


@pytest.mark.parametrize("host", ["127.0.0.1", "127.1.2.3", "::1", "localhost"])
def test_loopback_without_auth_is_allowed(host) -> None:
    check_bind(host, auth_enabled=False)


def test_first_admin_only_on_an_empty_token_table(tmp_path, database_url) -> None:
    api = start_api(make_settings(tmp_path, database_url))
    try:
        assert ensure_first_admin(api.database) is None  # root and lena exist
        with api.database.transaction() as session:
            session.query(Token).delete()
        value = ensure_first_admin(api.database)
        assert value is not None
        headers = {"Authorization": f"Bearer {value}"}
        assert api.client.get("/api/v1/me", headers=headers).json() == {"name": "admin", "role": "admin"}
        assert ensure_first_admin(api.database) is None
    finally:
        api.client.close()
        api.database.dispose()


def test_cli_token_create_prints_a_working_token(tmp_path, database_url, monkeypatch) -> None:
    from server.cli import app as cli
    from server.settings import get_settings

    api = start_api(make_settings(tmp_path, database_url))
    monkeypatch.setenv("DISCERN_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.setenv("DISCERN_DATABASE_URL", database_url)
    get_settings.cache_clear()
    try:
        runner = CliRunner()
        result = runner.invoke(cli, ["token", "create", "--name", "Grace", "--role", "admin"])
        assert result.exit_code == 0, result.output
        value = result.stdout.strip()
        assert f"Sign in: {get_settings().base_url()}/#token={value}" in result.stderr  # a URL to hand on
        me = api.client.get("/api/v1/me", headers={"Authorization": f"Bearer {value}"})
        assert me.json() == {"name": "Grace", "role": "admin"}
        duplicate = runner.invoke(cli, ["token", "create", "--name", "Grace", "--role", "admin"])
        assert duplicate.exit_code == 2
        assert "already exists" in duplicate.output
        bad_role = runner.invoke(cli, ["token", "create", "--name", "X", "--role", "owner"])
        assert bad_role.exit_code == 2
        assert "unknown role 'owner'" in bad_role.output
        listed = runner.invoke(cli, ["token", "list"])
        assert [line.split("\t")[1] for line in listed.stdout.splitlines()] == ["root", "lena", "Grace"]
        deleted = time.monotonic()
        assert runner.invoke(cli, ["token", "delete", "--name", "Grace"]).exit_code == 0
        # The running server saw the token valid a moment ago and checks it again within a second.
        ttl = api.app.state.recent_tokens.ttl
        while api.client.get("/api/v1/me", headers={"Authorization": f"Bearer {value}"}).status_code == 200:
            assert time.monotonic() - deleted < ttl, "a token deleted from the CLI still worked after the ttl"
            time.sleep(0.05)
        assert api.client.get("/api/v1/me", headers={"Authorization": f"Bearer {value}"}).status_code == 401
    finally:
        get_settings.cache_clear()
        api.client.close()
        api.database.dispose()


def test_cli_serve_refuses_a_public_address_without_auth(tmp_path, monkeypatch) -> None:
    from server.cli import app as cli
    from server.settings import get_settings

    monkeypatch.setenv("DISCERN_DATA_DIR", str(tmp_path / "data"))
    monkeypatch.setenv("DISCERN_AUTH_ENABLED", "false")
    get_settings.cache_clear()
    try:
        result = CliRunner().invoke(cli, ["serve", "--host", "0.0.0.0", "--port", "8765"])
    finally:
        get_settings.cache_clear()
    assert result.exit_code == 2
    assert "refusing to listen on 0.0.0.0 with auth disabled" in result.output
    assert not (tmp_path / "data").exists()  # refused before touching anything


def test_recent_tokens_are_kept_a_bounded_time_and_number() -> None:
    recent = RecentTokens(ttl=0.3, size=2)
    ada, bob = Principal("Ada", Role.labeler, 1), Principal("Bob", Role.admin, 2)
    recent.put("a", ada)
    recent.put("b", bob)
    assert recent.get("a") == ada  # now the most recent of the two
    recent.put("c", bob)
    assert recent.get("b") is None and recent.get("a") == ada and recent.get("c") == bob  # the oldest went
    time.sleep(0.35)
    assert recent.get("a") is None  # looked up again once the ttl has passed
    recent.put("a", ada)
    recent.forget()
    assert recent.get("a") is None


def test_an_unknown_token_is_refused_every_time(api: Api) -> None:
    made_up = {"Authorization": "Bearer dsc_" + "x" * 43}
    for _ in range(3):
        refused = api.client.get("/api/v1/me", headers=made_up)
        assert refused.status_code == 401 and "invalid bearer token" in refused.json()["detail"]
