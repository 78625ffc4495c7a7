"""The browser UI (web/) against a real `discern serve`: sign-in, themes, uploads and their refusals, labeling by
keyboard, training with live progress, the ranking with its segment timelines, exports and downloads, Rerun
links, and what a labeler may not do. Each test checks what the page shows and what the API then holds."""

from __future__ import annotations

import base64
import re
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import h5py
import pytest

from tests.api.conftest import write_demo_file
from tests.api.jobtools import check_subset_export
from tests.browser.conftest import CHROMIUM, Site

pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium (apt-get install chromium)")
sync_api = pytest.importorskip("playwright.sync_api")
expect = sync_api.expect

# A few seconds of training on 10 labeled demos: enough to watch the progress, far too little to rank well.
TRAINING = {"contrastive_steps": "10", "critic_steps": "200", "num_segments": "400", "ensemble_size": "1"}
LABEL_KEYS = "1111222333"  # demo_0..demo_9: four good, three okay, three bad


@pytest.fixture(scope="session")
def small_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """20 demos (lengths 20..77) with an 8x8 `agentview_image`, six operators; demo_1 holds a NaN."""
    return write_demo_file(tmp_path_factory.mktemp("files") / "lift_small_mh.hdf5", n_demos=20)


@pytest.fixture(scope="session")
def other_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_demo_file(tmp_path_factory.mktemp("files") / "few_labels_mh.hdf5", n_demos=8, seed=5)


def sign_in(page, site: Site, token: str | None = None, name: str = "admin") -> None:  # type: ignore[no-untyped-def]
    page.goto(f"{site.url}/#token={token or site.token}")
    expect(page.get_by_test_id("user-name")).to_have_text(name)


def shot(page, screenshots: Path, name: str) -> None:  # type: ignore[no-untyped-def]
    """A screenshot of the page, without the passing confirmations that would cover parts of it."""
    page.evaluate("document.querySelectorAll('.toast:not(.toast-error)').forEach((t) => t.remove())")
    page.screenshot(path=str(screenshots / f"{name}.png"))


def upload(site: Site, path: Path) -> dict:
    with open(path, "rb") as f:
        response = site.api.post("/api/v1/datasets", params={"name": path.name}, content=f.read(),
                                 headers={"Content-Type": "application/x-hdf5"})
    assert response.status_code in (200, 201), response.text
    return response.json()


def drop_file(page, path: Path) -> None:  # type: ignore[no-untyped-def]
    """Drag a file from "the desktop" onto the drop zone: a DataTransfer holding it, then dragover and drop."""
    transfer = page.evaluate_handle(
        """([name, b64]) => {
            const bytes = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
            const transfer = new DataTransfer();
            transfer.items.add(new File([bytes], name, { type: 'application/x-hdf5' }));
            return transfer;
        }""",
        [path.name, base64.b64encode(path.read_bytes()).decode()],
    )
    zone = page.get_by_test_id("dropzone")
    zone.dispatch_event("dragover", {"dataTransfer": transfer})
    zone.dispatch_event("drop", {"dataTransfer": transfer})


def rrd_of(viewer_href: str) -> str:
    """The recording address inside a `/rerun/?url=...` link."""
    parts = urlsplit(viewer_href)
    assert parts.path == "/rerun/", viewer_href
    [url] = parse_qs(parts.query)["url"]
    return url


# --------------------------------------------------------------------------- signing in, themes


