"""The page on a phone, on HiDPI and 4K screens, on a server that stops, and what
animators need to trust it (issue 32, items 3-6), in Debian's chromium driven
by Playwright:

* a 390×844 phone with touch events: the panels stacked, nothing wider than the
  screen, figures of a usable size, a finger's drag on the timeline marks the
  clip, nothing covers the Find button;
* 3840×2160 and a 1920×1080 screen at devicePixelRatio 2: every canvas's backing
  store is its CSS size times the ratio (not 520×400 stretched); the motion list
  shows many rows on a tall screen; at 1440 px the timeline's labels never overlap;
* a server frozen (SIGSTOP) and one killed: the page says "server unreachable"
  with a Retry (no "searching…" forever, no "Failed to fetch"), and Retry works;
* links: the own-motion setting, the shifted window, the result and the frame
  reproduced by a fresh page, a "copy link" button, Back/Forward;
* the page opens on the best result that is not the clip itself (listed, tagged),
  result rows carry pose strips, and a hovered row plays in a preview;
* uploads checked before sending (what the file is, its size against the
  server's limit from /api/index), sent with progress, cancellable.

Chromium is never downloaded: without one on the machine these tests are skipped.
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import pytest
from playwright.sync_api import expect, sync_playwright

from smofinder.web import App
from tests.web_helpers import CHROMIUM_FLAGS, chromium_or_skip, query_in_page, running, serving


@pytest.fixture(scope="module")
def chromium():
    """A headless chromium for contexts of their own (viewport, pixel ratio, touch)."""
    executable = chromium_or_skip()
    with sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=executable, headless=True, args=CHROMIUM_FLAGS)
        yield browser
        browser.close()


@pytest.fixture(scope="module")
def server(cmu, cmu_index):
    with serving(cmu_index.directory, cmu) as server:
        yield server


@contextmanager
def _page(chromium, url: str, init_script: str | None = None, **options):
    """A page at ``url`` in a context of ``options``; script errors in ``page.errors``."""
    context = chromium.new_context(**options)
    if init_script:
        context.add_init_script(init_script)
    page = context.new_page()
    page.errors = []
    page.on("pageerror", lambda e: page.errors.append(str(e)))
    page.goto(url)
    try:
        yield page
    finally:
        context.close()


def _open(page, name: str, filter_text: str, tap: bool = False) -> None:
    page.fill("#filter", filter_text)
    page.wait_for_selector(f"#motion-list[data-q='{filter_text}'] li[data-name='{name}']")
    (page.tap if tap else page.click)(f"#motion-list li[data-name='{name}']")
    page.wait_for_selector(f"#query-view[data-motion='{name}'][data-frame]")


def _query(page, start: int, end: int, k: int = 10) -> None:
    query_in_page(page, start, end, k, row="#results tbody tr.selected")


def _hash(page) -> dict:
    return dict(re.findall(r"([a-z]+)=([^&]*)", page.evaluate("location.hash")))


SIZES = """() => [...document.querySelectorAll('canvas')].filter((c) => c.clientWidth > 0).map((c) => ({
  id: c.id || c.className, width: c.width, height: c.height, cssWidth: c.clientWidth, cssHeight: c.clientHeight}))"""


def _swipe(cdp, points: list[tuple[float, float]]) -> None:
    """One finger down at the first of ``points`` (CSS px), moved through the others, lifted."""
    kinds = ["touchStart"] + ["touchMove"] * (len(points) - 1)
    for kind, (x, y) in zip(kinds, points):
        cdp.send("Input.dispatchTouchEvent", {"type": kind, "touchPoints": [{"x": x, "y": y}]})
    cdp.send("Input.dispatchTouchEvent", {"type": "touchEnd", "touchPoints": []})


def _assert_sharp(page, ratio: float) -> list[dict]:
    """Every canvas on show has a backing store of its CSS size times ``ratio``."""
    canvases = page.evaluate(SIZES)
    assert {"query-view", "result-view", "timeline", "result-timeline"} <= {c["id"] for c in canvases}
    for c in canvases:
        assert c["width"] == round(c["cssWidth"] * ratio) and c["height"] == round(c["cssHeight"] * ratio), c
    return canvases


def test_a_phone_stacks_the_panels_and_a_finger_marks_the_clip(chromium, server):
    with _page(chromium, server.url, viewport={"width": 390, "height": 844}, device_scale_factor=3,
               has_touch=True, is_mobile=True) as page:
        _open(page, "49_06", "cartwheel", tap=True)
        # Nothing wider than the screen; the panels one above the other.
        assert page.evaluate("document.documentElement.scrollWidth") <= 390
        boxes = page.evaluate("""() => Object.fromEntries(['library', 'stage', 'upload-panel', 'build-panel', 'query-view', 'result-view', 'timeline',
            'query-panel', 'results-box', 'transport'].map((id) => {
              const r = document.getElementById(id).getBoundingClientRect();
              return [id, {left: r.left, right: r.right, top: r.top + scrollY, bottom: r.bottom + scrollY, width: r.width, height: r.height}];
            }))""")
        for name, box in boxes.items():
            assert box["left"] >= 0 and box["right"] <= 390, (name, box)
        # The motions, then the figures and results, then the upload and index panels.
        assert boxes["library"]["bottom"] <= boxes["stage"]["top"] < boxes["stage"]["bottom"] <= boxes["upload-panel"]["top"]
        assert boxes["upload-panel"]["bottom"] <= boxes["build-panel"]["top"]
        assert boxes["query-view"]["bottom"] <= boxes["result-view"]["top"]
        # Figures of a usable size (not 14×11 px), drawn at the phone's pixel ratio.
        for view in ("query-view", "result-view"):
            assert boxes[view]["width"] >= 340 and boxes[view]["height"] >= 260
        _assert_sharp(page, 3)

        # A finger drags along the timeline (touch events, as a phone sends them): it marks frames 120-360.
        page.locator("#timeline").scroll_into_view_if_needed()
        box = page.locator("#timeline").bounding_box()
        x = lambda frame: box["x"] + (frame - 1) / 480 * box["width"]  # noqa: E731
        y = box["y"] + box["height"] / 2
        cdp = page.context.new_cdp_session(page)
        _swipe(cdp, [(x(frame), y) for frame in (120, 160, 220, 280, 340, 360)])
        start, end = int(page.input_value("#range-start")), int(page.input_value("#range-end"))
        assert abs(start - 120) <= 3 and abs(end - 360) <= 3
        # A sideways swipe on a figure turns its camera, and a tap on Find right after it is a
        # click (when the browser flung the swipe, the tap only stopped the fling: 2 of 3 runs).
        camera = page.get_attribute("#query-view", "data-camera")
        page.locator("#query-view").scroll_into_view_if_needed()
        qbox = page.locator("#query-view").bounding_box()
        cy = qbox["y"] + qbox["height"] / 2
        _swipe(cdp, [(qbox["x"] + dx, cy) for dx in (100, 120, 140, 160, 200)])
        assert page.get_attribute("#query-view", "data-camera") != camera

        # Nothing covers the Find button: a tap at its middle reaches it and the query runs.
        page.locator("#run-query").scroll_into_view_if_needed()
        hit = page.evaluate("""() => { const r = document.getElementById('run-query').getBoundingClientRect();
            return document.elementFromPoint(r.x + r.width / 2, r.y + r.height / 2).id; }""")
        assert hit == "run-query"
        page.tap("#run-query")
        page.wait_for_selector("#result-view[data-motion='49_07'][data-frame]")
        assert page.evaluate("document.documentElement.scrollWidth") <= 390
        box = page.locator("#results-box").bounding_box()
        assert box["x"] >= 0 and box["x"] + box["width"] <= 390
        # An upward swipe on a figure still scrolls the page (only sideways swipes are the figure's).
        page.locator("#query-view").scroll_into_view_if_needed()
        qbox, before = page.locator("#query-view").bounding_box(), page.evaluate("scrollY")
        cx = qbox["x"] + qbox["width"] / 2
        _swipe(cdp, [(cx, qbox["y"] + dy) for dy in (250, 230, 200, 160, 120, 80)])
        page.wait_for_function(f"() => scrollY > {before}")
        assert page.errors == []


@pytest.mark.parametrize("screen", [{"viewport": {"width": 3840, "height": 2160}},
                                    {"viewport": {"width": 1920, "height": 1080}, "device_scale_factor": 2}],
                         ids=["3840x2160", "1920x1080@2x"])
def test_4k_and_hidpi_canvases_have_full_pixel_size(chromium, server, screen):
    ratio = screen.get("device_scale_factor", 1)
    with _page(chromium, server.url, **screen) as page:
        _open(page, "49_06", "cartwheel")
        _query(page, 120, 360)
        page.wait_for_selector("#results canvas.thumb[data-poses='5']")
        canvases = _assert_sharp(page, ratio)
        views = [c for c in canvases if c["id"] in ("query-view", "result-view")]
        assert all(c["width"] >= 1500 for c in views), views  # not 520×400 stretched
        # A window made narrower: the canvases follow.
        page.set_viewport_size({"width": screen["viewport"]["width"] // 2, "height": screen["viewport"]["height"]})
        page.wait_for_function("() => { const c = document.getElementById('query-view'); "
                               f"return c.width === Math.round(c.clientWidth * {ratio}); }}")
        _assert_sharp(page, ratio)
        if ratio == 1:
            # A tall screen lists many motions (9 at 360 px before).
            page.set_viewport_size(screen["viewport"])
            page.fill("#filter", "")
            page.wait_for_selector("#motion-list[data-q=''] li:nth-child(40)")
            shown = page.evaluate("""() => { const list = document.getElementById('motion-list').getBoundingClientRect();
                return [...document.querySelectorAll('#motion-list li')].filter((li) => {
                  const r = li.getBoundingClientRect(); return r.top >= list.top && r.bottom <= list.bottom; }).length; }""")
            assert shown >= 30
        assert page.errors == []


def test_timeline_labels_never_overlap_at_1440_px(chromium, server):
    with _page(chromium, server.url, viewport={"width": 1440, "height": 900}) as page:
        # Motions of many lengths: 1.1 s to over a minute.
        motions = page.request.get(server.url + "api/motions?limit=1000").json()["motions"]
        by_length = sorted(motions, key=lambda m: m["n_frames"])
        picks = [by_length[i * (len(by_length) - 1) // 7] for i in range(8)]
        for m in picks:
            _open(page, m["name"], m["name"])
            width = page.evaluate("document.getElementById('timeline').clientWidth")
            for row in page.evaluate("JSON.parse(document.getElementById('timeline').dataset.labelBoxes)"):
                assert row, m["name"]  # some labels on each row
                assert all(0 <= a < b <= width for a, b in row), (m["name"], row)
                assert all(row[i][0] >= row[i - 1][1] + 4 for i in range(1, len(row))), (m["name"], row)
        assert page.errors == []


def test_a_stopped_server_shows_unreachable_and_retry(chromium, cmu, cmu_index):
    server = subprocess.Popen([str(Path(sys.executable).parent / "smofinder"), "serve", "--shards",
                               str(cmu_index.directory), "--port", "0", "--library", str(cmu)],
                              stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        url = server.stdout.readline().split()[2]  # "SMoFinder on http://127.0.0.1:PORT — …"
        with _page(chromium, url, "window.SMOFINDER_REQUEST_TIMEOUT_MS = 3000",
                   viewport={"width": 1400, "height": 900}) as page:
            _open(page, "49_06", "cartwheel")
            page.fill("#range-start", "120")
            page.fill("#range-end", "360")
            expect(page.locator("#offline")).to_be_hidden()
            # Frozen: the query gets no answer; after the timeout the page says so, with a Retry.
            os.kill(server.pid, signal.SIGSTOP)
            asked = time.monotonic()
            page.click("#run-query")
            expect(page.locator("#offline")).to_be_visible(timeout=10_000)
            assert time.monotonic() - asked < 9
            expect(page.locator("#offline")).to_contain_text("Server unreachable (no answer in 3 s)")
            expect(page.locator("#retry")).to_be_visible()
            assert page.inner_text("#query-status") != "searching…" and "unreachable" in page.inner_text("#query-status")
            assert page.locator("#spinner").is_hidden() and page.locator("#run-query").is_enabled()
            # Back again: Retry runs the query.
            os.kill(server.pid, signal.SIGCONT)
            page.click("#retry")
            page.wait_for_selector("#result-view[data-motion='49_07'][data-frame]")
            expect(page.locator("#offline")).to_be_hidden()
            # Killed: the next request fails at once, said in words (never "Failed to fetch").
            server.kill()
            server.wait(10)
            page.click("#run-query")
            expect(page.locator("#offline")).to_be_visible(timeout=5000)
            expect(page.locator("#offline")).to_contain_text("Server unreachable (no connection)")
            assert "Failed to fetch" not in page.inner_text("body")
            assert "unreachable" in page.inner_text("#query-status")
            assert page.errors == []
    finally:
        if server.poll() is None:
            os.kill(server.pid, signal.SIGCONT)
            server.kill()
        server.wait(10)


def test_links_hold_the_whole_state_and_copy_link(chromium, server):
    with _page(chromium, server.url, viewport={"width": 1400, "height": 950}) as page:
        page.context.grant_permissions(["clipboard-read", "clipboard-write"], origin=server.url.rstrip("/"))
        _open(page, "49_06", "cartwheel")
        _query(page, 120, 360)
        # Without the query's own motion; the third row; its window 100 frames on; paused at a frame.
        page.uncheck("#own-motion")
        page.wait_for_function("() => !document.getElementById('run-query').disabled && location.hash.includes('own=0')")
        page.wait_for_selector("#results tbody tr.selected")
        assert all(r != "49_06" for r in page.eval_on_selector_all("#results tbody tr", "rs => rs.map(r => r.dataset.motion)"))
        third = page.locator("#results tbody tr").nth(2)
        rank, motion = third.get_attribute("data-rank"), third.get_attribute("data-motion")
        lo, hi = int(third.get_attribute("data-start")), int(third.get_attribute("data-end"))
        third.click()
        page.wait_for_selector(f"#results tbody tr.selected[data-rank='{rank}']")
        page.fill("#nav-n", "100")
        page.click("#next-n")
        shifted = page.get_attribute("#result-timeline", "data-window")
        shift = int(shifted.split("-")[0]) - lo
        assert shift > 0  # (at most 100: the window stays within its motion)
        page.click("#play")
        expect(page.locator("#play")).to_have_text("Play")
        page.keyboard.press("ArrowRight")
        frame = page.get_attribute("#query-view", "data-frame")
        page.wait_for_function(f"() => location.hash.includes('frame={frame}')")
        state = _hash(page)
        assert (state["own"], state["result"], state["shift"], state["frame"]) == ("0", rank, str(shift), frame)

        # Copy link: the address, to the clipboard.
        page.click("#copy-link")
        expect(page.locator("#copy-status")).to_have_text("link copied")
        link = page.evaluate("navigator.clipboard.readText()")
        assert link == page.get_attribute("#copy-link", "data-link") and link.startswith(server.url)
        assert _hash(page) == dict(re.findall(r"([a-z]+)=([^&]*)", link.split("#", 1)[1]))

        # The link, opened afresh, shows what was seen.
        with _page(chromium, link, viewport={"width": 1400, "height": 950}) as again:
            again.wait_for_selector(f"#results tbody tr.selected[data-rank='{rank}']")
            again.wait_for_selector(f"#result-view[data-motion='{motion}'][data-frame]")
            expect(again.locator("#result-timeline")).to_have_attribute("data-window", shifted)
            assert not again.is_checked("#own-motion")
            assert all(r != "49_06" for r in again.eval_on_selector_all("#results tbody tr", "rs => rs.map(r => r.dataset.motion)"))
            assert again.get_attribute("#query-view", "data-frame") == frame
            expect(again.locator("#result-title")).to_contain_text(f"(+{shift})")
            assert again.errors == []

        # Back: the window unshifted; back: the best other result; back: the own motion included again.
        page.go_back()
        expect(page.locator("#result-timeline")).to_have_attribute("data-window", f"{lo}-{hi}")
        page.go_forward()
        expect(page.locator("#result-timeline")).to_have_attribute("data-window", shifted)
        page.go_back()
        page.go_back()
        page.wait_for_selector(f"#results tbody tr.selected:not([data-rank='{rank}'])")
        assert not page.is_checked("#own-motion")
        page.go_back()
        expect(page.locator("#own-motion")).to_be_checked()
        page.wait_for_selector("#results tbody tr[data-motion='49_06']")
        page.wait_for_selector("#result-view[data-motion='49_07']")
        assert page.errors == []


SLOW_QUERIES = """const fetched = window.fetch;
window.fetch = (url, options) => window.slowQueries && String(url).includes('/api/query')
  ? new Promise((ready) => setTimeout(ready, 1500)).then(() => fetched(url, options)) : fetched(url, options);"""


def test_a_setting_changed_while_its_query_runs_stays_out_of_the_entry_it_leaves(chromium, server):
    """The own-motion switch unticked, a frame stepped while the new query is answered: the
    frame's address write lands on the entry of the results still shown, and must not say
    own=0 there, or Back shows those results without the clip's own motion."""
    with _page(chromium, server.url, SLOW_QUERIES, viewport={"width": 1400, "height": 950}) as page:
        _open(page, "49_06", "cartwheel")
        _query(page, 120, 360)
        page.keyboard.press("ArrowRight")  # paused, a frame on
        page.wait_for_function("() => location.hash.includes('frame=')")
        shown = {k: v for k, v in _hash(page).items() if k != "frame"}
        page.evaluate("window.slowQueries = true")
        page.uncheck("#own-motion")
        page.keyboard.press("ArrowRight")  # while the query is answered: the frame written 300 ms on
        page.wait_for_timeout(800)
        assert "own=0" not in page.evaluate("location.hash")
        page.wait_for_function("() => !document.getElementById('run-query').disabled && location.hash.includes('own=0')")
        page.go_back()
        expect(page.locator("#own-motion")).to_be_checked()
        page.wait_for_selector("#results tbody tr[data-motion='49_06']")
        assert {k: v for k, v in _hash(page).items() if k != "frame"} == shown
        assert page.errors == []


