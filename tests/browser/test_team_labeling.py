"""Labeling as a team in the browser: a blind labeler's table has no sources; Ctrl/Shift-click selects rows that
one key labels in one act, z undoes it; `?` lists the keys; n follows the "label next" suggestion; the agreement
panel shows the labelers' kappa. Each step is checked against what the API then holds."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.api.conftest import write_demo_file
from tests.browser.conftest import CHROMIUM, Site
from tests.browser.test_web_ui import sign_in, upload

pytestmark = pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium (apt-get install chromium)")
sync_api = pytest.importorskip("playwright.sync_api")
expect = sync_api.expect


def _labels(site: Site, dataset_id: int) -> dict[str, str | None]:
    items = site.api.get(f"/api/v1/datasets/{dataset_id}/demos", params={"limit": 100}).json()["items"]
    return {d["name"]: d["label"] for d in items}


def _token(site: Site, name: str) -> str:
    created = site.api.post("/api/v1/tokens", json={"name": name, "role": "labeler"})
    assert created.status_code == 201, created.text
    return created.json()["token"]


def test_batch_label_undo_keys_and_label_next(page, site: Site, tmp_path: Path) -> None:
    dataset = upload(site, write_demo_file(tmp_path / "team_mh.hdf5", n_demos=10, seed=23))
    ds = dataset["id"]
    sign_in(page, site, _token(site, "tess"), name="tess")
    page.goto(f"{site.url}/#/datasets/{ds}")
    title = page.locator("#demo-title")
    expect(title).to_have_text("demo_0")

    # Blind by default: no source column, no source or filter key beside the buttons.
    expect(page.get_by_test_id("blind-note")).to_be_visible()
    headers = page.locator("table[aria-label=Demos] thead th")
    expect(headers).to_have_text(["Demo ▲", "Length", "Label"])
    expect(page.locator(".demo-panel")).not_to_contain_text("operator")
    expect(page.locator(".demo-panel")).not_to_contain_text("better")

    # Ctrl-click and Shift-click select demo_2..demo_5; one key labels all four in one act.
    def row(name: str):  # type: ignore[no-untyped-def]
        return page.locator(f'tr[data-demo="{name}"]')

    row("demo_2").click()
    expect(title).to_have_text("demo_2")
    row("demo_3").click(modifiers=["Control"])
    row("demo_5").click(modifiers=["Shift"])
    expect(page.locator("tr[data-marked=true]")).to_have_count(4)
    expect(page.get_by_test_id("mark-bar")).to_contain_text("4 demos selected")
    page.keyboard.press("3")
    for name in ("demo_2", "demo_3", "demo_4", "demo_5"):
        expect(row(name).locator("td.label-cell")).to_contain_text("bad")
    expect(page.locator("tr[data-marked=true]")).to_have_count(0)
    labels = _labels(site, ds)
    assert [n for n, v in labels.items() if v] == ["demo_2", "demo_3", "demo_4", "demo_5"]
    assert set(labels.values()) == {"bad", None}
    history = site.api.get(f"/api/v1/datasets/{ds}/demos/demo_4/labels").json()
    assert [(e["label"], e["labeler"]) for e in history] == [("bad", "tess")]

    # z undoes the whole batch.
    page.keyboard.press("z")
    for name in ("demo_2", "demo_3", "demo_4", "demo_5"):
        expect(row(name).locator("td.label-cell")).to_contain_text("unlabeled")
    assert not any(_labels(site, ds).values())
    page.keyboard.press("z")  # nothing left: said, not an error
    expect(page.locator(".toast").last).to_contain_text("nothing to undo")

    # ? lists the keys; Escape closes it.
    page.keyboard.press("?")
    help_dialog = page.get_by_role("dialog", name="Keyboard keys")
    expect(help_dialog).to_be_visible()
    expect(help_dialog).to_contain_text("undo your last label act")
    expect(help_dialog).to_contain_text("label next")
    page.keyboard.press("Escape")
    expect(help_dialog).to_have_count(0)

    # n follows the suggestion: before any ranking, the label-free order's first unlabeled demo.
    suggested = site.api.get(f"/api/v1/datasets/{ds}/label-next", params={"limit": 5}).json()
    assert suggested["basis"] == "order"
    expected = next(i["demo"] for i in suggested["items"] if i["demo"] != "demo_2")
    page.keyboard.press("n")
    expect(title).to_have_text(expected)
    expect(page.get_by_test_id("suggestion-note")).to_contain_text("sparc rank")
    page.keyboard.press("1")  # labels the suggestion
    expect(row(expected).locator("td.label-cell")).to_contain_text("good")
    assert _labels(site, ds)[expected] == "good"


def test_the_agreement_panel_shows_the_labelers_kappa(page, site: Site, tmp_path: Path) -> None:
    dataset = upload(site, write_demo_file(tmp_path / "agree_mh.hdf5", n_demos=6, seed=29))
    ds = dataset["id"]
    for name, labels in (("uma", ["good", "good", "bad", "bad", "okay", "okay"]),
                         ("vic", ["good", "bad", "bad", "bad", "okay", "good"])):
        token = _token(site, name)
        for i, label in enumerate(labels):
            response = site.api.put(f"/api/v1/datasets/{ds}/demos/demo_{i}/label", json={"label": label},
                                    headers={"Authorization": f"Bearer {token}"})
            assert response.status_code == 200, response.text
    expected = site.api.get(f"/api/v1/datasets/{ds}/label-agreement").json()
    sign_in(page, site)
    page.goto(f"{site.url}/#/datasets/{ds}")
    expect(page.locator("#demo-title")).to_have_text("demo_0")
    page.get_by_text("Labelers' agreement").click()
    panel = page.get_by_test_id("agreement")
    expect(panel.get_by_test_id("cohen-kappa")).to_have_text(f"{expected['pairs'][0]['cohen_kappa']:.2f}")
    expect(panel).to_contain_text("Disagreements (2)")
    panel.get_by_role("button", name="demo_5").click()
    expect(page.locator("#demo-title")).to_have_text("demo_5")
    # An admin switches the rule training reads; the API holds it.
    page.get_by_label("Training reads the").select_option("unanimous")
    expect(page.locator(".toast").last).to_contain_text("Labeling settings saved")
    assert site.api.get(f"/api/v1/datasets/{ds}/labeling-settings").json()["label_consensus"] == "unanimous"


def test_a_blind_labeler_sees_only_their_own_labels(page, site: Site, tmp_path: Path) -> None:
    dataset = upload(site, write_demo_file(tmp_path / "own_mh.hdf5", n_demos=4, seed=31))
    ds = dataset["id"]
    for demo, label in (("demo_0", "good"), ("demo_1", "bad")):  # the admin's labels, the latest anyone gave
        assert site.api.put(f"/api/v1/datasets/{ds}/demos/{demo}/label", json={"label": label}).status_code == 200
    sign_in(page, site, _token(site, "wes"), name="wes")
    page.goto(f"{site.url}/#/datasets/{ds}")
    expect(page.locator("#demo-title")).to_have_text("demo_0")
    row = page.locator('tr[data-demo="demo_0"] td.label-cell')
    expect(row).to_contain_text("unlabeled")
    expect(page.locator('tr[data-demo="demo_1"] td.label-cell')).to_contain_text("unlabeled")
    expect(page.get_by_test_id("current-label")).to_contain_text("unlabeled")
    expect(page.get_by_test_id("label-counts")).to_contain_text("0 of 4 labeled")
    expect(page.locator(".history")).to_have_text("Never labeled.")
    page.keyboard.press("2")  # wes's own label: shown to wes, and the demo's latest label for the admin
    expect(row).to_contain_text("okay")
    expect(page.get_by_test_id("label-counts")).to_contain_text("1 of 4 labeled")
    assert _labels(site, ds) == {"demo_0": "okay", "demo_1": "bad", "demo_2": None, "demo_3": None}