def test_sign_in_with_the_token_url_the_form_and_sign_out(page, site: Site, screenshots: Path) -> None:
    page.goto(f"{site.url}/")
    expect(page.get_by_role("heading", name="Sign in to Discern")).to_be_visible()
    shot(page, screenshots, "sign-in")

    # A wrong token: the server's own 401 message, on the sign-in page.
    page.get_by_label("Access token").fill("dsc_not_a_token")
    page.get_by_role("button", name="Sign in", exact=True).click()
    expect(page.locator("#signin-error")).to_contain_text("invalid bearer token: unknown or deleted")

    # The sign-in URL `discern serve` prints: signed in, and the token gone from the address.
    sign_in(page, site)
    expect(page.get_by_role("heading", name="Datasets", exact=True)).to_be_visible()
    assert "token=" not in page.url and page.url.endswith("#/datasets")
    assert page.evaluate("localStorage.getItem('discern.token')") == site.token
    expect(page.locator(".role")).to_have_text("admin")
    page.reload()
    expect(page.get_by_test_id("user-name")).to_have_text("admin")  # the token was kept

    page.get_by_role("button", name="Sign out").click()
    expect(page.get_by_role("heading", name="Sign in to Discern")).to_be_visible()
    assert page.evaluate("localStorage.getItem('discern.token')") is None

    # A page asked for while signed out comes back after signing in with the form.
    page.goto(f"{site.url}/#/datasets")
    page.get_by_label("Access token").fill(site.token)
    page.get_by_role("button", name="Sign in", exact=True).click()
    expect(page.get_by_role("heading", name="Datasets", exact=True)).to_be_visible()


def test_dark_mode_follows_the_system_and_the_toggle(page, site: Site) -> None:
    sign_in(page, site)
    background = "getComputedStyle(document.body).backgroundColor"
    light = page.evaluate(background)
    toggle = page.get_by_role("button", name="Dark mode")
    expect(toggle).to_have_attribute("aria-pressed", "false")
    toggle.click()
    expect(page.locator("html")).to_have_attribute("data-theme", "dark")
    expect(page.get_by_role("button", name="Light mode")).to_have_attribute("aria-pressed", "true")
    dark = page.evaluate(background)
    assert dark != light and dark == "rgb(17, 20, 25)", (light, dark)
    page.reload()  # the choice is remembered
    expect(page.locator("html")).to_have_attribute("data-theme", "dark")

    # Without a choice, the system's preference decides.
    page.evaluate("localStorage.removeItem('discern.theme')")
    page.emulate_media(color_scheme="dark")
    page.reload()
    expect(page.get_by_role("button", name="Light mode")).to_be_visible()
    assert page.evaluate(background) == dark
    page.emulate_media(color_scheme="light")
    expect(page.get_by_role("button", name="Dark mode")).to_be_visible()
    assert page.evaluate(background) == light


# --------------------------------------------------------------------------- refusals


def test_a_bad_upload_shows_the_servers_message_and_stores_nothing(page, site: Site, tmp_path: Path) -> None:
    before = site.api.get("/api/v1/datasets").json()
    notes = tmp_path / "notes.txt"
    notes.write_text("these are my notes, not a robomimic file\n")
    refused = site.api.post("/api/v1/datasets", params={"name": notes.name}, content=notes.read_bytes(),
                            headers={"Content-Type": "application/x-hdf5"})
    assert refused.status_code == 422
    message = refused.json()["detail"]

    sign_in(page, site)
    page.set_input_files("#upload-input", str(notes))
    error = page.locator(".toast-error")
    expect(error).to_contain_text(f"Upload of notes.txt failed: {message}")
    expect(error).to_have_attribute("role", "alert")
    assert site.api.get("/api/v1/datasets").json() == before


def test_training_with_too_few_labels_shows_the_refusal(page, site: Site, other_file: Path) -> None:
    dataset = upload(site, other_file)
    put = site.api.put(f"/api/v1/datasets/{dataset['id']}/demos/demo_0/label", json={"label": "good"})
    assert put.status_code == 200, put.text
    sign_in(page, site)
    page.goto(f"{site.url}/#/datasets/{dataset['id']}/train")
    page.get_by_role("button", name="Train", exact=True).click()
    expected = (f"dataset {dataset['id']} ('{other_file.name}') cannot train a model")
    expect(page.get_by_test_id("train-error")).to_contain_text(expected)
    expect(page.locator(".toast-error")).to_contain_text(f"Could not start training: {expected}")
    assert site.api.get("/api/v1/jobs", params={"dataset_id": dataset["id"]}).json()["total"] == 0


