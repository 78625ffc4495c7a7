"""Exports are numbered on their own, per ranking (issue 18, item 7): a ranking's first export is its export 1,
whatever job ids the rankings, recordings and other exports took before it (ids are shared by every kind)."""

from __future__ import annotations

from pathlib import Path

from tests.api.conftest import Api


def _ranking(api: Api, dataset_id: int) -> int:
    """A label-free ranking (nothing to fit), run at once."""
    response = api.client.post("/api/v1/jobs", json={"dataset_id": dataset_id, "method": "length"},
                               headers=api.admin)
    assert response.status_code == 201, response.text
    api.app.state.queue.run_pending()
    return response.json()["id"]


def test_exports_are_numbered_per_ranking_not_by_job_id(api: Api, demo_file: Path) -> None:
    api.run_jobs_here()
    dataset = api.upload(demo_file)["id"]
    first, second = _ranking(api, dataset), _ranking(api, dataset)

    def export(job_id: int, k: int) -> dict:
        response = api.client.post("/api/v1/exports", json={"job_id": job_id, "top_k": k}, headers=api.admin)
        assert response.status_code == 201, response.text
        return response.json()

    a1, b1, a2 = export(first, 1), export(second, 2), export(first, 3)
    assert (a1["number"], b1["number"], a2["number"]) == (1, 1, 2)
    assert a1["id"] > first and a1["id"] != a1["number"]  # the id is the job's; the number is the export's
    listed = api.client.get("/api/v1/exports", params={"job_id": first}, headers=api.labeler).json()["items"]
    assert [(e["id"], e["number"]) for e in listed] == [(a2["id"], 2), (a1["id"], 1)]  # newest first
    everything = api.client.get("/api/v1/exports", headers=api.labeler).json()["items"]
    assert {e["id"]: e["number"] for e in everything} == {a1["id"]: 1, b1["id"]: 1, a2["id"]: 2}
    assert api.client.get(f"/api/v1/exports/{a2['id']}", headers=api.labeler).json()["number"] == 2
