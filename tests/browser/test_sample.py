"""The sample dataset in the browser: a fresh `discern serve` with no dataset offers it, a labeler is told whom to
ask, and an admin's click shows the job's progress until the new dataset is in the list.

The server's samples folder holds a file already, as after `discern quickstart`, so the job stores it in seconds
instead of simulating for a minute (tests/api/test_sample_dataset.py generates one for real)."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.api.conftest import write_demo_file
from tests.browser.conftest import CHROMIUM, SERVER_ENV, VIEWPORT, Site, serving
from tests.browser.test_web_ui import sign_in

pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium (apt-get install chromium)")
sync_api = pytest.importorskip("playwright.sync_api")
expect = sync_api.expect


@pytest.fixture
def empty_site(tmp_path: Path) -> Iterator[Site]:
    """A server of its own, with no dataset; its sample (one demo per operator) is in its samples folder."""
    (tmp_path / "data" / "samples").mkdir(parents=True)
    write_demo_file(tmp_path / "data" / "samples" / "lift_mh_1x6_seed0.hdf5")  # stands in for quickstart's file
    with serving(tmp_path / "data", {**SERVER_ENV, "DISCERN_SAMPLE_PER_OPERATOR": "1"}) as running:
        yield running


@pytest.mark.timeout(300)
def test_a_click_adds_the_sample_dataset_to_an_empty_server(page, browser, empty_site: Site) -> None:  # type: ignore[no-untyped-def]
    site = empty_site
    made = site.api.post("/api/v1/tokens", json={"name": "lena", "role": "labeler"})
    assert made.status_code == 201, made.text
    labeler = browser.new_context(viewport=VIEWPORT).new_page()
    try:
        sign_in(labeler, site, made.json()["token"], name="lena")
        card = labeler.get_by_test_id("sample-card")
        expect(card).to_contain_text("6 simulated Lift demos from 6 scripted operators of known quality")
        expect(card).to_contain_text("Adding it needs the admin role: ask admin.")
        expect(card.get_by_role("button")).to_have_count(0)
    finally:
        labeler.context.close()

    sign_in(page, site)
    card = page.get_by_test_id("sample-card")
    expect(card.get_by_role("heading")).to_have_text("Try a sample dataset")
    expect(card).to_contain_text("labels can be imported from them")
    expect(page.get_by_role("table", name="Datasets")).to_have_count(0)
    # What the card shows while the job runs, kept as it appears (the job may be done within a second).
    page.evaluate("""() => {
      window.sampleShown = [];
      const box = document.querySelector('[data-testid=sample-progress]');
      new MutationObserver(() => {
        const bar = box.querySelector('progress');
        if (bar) window.sampleShown.push(box.textContent);
      }).observe(box, { childList: true, subtree: true });
    }""")
    card.get_by_role("button", name="Add the sample dataset").click()
    row = page.get_by_role("table", name="Datasets").locator("tbody tr")
    expect(row).to_have_count(1, timeout=120_000)
    expect(row.get_by_role("link", name="lift_mh_1x6_seed0.hdf5")).to_be_visible()
    expect(row.locator("td").nth(1)).to_have_text("12")
    expect(page.locator(".toast-success")).to_contain_text("Added the sample dataset lift_mh_1x6_seed0.hdf5: 12 demos.")
    shown = page.evaluate("window.sampleShown")
    assert shown and shown[0].startswith("0%queued"), shown  # the queued job's bar and message, first of all
    expect(page.get_by_test_id("sample-card")).to_have_count(0)
    [dataset] = site.api.get("/api/v1/datasets").json()
    [job] = site.api.get("/api/v1/jobs", params={"kind": "sample"}).json()["items"]
    assert (job["status"], job["metrics"]["dataset_id"]) == ("succeeded", dataset["id"])

    # The sample job's own page reads no dataset of its own: it names the dataset it made, and nothing fails.
    page.goto(f"{site.url}/#/jobs/{job['id']}")
    expect(page.get_by_role("heading", level=1)).to_contain_text(f"Job #{job['id']}")
    expect(page.get_by_role("navigation", name="Breadcrumb")).to_contain_text("lift_mh_1x6_seed0.hdf5")
    expect(page.locator(".toast-error")).to_have_count(0)
