"""Demo videos in the browser: the labeling page plays a demo's video rendered from its states, the plots' cursor
follows the playhead and the playhead follows the plots, a second demo plays beside it, and ten demos are
labeled while the videos play."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from tests.browser.conftest import CHROMIUM, Site
from tests.browser.test_web_ui import shot, sign_in, upload
from tests.renderable_file import write_renderable_file

pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium (apt-get install chromium)")
sync_api = pytest.importorskip("playwright.sync_api")
expect = sync_api.expect

LABEL_KEYS = "1112223331"
VIDEO = "document.querySelector('[data-testid=demo-video]')"


def wait_for_job(site: Site, job_id: int, timeout: float = 300) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        job = site.api.get(f"/api/v1/jobs/{job_id}").json()
        if job["status"] in ("succeeded", "failed", "cancelled"):
            return job
        assert time.monotonic() < deadline, f"video job still {job['status']}: {job['message']}"
        time.sleep(0.5)


def step_shown(page) -> int:  # type: ignore[no-untyped-def]
    return int(page.locator(".slider input").input_value())


@pytest.mark.timeout(600)
def test_label_ten_demos_while_their_rendered_videos_play(page, site: Site, tmp_path: Path, screenshots: Path) -> None:
    path = write_renderable_file(tmp_path / "lift_videos.hdf5", tuple(10 + i % 3 for i in range(11)))
    dataset = upload(site, path)
    # The first demo is made on first view (the page shows the job's progress); then all of them at once.
    sign_in(page, site)
    page.goto(f"{site.url}/#/datasets/{dataset['id']}")
    expect(page.locator("#demo-title")).to_have_text("demo_0")
    expect(page.get_by_test_id("demo-video-status")).to_contain_text("Rendering the video from the stored states")
    everything = site.api.post(f"/api/v1/datasets/{dataset['id']}/videos")
    assert everything.status_code == 202, everything.text
    job = wait_for_job(site, everything.json()["id"])
    assert job["status"] == "succeeded", job["error"]

    video = page.get_by_test_id("demo-video")
    expect(video).to_be_visible(timeout=120_000)
    expect(page.get_by_test_id("demo-video-status")).to_contain_text("Rendered from the stored states, 20 frames/s")
    page.wait_for_function(f"{VIDEO}.readyState >= 2")
    assert page.evaluate(f"{VIDEO}.duration") == pytest.approx(10 / 20, abs=0.06)

    # Playing moves the plots' cursor (the slider and every plot's readout) through the demo's steps.
    page.evaluate(f"{VIDEO}.playbackRate = 0.25")
    play = page.get_by_test_id("demo-video-play")
    play.click()
    expect(play).to_have_attribute("aria-pressed", "true")
    seen = set()
    deadline = time.monotonic() + 20
    while len(seen) < 4 and time.monotonic() < deadline:
        seen.add(step_shown(page))
        page.wait_for_timeout(40)
    assert len(seen) >= 4, f"the cursor stood still while the video played: {seen}"
    readout = page.locator(".plot-readout").first
    expect(readout).to_contain_text("frame ")

    # The other way: the plots' cursor moves the playhead.
    play.click()
    expect(play).to_have_text("Play")
    plot = page.locator(".plot canvas").first
    plot.scroll_into_view_if_needed()
    box = plot.bounding_box()
    assert box is not None
    page.mouse.move(box["x"] + 60 + (box["width"] - 76) * 0.75, box["y"] + box["height"] / 2)  # MARGIN 60 / 16
    expect(readout).to_contain_text("frame 7")
    page.wait_for_function(f"Math.floor({VIDEO}.currentTime * 20) === 7")

    # A second demo beside it, its playhead following the first's.
    page.get_by_test_id("compare-input").fill("demo_4")
    page.get_by_test_id("compare-input").press("Enter")
    compared = page.get_by_test_id("compare-video")
    expect(compared).to_be_visible()
    page.wait_for_function(
        "document.querySelector('[data-testid=compare-video]').readyState >= 2")
    plot.scroll_into_view_if_needed()  # the compared video moved the plots down
    box = plot.bounding_box()
    assert box is not None
    page.mouse.move(box["x"] + 60 + (box["width"] - 76) * 0.25, box["y"] + box["height"] / 2)
    expect(readout).to_contain_text("frame 2")
    page.wait_for_function("Math.floor(document.querySelector('[data-testid=compare-video]').currentTime * 20) === 2")
    page.get_by_test_id("compare").get_by_role("button", name="Stop comparing").click()
    expect(compared).to_be_hidden()
    shot(page, screenshots, "label-video")

    # Ten labels by keyboard while the videos play: each next demo's video plays on from the cache.
    page.evaluate(f"{VIDEO}.playbackRate = 1")
    play.click()
    title = page.locator("#demo-title")
    for number, key in enumerate(LABEL_KEYS):
        page.keyboard.press(key)
        expect(title).to_have_text(f"demo_{number + 1}")
        page.wait_for_function(
            f"{VIDEO}.currentSrc.includes('/demos/demo_{number + 1}/video.mp4') && !{VIDEO}.paused "
            f"&& {VIDEO}.currentTime > 0")
    expect(page.get_by_test_id("label-counts")).to_contain_text("10 of 11 labeled")
    counts = site.api.get(f"/api/v1/datasets/{dataset['id']}/label-counts").json()
    assert (counts["good"], counts["okay"], counts["bad"], counts["unlabeled"]) == (4, 3, 3, 1)
    jobs = [j for j in site.api.get("/api/v1/jobs", params={"dataset_id": dataset["id"]}).json()["items"]
            if j["kind"] == "video"]
    assert len(jobs) == 2  # demo_0 on first view, then the whole dataset: none queued while labeling