def test_the_advanced_panel_takes_its_limits_from_the_server(page, site: Site, other_file: Path) -> None:
    """Each number field's step, min and max are L2DConfig's limits as GET /jobs/hyperparameters serves them."""
    dataset = upload(site, other_file)
    limits = site.api.get("/api/v1/jobs/hyperparameters").json()["limits"]
    sign_in(page, site)
    page.goto(f"{site.url}/#/datasets/{dataset['id']}/train")
    page.locator("summary", has_text="Advanced").click()
    for name in ("seed", "segment_length", "critic_steps", "ensemble_size", "neighbours"):
        field = page.locator(f"#hp-{name}")
        expect(field).to_have_attribute("step", "1")
        expect(field).to_have_attribute("min", str(limits[name]["minimum"]))
        expect(field).to_have_attribute("max", str(limits[name]["maximum"]))
    expect(page.locator("#hp-segment_length")).to_have_attribute("min", "2")
    expect(page.locator("#hp-propagation")).to_have_attribute("max", "0.999")
    expect(page.locator("#hp-learning_rate")).to_have_attribute("step", "any")
    expect(page.locator("#hp-learning_rate")).to_have_attribute("min", "0")  # above 0: the server says so
    expect(page.locator("#hp-cue_significance")).to_have_attribute("max", "1")
    # fields with a fixed set of values offer the server's choices, the default chosen
    for name in ("cue_view", "device"):
        options = page.locator(f"#hp-{name} option")
        expect(options).to_have_text(list(limits[name]["choices"]))
        expect(page.locator(f"#hp-{name}")).to_have_value(
            site.api.get("/api/v1/jobs/hyperparameters").json()["defaults"][name])


# --------------------------------------------------------------------------- the whole flow