def test_open_on_the_best_other_result_pose_strips_and_preview(chromium, server):
    with _page(chromium, server.url, viewport={"width": 1400, "height": 950}) as page:
        _open(page, "16_15", "16_15")
        _query(page, 100, 340, k=20)
        rows = page.locator("#results tbody tr")
        # The clip itself is listed first, tagged; the page opens on the next row, another motion's.
        assert rows.first.get_attribute("data-motion") == "16_15" and rows.first.get_attribute("data-rank") == "1"
        expect(rows.first.locator(".tag")).to_have_text("the clip itself")
        assert page.locator("#results tbody tr .tag.self").count() == 1
        selected = page.locator("#results tbody tr.selected")
        assert selected.get_attribute("data-rank") == rows.nth(1).get_attribute("data-rank")
        assert selected.get_attribute("data-motion") != "16_15"
        expect(page.locator("#result-view")).to_have_attribute("data-motion", selected.get_attribute("data-motion"))
        expect(page.locator("label:has(#own-motion)")).to_contain_text("the clip itself")

        # Each row has a strip of five poses of its passage (drawn as it scrolls into view).
        page.wait_for_selector("#results tbody tr:nth-child(3) canvas.thumb[data-poses='5']")
        strip = rows.nth(2).locator("canvas.thumb")
        assert (strip.get_attribute("data-start"), strip.get_attribute("data-end")) == (
            rows.nth(2).get_attribute("data-start"), rows.nth(2).get_attribute("data-end"))
        assert page.evaluate("""(c) => { const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
            let ink = 0; for (let i = 0; i < d.length; i += 4) if (d[i] < 200 || d[i + 2] < 200) ink++; return ink; }""",
                             strip.element_handle()) > 50

        # Hovering a row plays its passage in a preview; leaving it hides it.
        row = rows.nth(3)
        lo, hi = int(row.get_attribute("data-start")), int(row.get_attribute("data-end"))
        row.locator("td").nth(3).hover()
        preview = page.locator("#preview")
        expect(preview).to_be_visible()
        expect(preview).to_have_attribute("data-motion", row.get_attribute("data-motion"))
        frames = set()
        for _ in range(10):
            frames.add(int(preview.get_attribute("data-frame")))
            time.sleep(0.1)
        assert len(frames) > 3 and all(lo <= f <= hi for f in frames)
        page.mouse.move(5, 5)
        expect(preview).to_be_hidden()
        assert page.errors == []


