"""End to end in a real headless browser: Debian's chromium driven by Playwright.

Open the page, find the cartwheel 49_06, mark frames 120–360 on its
timeline, run the query, and watch the top result and then the other
cartwheel (49_07) play beside the clip.  Chromium is never downloaded by
the test tool: ``make test`` installs Debian's package when it is missing;
without any chromium on the machine this test is skipped.
"""
from __future__ import annotations

import os
import shutil
import time
from contextlib import contextmanager

import pytest
from playwright.sync_api import expect, sync_playwright

from smofinder.web import App
from tests.web_helpers import running

CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _chromium() -> str | None:
    given = os.environ.get("SMOFINDER_CHROMIUM")
    if given:
        return given
    return next((path for path in map(shutil.which, CHROMIUM_NAMES) if path), None)


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    """Headless chromium (a fresh profile); skips only when there is no chromium at all."""
    executable = _chromium()
    if executable is None:
        pytest.skip(f"no chromium found (looked for {', '.join(CHROMIUM_NAMES)} on PATH and $SMOFINDER_CHROMIUM); "
                    "'make test' installs Debian's chromium when run as root")
    with sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("chromium-profile")), executable_path=executable, headless=True,
            args=CHROMIUM_FLAGS, viewport={"width": 1400, "height": 950})
        yield context
        context.close()


@contextmanager
def _open(browser, app: App):
    """A page of ``app``'s server; its script errors are collected in ``page.errors``."""
    with running(app) as server:
        page = browser.new_page()
        page.errors = []
        page.on("pageerror", lambda e: page.errors.append(str(e)))
        page.goto(server.url)
        yield page
        page.close()
    app.close()


@pytest.fixture
def page(browser, cmu, cmu_index):
    with _open(browser, App(cmu_index.directory, library_root=cmu)) as page:
        yield page


def _frames_played(page, selector: str, seconds: float = 1.5) -> list[int]:
    seen = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        seen.append(int(page.get_attribute(selector, "data-frame")))
        time.sleep(0.1)
    return seen


def test_find_a_cartwheel_mark_it_and_watch_the_results(page):
    page.fill("#filter", "cartwheel")
    expect(page.locator("#motion-list li")).to_have_count(3)
    assert page.locator("#motion-list li .name").all_inner_texts() == ["05_06", "49_06", "49_07"]
    page.click("#motion-list li[data-name='49_06']")
    page.wait_for_selector("#query-view[data-motion='49_06'][data-frame]")
    assert "cartwheel" in page.inner_text("#query-title")

    # Mark frames 120..360 of 1..481 by dragging across the timeline.
    box = page.locator("#timeline").bounding_box()
    x = lambda frame: box["x"] + (frame - 1) / 480 * box["width"]  # noqa: E731
    y = box["y"] + box["height"] / 2
    page.mouse.move(x(120), y)
    page.mouse.down()
    page.mouse.move(x(240), y, steps=4)
    page.mouse.move(x(360), y, steps=4)
    page.mouse.up()
    start, end = int(page.input_value("#range-start")), int(page.input_value("#range-end"))
    assert abs(start - 120) <= 2 and abs(end - 360) <= 2

    page.fill("#k", "5")
    page.click("#run-query")
    page.wait_for_selector("#results tbody tr")
    motions = [row.get_attribute("data-motion") for row in page.locator("#results tbody tr").all()]
    assert motions[:2] == ["49_06", "49_07"]

    # The top result plays beside the clip, within its passage, in step with it.
    page.wait_for_selector("#result-view[data-motion='49_06'][data-frame]")
    top = page.locator("#results tbody tr").first.locator("td").nth(3).inner_text()
    lo, hi = (int(v) for v in top.split("–"))
    played = _frames_played(page, "#result-view")
    assert len(set(played)) > 3 and all(lo <= f <= hi for f in played)

    # Click the other cartwheel: it plays beside the clip.
    page.click("#results tbody tr[data-motion='49_07']")
    page.wait_for_selector("#result-view[data-motion='49_07']")
    assert "49_07" in page.inner_text("#result-title") and "cartwheel" in page.inner_text("#result-title")
    row = page.locator("#results tbody tr[data-motion='49_07'] td").nth(3).inner_text()
    lo, hi = (int(v) for v in row.split("–"))
    played = _frames_played(page, "#result-view")
    query_played = _frames_played(page, "#query-view", 0.5)
    assert len(set(played)) > 3 and all(lo <= f <= hi for f in played)
    assert all(start <= f <= end for f in query_played)

    # "Next 200 frames" moves the result's window on.
    page.fill("#nav-n", "100")
    page.click("#next-n")
    expect(page.locator("#result-title")).to_contain_text(f"frames {lo + 100}–{hi + 100} (+100)")
    later = _frames_played(page, "#result-view", 0.8)
    assert all(lo + 100 <= f <= hi + 100 for f in later)
    assert page.errors == []


def test_build_an_index_from_the_page_then_upload_a_clip(browser, cmu, tmp_path):
    lib = tmp_path / "root" / "lib"
    (lib / "49").mkdir(parents=True)
    for name in ("49.asf", "49_06.amc", "49_07.amc"):
        shutil.copy(cmu / "49" / name, lib / "49" / name)
    (lib / "trials.tsv").write_text("trial\tdescription\n49_06\tcartwheel\n49_07\tcartwheel\n")
    with _open(browser, App(tmp_path / "shards", library_root=tmp_path / "root")) as page:
        expect(page.locator("#index-stats")).to_contain_text("no index yet")
        page.fill("#build-folder", "lib")
        page.select_option("#build-mode", "index")
        page.click("#build-button")
        expect(page.locator("#build-status")).to_contain_text("indexed 2 motions", timeout=120_000)
        expect(page.locator("#index-stats")).to_contain_text("2 motions")
        expect(page.locator("#motion-list li")).to_have_count(2)
        assert page.locator("#motion-list li .desc").first.inner_text().startswith("cartwheel")

        page.set_input_files("#upload-motion", str(cmu / "49/49_07.amc"))
        page.set_input_files("#upload-asf", str(cmu / "49/49.asf"))
        page.click("#upload-button")
        page.wait_for_selector("#query-view[data-motion='49_07'][data-frame]")
        expect(page.locator("#upload-status")).to_contain_text("49_07: 471 frames")
        page.fill("#range-start", "57")
        page.fill("#range-end", "265")
        page.click("#run-query")
        page.wait_for_selector("#result-view[data-motion='49_07'][data-frame]")
        assert page.locator("#results tbody tr").first.get_attribute("data-motion") == "49_07"
        assert page.errors == []