@pytest.mark.timeout(240)
def test_upload_label_train_rank_export_and_download(page, site: Site, small_file: Path, screenshots: Path,
                                                     tmp_path: Path) -> None:
    sign_in(page, site)

    # Upload by drag and drop, slowed down so the progress bar has something to show.
    cdp = page.context.new_cdp_session(page)
    cdp.send("Network.enable")
    cdp.send("Network.emulateNetworkConditions", {"offline": False, "latency": 0, "downloadThroughput": -1,
                                                  "uploadThroughput": 400 * 1024})
    drop_file(page, small_file)
    expect(page.get_by_role("progressbar", name="Upload progress")).to_be_visible()
    expect(page.locator(".upload-status .progress-text")).to_contain_text(re.compile(r"KB of .*KB \(\d+%\)"))
    expect(page.locator(".toast-success")).to_contain_text(f"Uploaded {small_file.name}: 20 demos.", timeout=60_000)
    cdp.send("Network.emulateNetworkConditions", {"offline": False, "latency": 0, "downloadThroughput": -1,
                                                  "uploadThroughput": -1})
    [dataset] = [d for d in site.api.get("/api/v1/datasets").json() if d["name"] == small_file.name]
    row = page.locator(f'tr[data-dataset-id="{dataset["id"]}"]')
    expect(row).to_contain_text("20 unlabeled")
    expect(row.locator("td").nth(1)).to_have_text("20")
    shot(page, screenshots, "datasets")

    # Label ten demos with the keyboard; each label moves on to the next demo.
    row.get_by_role("link", name="Label").click()
    title = page.locator("#demo-title")
    expect(title).to_have_text("demo_0")
    for number, key in enumerate(LABEL_KEYS):
        page.keyboard.press(key)
        expect(title).to_have_text(f"demo_{number + 1}")
    counts = page.get_by_test_id("label-counts")
    expect(counts).to_contain_text("10 of 20 labeled")
    expect(counts).to_contain_text("4 good")
    base = f"/api/v1/datasets/{dataset['id']}"
    assert site.api.get(f"{base}/label-counts").json() == {"good": 4, "okay": 3, "bad": 3, "unlabeled": 10,
                                                           "total": 20}
    # k back, 0 clears, k and 3 label again; j moves on; u jumps to the next unlabeled demo.
    page.keyboard.press("k")
    expect(title).to_have_text("demo_9")
    page.keyboard.press("0")
    expect(counts).to_contain_text("9 of 20 labeled")
    page.keyboard.press("k")
    expect(title).to_have_text("demo_9")
    page.keyboard.press("3")
    expect(counts).to_contain_text("10 of 20 labeled")
    expect(title).to_have_text("demo_10")
    page.keyboard.press("j")
    expect(title).to_have_text("demo_11")
    page.keyboard.press("u")
    expect(title).to_have_text("demo_12")
    labeled = site.api.get(f"{base}/demos", params={"unlabeled": "false"}).json()["items"]
    assert {d["name"]: d["label"] for d in labeled} == {
        f"demo_{i}": label for i, label in enumerate(["good"] * 4 + ["okay"] * 3 + ["bad"] * 3)}

    # Filters and sorting of the demo table, answered by the API.
    demo_rows = page.locator("table[aria-label=Demos] tbody tr")
    filters = page.get_by_role("group", name="Filters")
    filters.get_by_label("unlabeled").check()
    expect(demo_rows).to_have_count(10)
    expect(page.locator(".demo-list .pager")).to_contain_text("1–10 of 10")
    expect(demo_rows.first).to_have_attribute("data-demo", "demo_10")
    filters.get_by_label("unlabeled").uncheck()
    source = site.api.get(f"{base}/demos", params={"source": "worse_operator_1"}).json()["items"]
    assert len(source) == 4
    filters.get_by_label("Source").select_option("worse_operator_1")
    expect(demo_rows).to_have_count(4)
    assert [r.get_attribute("data-demo") for r in demo_rows.all()] == [d["name"] for d in source]
    filters.get_by_label("Source").select_option("")
    length = page.get_by_role("button", name="Length", exact=True)
    length.click()
    length.click()  # again: longest first
    expect(page.locator("th", has=length)).to_have_attribute("aria-sort", "descending")
    expect(demo_rows.first).to_have_attribute("data-demo", "demo_19")
    page.get_by_role("button", name="Demo", exact=True).click()
    expect(demo_rows.first).to_have_attribute("data-demo", "demo_0")

    # The demo view: who labeled it (newest first), channel plots, frames from the image obs.
    page.locator('tr[data-demo="demo_9"]').click()
    expect(title).to_have_text("demo_9")
    history = page.get_by_role("list", name="Label history").locator("li")
    expect(history).to_have_count(3)
    expect(history.first).to_contain_text("bad by admin")
    expect(history.nth(1)).to_contain_text("unlabeled by admin")
    assert [e["label"] for e in site.api.get(f"{base}/demos/demo_9/labels").json()] == ["bad", None, "bad"]
    expect(page.locator(".plot-title")).to_have_text(["robot0_eef_pos", "actions"])
    page.get_by_role("slider", name="Frame").fill("10")
    expect(page.locator(".frame-caption")).to_have_text("agentview_image, frame 10 of 47")
    expect(page.locator(".plot-readout").first).to_contain_text("frame 10: x ")
    shot(page, screenshots, "labeling")

    # Train with a tiny budget from the advanced panel; the job page follows it live.
    page.get_by_role("link", name="Train and rank").click()
    page.locator("summary", has_text="Advanced").click()
    for name, value in TRAINING.items():
        page.locator(f"#hp-{name}").fill(value)
    page.get_by_label("Device").select_option("cpu")
    page.get_by_role("button", name="Train", exact=True).click()
    page.wait_for_url(re.compile(r"#/jobs/\d+$"))
    job_id = int(page.url.rsplit("/", 1)[1])
    message = page.get_by_test_id("job-message")
    expect(message).to_contain_text(re.compile(r"(contrastive|critic) step"), timeout=120_000)
    expect(page.get_by_test_id("job-status")).to_have_text("running")
    shot(page, screenshots, "training")
    job = site.api.get(f"/api/v1/jobs/{job_id}").json()
    assert job["hyperparameters"] == {**{k: int(v) for k, v in TRAINING.items()}, "device": "cpu",
                                      "obs_keys": ["object", "robot0_eef_pos"]}
    assert job["label_counts"] == {"bad": 3, "good": 4, "okay": 3} and job["demos_to_rank"] == 10

    # The ranking, as the API has it.
    ranking_rows = page.locator("table[aria-label=Ranking] tbody tr")
    expect(ranking_rows).to_have_count(10, timeout=120_000)
    expect(page.get_by_test_id("job-status")).to_have_text("succeeded")
    ranking = site.api.get(f"/api/v1/jobs/{job_id}/ranking", params={"limit": 1000}).json()["items"]
    assert [r.get_attribute("data-demo") for r in ranking_rows.all()] == [r["demo"] for r in ranking]
    expect(ranking_rows.first.locator("td").nth(1)).to_have_text("1")
    ranking_head = page.locator("table[aria-label=Ranking] thead")
    by_name = site.api.get(f"/api/v1/jobs/{job_id}/ranking", params={"limit": 1000, "sort": "-name"}).json()["items"]
    ranking_head.get_by_role("button", name="Demo", exact=True).click()
    ranking_head.get_by_role("button", name="Demo", exact=True).click()  # again: the other way round
    expect(ranking_head.locator("th", has_text="Demo")).to_have_attribute("aria-sort", "descending")
    expect(ranking_rows.first).to_have_attribute("data-demo", by_name[0]["demo"])
    ranking_head.get_by_role("button", name="Rank", exact=True).click()
    expect(ranking_head.locator("th", has_text="Rank")).to_have_attribute("aria-sort", "ascending")
    expect(ranking_rows.first).to_have_attribute("data-demo", ranking[0]["demo"])

    # A demo's segment timeline under its channels, on the same frame axis.
    best = ranking[0]["demo"]
    ranking_rows.first.click()
    expect(page.locator("#ranked-demo-title")).to_have_text(f"{best} · rank 1")
    timeline = site.api.get(f"/api/v1/jobs/{job_id}/demos/{best}/segments").json()
    expect(page.locator(".verdict")).to_contain_text(f"of {len(timeline['segments'])} segments good")
    figures = page.locator("figure.plot")
    expect(figures.locator(".plot-title")).to_have_text(["robot0_eef_pos", "actions", "Segment critic score"])
    boxes = [f.locator("canvas").bounding_box() for f in figures.all()]
    assert len({(b["x"], b["width"]) for b in boxes}) == 1, boxes  # stacked, one frame axis
    segment_plot = figures.last.locator("canvas")
    segment_plot.hover(position={"x": 60, "y": 40})  # the plot's left edge (its margin is 60 px): frame 0
    first = timeline["segments"][0]
    expect(figures.last.locator(".plot-readout")).to_contain_text(
        f"frame 0: segment {first['index']} (frames {first['start']}–{first['end'] - 1})")
    shot(page, screenshots, "results")
    page.get_by_role("button", name="Dark mode").click()  # the plots redraw in the dark theme's colours
    expect(page.locator("html")).to_have_attribute("data-theme", "dark")
    shot(page, screenshots, "results-dark")
    page.get_by_role("button", name="Light mode").click()

    # Choose top-K or a minimum score; the page counts what each selects.
    count = page.get_by_test_id("selection-count")
    page.get_by_label("Top K", exact=True).fill("3")
    expect(count).to_have_text("selects 3 demos of 10")
    expect(page.locator("tr.in-selection")).to_have_count(3)
    threshold = ranking[3]["score"]
    page.get_by_label("Minimum score", exact=True).fill(repr(threshold))
    expected = sum(r["score"] >= threshold for r in ranking)
    expect(count).to_have_text(f"selects {expected} demos of 10")
    page.get_by_label("Top K", exact=True).fill("5")
    expect(count).to_have_text("selects 5 demos of 10")

    # Export the top 5, watch it finish, download it, open it.
    page.get_by_role("button", name="Export 5 demos").click()
    link = page.get_by_role("link", name=re.compile(r"^Download "))
    expect(link).to_be_visible(timeout=120_000)
    [export] = site.api.get("/api/v1/exports", params={"job_id": job_id}).json()["items"]
    assert export["status"] == "succeeded" and export["rule"] == {"top_k": 5}
    top5 = [r["demo"] for r in ranking[:5]]
    assert export["demos"] == top5
    link.scroll_into_view_if_needed()
    shot(page, screenshots, "export")
    with page.expect_download() as download:
        link.click()
    target = tmp_path / download.value.suggested_filename
    download.value.save_as(target)
    assert target.name == export["filename"] and target.stat().st_size == export["size_bytes"]
    with h5py.File(target) as f:
        assert sorted(f["data"].keys(), key=lambda n: int(n.split("_")[1])) == sorted(
            top5, key=lambda n: int(n.split("_")[1]))
    check_subset_export(target, small_file, top5)

    # "Open in Rerun": the whole ranking's recording (made by itself after training), and one demo's, made on
    # request. The links open Discern's viewer on the .rrd with the token in the address.
    whole = page.get_by_role("link", name="Open ranking in Rerun")
    expect(whole).to_be_visible(timeout=120_000)
    expect(whole).to_have_attribute("target", "_blank")
    rrd = rrd_of(whole.get_attribute("href"))
    assert rrd == f"{site.url}/api/v1/jobs/{job_id}/recording.rrd?access_token={site.token}"
    fetched = site.api.get(rrd, headers={"Authorization": ""})
    assert fetched.status_code == 200 and len(fetched.content) > 1000
    page.get_by_role("button", name=f"Record {best} for Rerun").click()
    one = page.get_by_role("link", name=f"Open {best} in Rerun")
    expect(one).to_be_visible(timeout=120_000)
    fetched = site.api.get(rrd_of(one.get_attribute("href")), headers={"Authorization": ""})
    assert fetched.status_code == 200 and len(fetched.content) > 1000


