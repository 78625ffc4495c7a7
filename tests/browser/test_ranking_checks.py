"""A ranking you can check, in the browser: a finished ranking's page says what the score is, shows its agreement
with the user's labels and the file's masks (as the API has them), a histogram of the scores with the top-K cut
that follows the box, and segment plots with axis titles on one scale for every demo of the ranking."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from tests.api.conftest import write_demo_file
from tests.browser.conftest import CHROMIUM, Site

pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium (apt-get install chromium)")
sync_api = pytest.importorskip("playwright.sync_api")
expect = sync_api.expect

TINY = {"contrastive_steps": 10, "critic_steps": 40, "num_segments": 400, "ensemble_size": 1, "device": "cpu",
        "obs_keys": ["robot0_eef_pos", "object"]}


def _figure(figure: dict) -> str:
    return f"{figure['value']:.2f} ({figure['low']:.2f}–{figure['high']:.2f})"


def _ink(canvas, box: tuple[int, int, int, int]) -> int:  # type: ignore[no-untyped-def]
    """How many pixels of a canvas region (CSS px: x, y, width, height) are drawn on."""
    return canvas.evaluate(
        """(canvas, [x, y, w, h]) => {
            const r = window.devicePixelRatio || 1;
            const data = canvas.getContext('2d').getImageData(x * r, y * r, w * r, h * r).data;
            let n = 0;
            for (let i = 3; i < data.length; i += 4) if (data[i] > 0) n += 1;
            return n;
        }""",
        list(box),
    )


@pytest.fixture(scope="module")
def finished_ranking(site: Site, tmp_path_factory: pytest.TempPathFactory) -> dict:
    """A train job on 30 demos, the even ones labelled from the masks (5 of each level), the odd ones ranked."""
    path = write_demo_file(tmp_path_factory.mktemp("files") / "checks_mh.hdf5", n_demos=30, seed=3)
    with open(path, "rb") as f:
        dataset = site.api.post("/api/v1/datasets", params={"name": path.name}, content=f.read(),
                                headers={"Content-Type": "application/x-hdf5"}).json()
    assert site.api.post(f"/api/v1/datasets/{dataset['id']}/label-imports",
                         json={"filter_key": "familiar_known"}).status_code == 200
    job = site.api.post("/api/v1/jobs", json={"dataset_id": dataset["id"], "hyperparameters": TINY}).json()
    deadline = time.monotonic() + 300
    while job["status"] not in ("succeeded", "failed", "cancelled"):
        assert time.monotonic() < deadline, job
        time.sleep(0.5)
        job = site.api.get(f"/api/v1/jobs/{job['id']}").json()
    assert job["status"] == "succeeded", job["error"]
    return job


def test_a_finished_ranking_shows_its_checks_histogram_and_scaled_plots(page, site: Site, finished_ranking: dict,
                                                                        screenshots: Path) -> None:
    job = finished_ranking
    ranking = site.api.get(f"/api/v1/jobs/{job['id']}/ranking", params={"limit": 1000}).json()
    checks = ranking["checks"]
    page.goto(f"{site.url}/#token={site.token}")
    page.goto(f"{site.url}/#/jobs/{job['id']}")

    # What the score is, in one sentence, and the agreement figures as the API has them.
    expect(page.get_by_test_id("score-meaning")).to_have_text(ranking["score_meaning"])
    labels_row = page.get_by_test_id("agreement-labels")
    expect(labels_row).to_contain_text("Your labels (3-fold cross-validation)")
    expect(labels_row).to_contain_text(f"{checks['labels']['demos']} demos, {checks['labels']['good']} good, 3 folds")
    expect(labels_row.locator("td").nth(0)).to_have_text(_figure(checks["labels"]["roc_auc"]))
    expect(labels_row.locator("td").nth(1)).to_have_text(_figure(checks["labels"]["precision_at_k"]))
    masks_row = page.get_by_test_id("agreement-masks")
    expect(masks_row.locator("td").nth(0)).to_have_text(_figure(checks["masks"]["roc_auc"]))
    expect(masks_row).to_contain_text(f"{checks['masks']['demos']} demos")

    # The histogram of every ranked demo's score: the cut starts at the default top K and follows the box.
    k = ranking["default_top_k"]
    items = ranking["items"]
    expect(page.get_by_label("Top K", exact=True)).to_have_value(str(k))
    histogram = page.locator("figure.histogram")
    expect(histogram.locator(".plot-title")).to_have_text(f"Scores of the {len(items)} ranked demos")
    expect(histogram).to_have_attribute("data-selected", str(k))
    assert float(histogram.get_attribute("data-cut")) == pytest.approx(items[k - 1]["score"])
    # the default scoring is not in the critic's units, so the GMM's boundaries are on the segment plot only
    assert ranking["score_in_critic_units"] is False
    expect(histogram).to_have_attribute("data-boundaries", "0")
    page.get_by_label("Top K", exact=True).fill("2")
    expect(histogram).to_have_attribute("data-selected", "2")
    assert float(histogram.get_attribute("data-cut")) == pytest.approx(items[1]["score"])
    histogram.locator("canvas").hover(position={"x": 70, "y": 60})
    expect(histogram.locator(".plot-readout")).to_contain_text("selected")
    expect(histogram.locator("canvas")).to_have_attribute("aria-label", f"histogram of the scores of {len(items)} "
                                                          "ranked demos; x axis: score; y axis: demos")
    # No "Frac. good" column beside a ranking by another score.
    expect(page.locator("table[aria-label=Ranking] thead")).not_to_contain_text("Frac. good")

    # A demo's segment plot: axis titles, the ranking's one scale, the GMM's boundaries named.
    assert ranking["scale"]["boundaries"]
    rows = page.locator("table[aria-label=Ranking] tbody tr")
    labels_of_scale = []
    for row in (rows.first, rows.last):
        row.click()
        plot = page.locator("figure.plot").last
        expect(plot.locator(".plot-title")).to_have_text("Segment critic score")
        expect(plot).to_have_attribute("data-scale", "ranking")
        canvas = plot.locator("canvas")
        label = canvas.get_attribute("aria-label")
        assert label.endswith("; x axis: frame; y axis: critic score"), label
        labels_of_scale.append(label.split(", on the ranking's scale ")[1])
        expect(plot.locator(".plot-note")).to_contain_text("One scale for every demo of this ranking")
        expect(plot.locator(".plot-note")).to_contain_text("bad | okay at")
        expect(plot.locator(".plot-note")).to_contain_text("okay | good at")
    assert labels_of_scale[0] == labels_of_scale[1]  # the same y scale for both demos

    # The axis titles are drawn: ink in the y title's strip and under the x ticks of the segment plot, none
    # in the same strip of a channel plot, which has no axis titles.
    segment_canvas = page.locator("figure.plot").last.locator("canvas")
    segment_canvas.scroll_into_view_if_needed()
    height = segment_canvas.bounding_box()["height"]
    assert _ink(segment_canvas, (4, int(height / 2) - 25, 8, 50)) > 20
    assert _ink(segment_canvas, (200, int(height) - 13, 200, 12)) > 20
    assert _ink(page.locator("figure.plot").first.locator("canvas"), (2, 20, 8, 50)) == 0
    page.locator("figure.plot").last.scroll_into_view_if_needed()
    page.screenshot(path=str(screenshots / "ranking-checks.png"), full_page=True)
