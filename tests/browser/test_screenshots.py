"""The labeling page and a results page at 1024, 1280 and 1920 px wide, light and dark: the label page keeps its
list beside the demo at 1024 px, its Undo and Keys buttons beside the label buttons at every width, its plots grow
on a large screen; the results page keeps its ranking beside the chosen demo; each page is saved as a screenshot
(`DISCERN_SCREENSHOT_DIR=docs/screenshots` refreshes the committed ones: docs/screenshots/label-*.png and
results-*.png)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from tests.browser.conftest import CHROMIUM, Site
from tests.browser.test_video import VIDEO, wait_for_job
from tests.browser.test_web_ui import sign_in, upload
from tests.renderable_file import write_renderable_file

pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium (apt-get install chromium)")
sync_api = pytest.importorskip("playwright.sync_api")
expect = sync_api.expect

WINDOWS = {1024: 768, 1280: 800, 1920: 1080}
TRAINING = {"contrastive_steps": 10, "critic_steps": 200, "num_segments": 400, "ensemble_size": 1}
LABELS = ["good"] * 4 + ["okay"] * 4 + ["bad"] * 4  # demo_0..demo_11; demo_12..demo_15 are ranked


@pytest.fixture(scope="module")
def ranked(site: Site, tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, int]:
    """16 short Lift demos with their videos made, 12 labeled, and a finished ranking of the other four."""
    path = write_renderable_file(tmp_path_factory.mktemp("shots") / "lift_screens.hdf5",
                                 tuple(12 + i % 4 for i in range(16)), seed=4)
    dataset = upload(site, path)
    videos = site.api.post(f"/api/v1/datasets/{dataset['id']}/videos")
    assert videos.status_code == 202, videos.text
    for i, label in enumerate(LABELS):
        put = site.api.put(f"/api/v1/datasets/{dataset['id']}/demos/demo_{i}/label", json={"label": label})
        assert put.status_code == 200, put.text
    train = site.api.post("/api/v1/jobs", json={"dataset_id": dataset["id"], "hyperparameters": TRAINING})
    assert train.status_code == 201, train.text
    for job_id in (videos.json()["id"], train.json()["id"]):
        job = wait_for_job(site, job_id, timeout=400)
        assert job["status"] == "succeeded", job["error"]
    return dataset, train.json()["id"]


def shot(page, screenshots: Path, name: str) -> None:  # type: ignore[no-untyped-def]
    """The whole page (below the fold too: the results page's checks stand above its ranking), without the
    passing confirmations that would cover parts of it."""
    page.evaluate("document.querySelectorAll('.toast:not(.toast-error)').forEach((t) => t.remove())")
    page.screenshot(path=str(screenshots / f"{name}.png"), full_page=True)


def _video_at(page, step: int) -> None:  # type: ignore[no-untyped-def]
    """Wait for the demo's video, then hold it at `step` so every screenshot shows a frame, not a black box.

    The seek is made again on every poll until it holds: the page puts the playhead back at its slider's step
    when the plots finish loading, and that may land after a single seek made from here."""
    expect(page.get_by_test_id("demo-video")).to_be_visible(timeout=60_000)
    page.wait_for_function(f"{VIDEO}.readyState >= 2")
    page.wait_for_function(f"""(() => {{
        const video = {VIDEO};
        if (!video.paused) video.pause();
        if (!video.seeking && Math.floor(video.currentTime * 20) !== {step}) video.currentTime = {(step + 0.5) / 20};
        return Math.floor(video.currentTime * 20) === {step} && !video.seeking && video.readyState === 4;
    }})()""")


@pytest.mark.timeout(900)
@pytest.mark.parametrize("theme", ["light", "dark"])
def test_label_and_results_pages_at_three_widths(page, site: Site, ranked, screenshots: Path,  # type: ignore[no-untyped-def]
                                                  theme: str) -> None:
    dataset, job_id = ranked
    page.emulate_media(color_scheme=theme)
    sign_in(page, site)
    for width, height in WINDOWS.items():
        page.set_viewport_size({"width": width, "height": height})
        page.goto(f"{site.url}/#/datasets/{dataset['id']}/demos/demo_13")
        expect(page.locator("#demo-title")).to_have_text("demo_13")
        _video_at(page, 6)
        expect(page.locator(".plot").first).to_be_visible()
        listed = page.locator(".demo-list").bounding_box()
        shown = page.locator(".demo-panel").bounding_box()
        assert listed and shown and listed["x"] + listed["width"] <= shown["x"], f"stacked at {width} px"
        assert shown["x"] + shown["width"] <= width  # nothing runs off the side
        clear, undo = (page.locator(".label-actions").get_by_role("button", name=n).bounding_box()
                       for n in ("Clear", "Undo"))
        assert clear and undo and abs(undo["y"] - clear["y"]) < 4, f"Undo not in the label buttons' row at {width}"
        assert 0 <= undo["x"] - (clear["x"] + clear["width"]) < 40, f"Undo far from the label buttons at {width} px"
        plot_height = page.locator(".plot canvas").first.bounding_box()["height"]
        if width == 1920:
            assert plot_height > 140, f"plots stay {plot_height} px tall on a 1920x1080 screen"
        time.sleep(0.3)  # the plots' last redraw after the resize
        shot(page, screenshots, f"label-{width}-{theme}")

        page.goto(f"{site.url}/#/jobs/{job_id}/demos/demo_13")
        expect(page.get_by_test_id("job-status")).to_have_text("succeeded")
        _video_at(page, 6)
        ranking, shown = page.locator(".ranking").bounding_box(), page.locator(".demo-panel").bounding_box()
        assert ranking and shown and ranking["x"] + ranking["width"] <= shown["x"], f"demo under the ranking at {width}"
        assert abs(ranking["y"] - shown["y"]) < 4 and shown["x"] + shown["width"] <= width
        time.sleep(0.3)
        shot(page, screenshots, f"results-{width}-{theme}")