# --------------------------------------------------------------------------- admin extras, cancel, roles


@pytest.mark.timeout(180)
def test_import_labels_from_masks_then_train_and_cancel(page, site: Site, tmp_path: Path) -> None:
    path = write_demo_file(tmp_path / "cancel_mh.hdf5", n_demos=9, seed=7)
    dataset = upload(site, path)
    sign_in(page, site)
    page.goto(f"{site.url}/#/datasets/{dataset['id']}")
    page.get_by_role("button", name="Import labels from masks…").click()
    dialog = page.get_by_role("dialog", name="Import labels from the file’s masks")
    # Each level starts at the server's default mapping (the dataset's default_label_mapping).
    expect(dialog.get_by_label("good ←")).to_have_value("better")
    expect(dialog.get_by_label("okay ←")).to_have_value("okay")
    expect(dialog.get_by_label("bad ←")).to_have_value("worse")
    dialog.get_by_role("button", name="Import labels").click()
    expect(page.locator(".toast-success")).to_contain_text("9 demos labeled")
    expect(page.get_by_test_id("label-counts")).to_contain_text("9 of 9 labeled")
    assert site.api.get(f"/api/v1/datasets/{dataset['id']}/label-counts").json() == {
        "good": 3, "okay": 3, "bad": 3, "unlabeled": 0, "total": 9}
    history = site.api.get(f"/api/v1/datasets/{dataset['id']}/demos/demo_0/labels").json()
    assert [(e["label"], e["origin"]) for e in history] == [("good", "mask:better")]

    # Every demo is labeled, so rank them all; a budget far too long to finish, then cancel it.
    page.get_by_role("link", name="Train and rank").click()
    page.get_by_label("all demos").check()
    page.locator("summary", has_text="Advanced").click()
    page.locator("#hp-critic_steps").fill("1000000")
    page.get_by_role("button", name="Train", exact=True).click()
    page.wait_for_url(re.compile(r"#/jobs/\d+$"))
    job_id = int(page.url.rsplit("/", 1)[1])
    page.get_by_role("button", name="Cancel job").click()
    expect(page.get_by_test_id("job-status")).to_have_text("cancelled", timeout=30_000)
    expect(page.get_by_role("button", name="Cancel job")).to_be_hidden()
    assert site.api.get(f"/api/v1/jobs/{job_id}").json()["status"] == "cancelled"
    page.get_by_role("link", name=path.name).click()
    expect(page.locator(f'tr[data-job-id="{job_id}"]')).to_contain_text("cancelled")