@pytest.mark.filterwarnings("ignore:.*zero length")
def test_uploads_are_checked_before_sending_and_can_be_cancelled(chromium, server, cmu, cmu_index, bvh, tmp_path):
    sent = []
    with _page(chromium, server.url, viewport={"width": 1400, "height": 950}) as page:
        page.on("request", lambda r: sent.append(r) if r.url.endswith("/api/uploads") else None)
        expect(page.locator("#upload-limit")).to_contain_text("64.0 MB")
        # Not a BVH at all: 3 MB of binary data named .bvh; then text that is not one. Refused in the page.
        junk = tmp_path / "junk.bvh"
        junk.write_bytes(bytes(range(256)) * (3 << 12))
        page.set_input_files("#upload-motion", str(junk))
        page.click("#upload-button")
        expect(page.locator("#upload-status")).to_have_text("upload refused: junk: binary data, not a BVH text file")
        notes = tmp_path / "notes.bvh"
        notes.write_text("my animation notes\n")
        page.set_input_files("#upload-motion", str(notes))
        page.click("#upload-button")
        expect(page.locator("#upload-status")).to_have_text("upload refused: notes:1: not a BVH file: it does not start with HIERARCHY")
        assert "max-upload" not in page.inner_text("#upload-status") and sent == []

        # A real BVH on a slow line: progress, then Cancel; nothing is listed.
        cdp = page.context.new_cdp_session(page)
        cdp.send("Network.enable")
        cdp.send("Network.emulateNetworkConditions", {"offline": False, "latency": 20, "downloadThroughput": -1,
                                                      "uploadThroughput": 100_000})
        page.set_input_files("#upload-motion", str(bvh / "cmu" / "02" / "02_07.bvh"))
        page.click("#upload-button")
        expect(page.locator("#upload-status")).to_contain_text(re.compile(r"uploading \d+% of 1\.\d+ MB"))
        expect(page.locator("#upload-cancel")).to_be_visible()
        page.wait_for_function("() => document.getElementById('upload-progress').value > 0")
        page.click("#upload-cancel")
        expect(page.locator("#upload-status")).to_have_text("upload cancelled")
        expect(page.locator("#upload-cancel")).to_be_hidden()
        assert len(sent) == 1 and page.locator("#upload-list li").count() == 0
        cdp.send("Network.emulateNetworkConditions", {"offline": False, "latency": 0, "downloadThroughput": -1,
                                                      "uploadThroughput": -1})
        # Uploaded in full, it plays.
        page.set_input_files("#upload-motion", str(bvh / "cmu" / "02" / "02_01.bvh"))
        page.click("#upload-button")
        expect(page.locator("#upload-status")).to_have_text("02_01: 343 frames")
        page.wait_for_selector("#query-view[data-motion='02_01'][data-frame]")
        assert len(sent) == 2 and page.locator("#upload-list li").count() == 1
        assert page.errors == []

    # A server of a small limit: a file over it is refused in the page, saying the server's limit.
    app = App(cmu_index.directory, library_root=cmu)
    with running(app, max_body=200_000) as small, _page(chromium, small.url, viewport={"width": 1400, "height": 950}) as page:
        sent.clear()
        page.on("request", lambda r: sent.append(r) if r.url.endswith("/api/uploads") else None)
        expect(page.locator("#upload-limit")).to_contain_text("0.19 MB")
        page.set_input_files("#upload-motion", str(bvh / "cmu" / "02" / "02_01.bvh"))
        page.click("#upload-button")
        expect(page.locator("#upload-status")).to_contain_text(
            "upload refused before sending: 02_01.bvh makes a request of 0.25 MB; this server takes at most 0.19 MB")
        assert sent == [] and "error" in page.get_attribute("#upload-status", "class")
        # A file over the limit that is no BVH at all gets that reason, not the size (nor advice about it).
        page.set_input_files("#upload-motion", str(junk))
        page.click("#upload-button")
        expect(page.locator("#upload-status")).to_have_text("upload refused: junk: binary data, not a BVH text file")
        assert sent == []
        # One within the limit goes.
        page.set_input_files("#upload-motion", str(bvh / "cmu" / "02" / "02_03.bvh"))
        page.click("#upload-button")
        expect(page.locator("#upload-status")).to_contain_text(re.compile(r"^02_03: \d+ frames"))
        assert len(sent) == 1 and page.errors == []
    app.close()
