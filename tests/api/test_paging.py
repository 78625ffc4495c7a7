"""Every list route pages the same way, through the one `PageDep` dependency (server/paging.py): `offset` and
`limit` query parameters with the same bounds and defaults, the same 422 naming the parameter out of bounds, and
the paging echoed in the answer."""

from __future__ import annotations

from pathlib import Path

from server.bounds import INT64_MAX, MAX_PAGE
from server.paging import DEFAULT_LIMIT
from tests.api.conftest import Api

LIST_ROUTES = {
    "/api/v1/datasets/{dataset_id}/demos",
    "/api/v1/datasets/{dataset_id}/suggested-order",
    "/api/v1/jobs",
    "/api/v1/jobs/{job_id}/ranking",
    "/api/v1/exports",
    "/api/v1/recordings",
    "/api/v1/policy-checks",
}
PAGING = {
    "offset": {"type": "integer", "minimum": 0, "maximum": INT64_MAX, "default": 0},
    "limit": {"type": "integer", "minimum": 1, "maximum": MAX_PAGE, "default": DEFAULT_LIMIT},
}


def _answer_schema(document: dict, operation: dict) -> dict:
    schema = operation["responses"].get("200", {}).get("content", {}).get("application/json", {}).get("schema", {})
    return document["components"]["schemas"][schema["$ref"].rsplit("/", 1)[1]] if "$ref" in schema else schema


def test_every_list_route_declares_offset_and_limit_alike(api: Api) -> None:
    document = api.app.openapi()
    pages = {path for path, methods in document["paths"].items() if "get" in methods
             and {"items", "total", "offset", "limit"} <= set(_answer_schema(document, methods["get"])
                                                              .get("properties", {}))}
    assert pages == LIST_ROUTES
    for path in LIST_ROUTES:
        parameters = {p["name"]: p for p in document["paths"][path]["get"]["parameters"]}
        for name, expected in PAGING.items():
            assert parameters[name]["in"] == "query" and not parameters[name]["required"], path
            assert {k: parameters[name]["schema"].get(k) for k in expected} == expected, (path, name)


def test_paging_out_of_bounds_is_a_422_naming_it_on_every_list_route(api: Api) -> None:
    """Validated before the route runs, so no dataset or job needs to exist."""
    for path in LIST_ROUTES:
        url = path.replace("{dataset_id}", "1").replace("{job_id}", "1")
        for query, parameter in [({"limit": 0}, "query.limit"), ({"limit": MAX_PAGE + 1}, "query.limit"),
                                 ({"offset": -1}, "query.offset"), ({"offset": INT64_MAX + 1}, "query.offset"),
                                 ({"limit": "ten"}, "query.limit")]:
            response = api.client.get(url, params=query, headers=api.admin)
            assert response.status_code == 422, (url, query, response.text)
            assert parameter in response.json()["detail"], (url, query, response.text)


def test_the_page_echoes_its_offset_and_limit(api: Api, demo_file: Path) -> None:
    dataset = api.upload(demo_file)
    for url in (f"/api/v1/datasets/{dataset['id']}/demos", "/api/v1/jobs", "/api/v1/exports",
                "/api/v1/recordings"):
        page = api.client.get(url, headers=api.admin).json()
        assert (page["offset"], page["limit"]) == (0, DEFAULT_LIMIT), url
        page = api.client.get(url, params={"offset": 3, "limit": 2}, headers=api.admin).json()
        assert (page["offset"], page["limit"]) == (3, 2), url
    demos = api.client.get(f"/api/v1/datasets/{dataset['id']}/demos", params={"offset": 3, "limit": 2},
                           headers=api.admin).json()
    assert len(demos["items"]) == 2 and demos["total"] == 12