def test_a_labeler_may_label_but_not_upload_train_or_delete(page, site: Site, tmp_path: Path) -> None:
    """Also: the demo table's pages (60 demos, 50 a page), which j crosses."""
    dataset = upload(site, write_demo_file(tmp_path / "many_mh.hdf5", n_demos=60, seed=11))
    created = site.api.post("/api/v1/tokens", json={"name": "lena", "role": "labeler"})
    assert created.status_code == 201, created.text
    sign_in(page, site, created.json()["token"], name="lena")
    expect(page.locator(".role")).to_have_text("labeler")
    expect(page.get_by_test_id("dropzone")).to_have_count(0)
    expect(page.locator(".note")).to_contain_text("you are signed in as lena (labeler)")
    expect(page.get_by_role("button", name=re.compile("^Delete"))).to_have_count(0)

    page.goto(f"{site.url}/#/datasets/{dataset['id']}/train")
    expect(page.get_by_role("button", name="Train", exact=True)).to_be_disabled()
    expect(page.locator(".note")).to_contain_text("Training needs the admin role")

    page.goto(f"{site.url}/#/datasets/{dataset['id']}")
    title = page.locator("#demo-title")
    expect(title).to_have_text("demo_0")
    expect(page.get_by_role("button", name="Import labels from masks…")).to_have_count(0)
    pager = page.locator(".demo-list .pager")
    expect(pager).to_contain_text("1–50 of 60")
    page.locator('tr[data-demo="demo_49"]').click()
    expect(title).to_have_text("demo_49")
    page.keyboard.press("2")  # labels demo_49, then moves on, to the next page
    expect(title).to_have_text("demo_50")
    expect(pager).to_contain_text("51–60 of 60")
    page.keyboard.press("k")
    expect(title).to_have_text("demo_49")
    expect(pager).to_contain_text("1–50 of 60")
    expect(page.locator('tr[data-demo="demo_49"]')).to_contain_text("okay")
    history = site.api.get(f"/api/v1/datasets/{dataset['id']}/demos/demo_49/labels").json()
    assert [(e["label"], e["labeler"]) for e in history] == [("okay", "lena")]
    page.get_by_role("button", name="Next page →").click()
    expect(page.locator("table[aria-label=Demos] tbody tr")).to_have_count(10)


def test_a_suggested_order_orders_a_dataset_no_one_has_labeled(page, site: Site, tmp_path: Path,
                                                              screenshots: Path) -> None:
    dataset = upload(site, write_demo_file(tmp_path / "suggest_mh.hdf5", n_demos=8, seed=17))
    base = f"/api/v1/datasets/{dataset['id']}"
    sign_in(page, site)
    page.goto(f"{site.url}/#/datasets/{dataset['id']}")
    title = page.locator("#demo-title")
    expect(title).to_have_text("demo_0")
    names = page.locator("table[aria-label=Demos] tbody tr td:first-child")
    choose = page.get_by_label("Suggested order")
    note = page.get_by_test_id("order-note")
    expect(choose).to_have_value("")
    expect(note).to_be_hidden()

    # Smoothest first, with what that means, each row's score in its tooltip; demo_1 (a NaN) has none, and is last.
    choose.select_option("sparc")
    expect(note).to_have_text("smoothest end-effector motion first (spectral arc length of its speed), "
                              "no labels needed")
    sparc = site.api.get(f"{base}/suggested-order", params={"method": "sparc"}).json()["items"]
    expect(names).to_have_text([i["name"] for i in sparc])
    assert sparc[-1]["name"] == "demo_1" and sparc[-1]["score"] is None
    rows = page.locator("table[aria-label=Demos] tbody tr")
    expect(rows.first).to_have_attribute("title", re.compile(r"^sparc score -[0-9.]+, rank 1$"))
    shown = float(rows.first.get_attribute("title").split()[2].rstrip(","))
    assert shown == pytest.approx(sparc[0]["score"], rel=5e-3)  # three significant digits
    expect(rows.last).to_have_attribute("title", re.compile(r"^sparc: no score \(demo_1: .*non-finite values\)$"))
    shot(page, screenshots, "suggested-order")

    # Labeling walks the suggested order.
    rows.first.click()
    expect(title).to_have_text(sparc[0]["name"])
    page.keyboard.press("1")
    expect(title).to_have_text(sparc[1]["name"])
    expect(rows.first.locator("td.label-cell")).to_contain_text("good")
    assert site.api.get(f"{base}/demos/{sparc[0]['name']}/labels").json()[-1]["label"] == "good"
    page.keyboard.press("j")
    expect(title).to_have_text(sparc[2]["name"])

    # Another method, with the filters; then sorting by a column goes back to the table's own order.
    choose.select_option("jerk")
    expect(note).to_contain_text("least end-effector jerk first")
    jerk = site.api.get(f"{base}/suggested-order", params={"method": "jerk"}).json()["items"]
    expect(names).to_have_text([i["name"] for i in jerk])
    page.get_by_role("group", name="Filters").get_by_label("unlabeled").check()
    expect(names).to_have_text([i["name"] for i in jerk if i["name"] != sparc[0]["name"]])
    page.get_by_role("group", name="Filters").get_by_label("unlabeled").uncheck()
    page.get_by_role("button", name="Length", exact=True).click()
    expect(choose).to_have_value("")
    expect(note).to_be_hidden()
    expect(names).to_have_text([f"demo_{n}" for n in range(8)])  # lengths grow with the number
    expect(rows.first).not_to_have_attribute("title", re.compile("."))


def test_a_sort_click_holds_while_the_table_redraws_under_it(page, site: Site, tmp_path: Path) -> None:
    """The mouse goes down on a header, a slow page answers and the rows redraw, then the mouse comes up.

    The browser fires a click only if both land on one element, so a header drawn again with the rows
    lost such clicks: a labeler who filtered and then sorted quickly saw the sort ignored."""
    dataset = upload(site, write_demo_file(tmp_path / "redraw_mh.hdf5", n_demos=6, seed=19))
    sign_in(page, site)
    page.goto(f"{site.url}/#/datasets/{dataset['id']}")
    rows = page.locator("table[aria-label=Demos] tbody tr")
    expect(rows).to_have_count(6)
    held: list = []  # the filter's page, held back until the mouse is down on a header
    asked: list = []

    def hold_the_filters_page(route) -> None:  # type: ignore[no-untyped-def]
        if "unlabeled=true" in route.request.url and not asked:
            asked.append(route.request.url)
            held.append(route)
        else:
            route.continue_()

    page.route(re.compile(r".*/api/v1/datasets/[^/]+/demos\?.*"), hold_the_filters_page)
    page.get_by_role("group", name="Filters").get_by_label("unlabeled").check()
    for _ in range(250):  # the filter's page is asked for, and held back
        if held:
            break
        page.wait_for_timeout(20)
    assert held, "the filter asked for no page"

    length = page.get_by_role("button", name="Length", exact=True)
    box = length.bounding_box()
    assert box is not None
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    first_row = "document.querySelector('table[aria-label=Demos] tbody tr')"
    page.evaluate(f"() => {{ {first_row}.dataset.drawnBefore = 'yes'; }}")
    page.mouse.down()
    held.pop().continue_()
    page.wait_for_function(f"() => !{first_row}.dataset.drawnBefore")  # the rows are drawn again
    page.mouse.up()
    expect(page.locator("th", has=length)).to_have_attribute("aria-sort", "ascending")
    expect(page.locator("th", has=page.get_by_role("button", name="Demo", exact=True))).to_have_attribute(
        "aria-sort", "none")


def test_deleting_a_dataset_asks_first(page, site: Site, tmp_path: Path) -> None:
    dataset = upload(site, write_demo_file(tmp_path / "delete_me.hdf5", n_demos=4, seed=13))
    sign_in(page, site)
    row = page.locator(f'tr[data-dataset-id="{dataset["id"]}"]')
    row.get_by_role("button", name="Delete delete_me.hdf5").click()
    dialog = page.get_by_role("dialog", name="Delete dataset delete_me.hdf5?")
    expect(dialog).to_contain_text("every label, and the jobs, rankings and exports made from it")
    dialog.get_by_role("button", name="Cancel").click()
    expect(dialog).to_have_count(0)
    assert site.api.get(f"/api/v1/datasets/{dataset['id']}").status_code == 200
    row.get_by_role("button", name="Delete delete_me.hdf5").click()
    page.get_by_role("dialog").get_by_role("button", name="Delete").click()
    expect(page.locator(".toast-success")).to_contain_text("Deleted delete_me.hdf5.")
    expect(row).to_have_count(0)
    gone = site.api.get(f"/api/v1/datasets/{dataset['id']}")
    assert gone.status_code == 404, gone.text
