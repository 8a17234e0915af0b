"""End to end in a real headless browser: Debian's chromium driven by Playwright.

Open the page, find the cartwheel 49_06, mark frames 120–360 on its
timeline, run the query, and watch the top result and then the other
cartwheel (49_07) play beside the clip; then what a user does next: a query
that fails, the camera, links reloaded and walked with Back/Forward, the
keys, the result list (one row per motion, the query's own motion left out),
exports read back, uploads that do not fit and one with its mapping file.
Chromium is never downloaded by the test tool: ``make test`` installs
Debian's package when it is missing; without any chromium on the machine
these tests are skipped.  One server of the CMU index serves the module's
pages (each test opens a fresh page of it).
"""
from __future__ import annotations

import csv
import io
import json
import re
import shutil
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import pytest
from playwright.sync_api import expect, sync_playwright

import smofinder
from smofinder.web import App
from tests import rigs
from tests.web_helpers import CHROMIUM_FLAGS, call, chromium_or_skip, query_in_page, running, serving

DEFAULT_CAMERA = "0.000 0.209 1.000"  # turn, elevation (render.py's 12°), zoom


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    """Headless chromium (a fresh profile); skips only when there is no chromium at all."""
    executable = chromium_or_skip()
    with sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("chromium-profile")), executable_path=executable, headless=True,
            args=CHROMIUM_FLAGS, viewport={"width": 1400, "height": 950}, accept_downloads=True)
        yield context
        context.close()


@contextmanager
def _page(browser, url: str):
    """A page at ``url``; its script errors are collected in ``page.errors``."""
    page = browser.new_page()
    page.errors = []
    page.on("pageerror", lambda e: page.errors.append(str(e)))
    page.goto(url)
    try:
        yield page
    finally:
        page.close()


@contextmanager
def _open(browser, app: App):
    """A page of ``app``'s own server."""
    with running(app) as server, _page(browser, server.url) as page:
        page.server = server
        yield page
    app.close()


@pytest.fixture(scope="module")
def cmu_server(cmu, cmu_index):
    with serving(cmu_index.directory, cmu) as server:
        yield server


@pytest.fixture
def page(browser, cmu_server):
    with _page(browser, cmu_server.url) as page:
        page.server = cmu_server
        yield page


def _frames_played(page, selector: str, seconds: float = 1.5) -> list[int]:
    seen = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        seen.append(int(page.get_attribute(selector, "data-frame")))
        time.sleep(0.1)
    return seen


def _filter(page, text: str) -> None:
    page.fill("#filter", text)
    page.wait_for_selector(f"#motion-list[data-q='{text}']", state="attached")


def _open_motion(page, name: str, filter_text: str | None = None) -> None:
    _filter(page, filter_text or name)
    page.click(f"#motion-list li[data-name='{name}']")
    page.wait_for_selector(f"#query-view[data-motion='{name}'][data-frame]")


def _query(page, start: int, end: int, k: int = 10) -> None:
    query_in_page(page, start, end, k, row="#results tbody tr")


def _rows(page) -> list[dict]:
    return page.eval_on_selector_all("#results tbody tr", "rows => rows.map(r => ({...r.dataset, sub: r.classList.contains('sub'), selected: r.classList.contains('selected')}))")


def _hash(page) -> dict:
    return dict(re.findall(r"([a-z]+)=([^&]*)", page.evaluate("location.hash")))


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
    # The timeline has frame numbers and seconds: 481 frames at 120 Hz are 4 s.
    assert "100" in page.get_attribute("#timeline", "data-frame-ticks").split()
    assert {"1", "2", "3", "4"} <= set(page.get_attribute("#timeline", "data-second-ticks").split())

    page.fill("#k", "5")
    page.click("#run-query")
    page.wait_for_selector("#results tbody tr")
    motions = [row.get_attribute("data-motion") for row in page.locator("#results tbody tr").all()]
    assert motions[:2] == ["49_06", "49_07"]

    # The top result is the clip itself, listed and marked; the best other one plays beside the
    # clip, within its passage, in step with it.
    assert page.inner_text("#results tbody tr:first-child .tag") == "the clip itself"
    page.wait_for_selector("#result-view[data-motion='49_07'][data-frame]")
    top = page.locator("#results tbody tr.selected")
    assert top.get_attribute("data-rank") == "2" and top.get_attribute("data-motion") == "49_07"
    lo, hi = int(top.get_attribute("data-start")), int(top.get_attribute("data-end"))
    played = _frames_played(page, "#result-view")
    assert len(set(played)) > 3 and all(lo <= f <= hi for f in played)
    # The clip itself plays when asked for.
    page.click("#results tbody tr[data-rank='1']")
    page.wait_for_selector("#result-view[data-motion='49_06']")
    lo1, hi1 = int(page.get_attribute("#results tbody tr[data-rank='1']", "data-start")), int(page.get_attribute("#results tbody tr[data-rank='1']", "data-end"))
    played = _frames_played(page, "#result-view", 0.8)
    assert all(lo1 <= f <= hi1 for f in played)

    # Click the other cartwheel: it plays beside the clip.
    page.click("#results tbody tr[data-motion='49_07']")
    page.wait_for_selector("#result-view[data-motion='49_07']")
    assert "49_07" in page.inner_text("#result-title") and "cartwheel" in page.inner_text("#result-title")
    row = page.locator("#results tbody tr[data-motion='49_07']")
    lo, hi = int(row.get_attribute("data-start")), int(row.get_attribute("data-end"))
    played = _frames_played(page, "#result-view")
    query_played = _frames_played(page, "#query-view", 0.5)
    assert len(set(played)) > 3 and all(lo <= f <= hi for f in played)
    assert all(start <= f <= end for f in query_played)

    # "Next 200 frames" moves the result's window on; the result's timeline shows it.
    page.fill("#nav-n", "100")
    page.click("#next-n")
    expect(page.locator("#result-title")).to_contain_text(f"frames {lo + 100}–{hi + 100} (+100)")
    assert page.get_attribute("#result-timeline", "data-window") == f"{lo + 100}-{hi + 100}"
    later = _frames_played(page, "#result-view", 0.8)
    assert all(lo + 100 <= f <= hi + 100 for f in later)
    assert page.errors == []


def test_a_failed_query_clears_the_results_and_says_why(page):
    _open_motion(page, "49_06", "cartwheel")
    _query(page, 120, 360, k=5)
    assert len(_rows(page)) >= 2

    # k = 1000: the API refuses it; the old results go, the reason is shown.
    page.fill("#k", "1000")
    page.click("#run-query")
    expect(page.locator("#query-status")).to_have_text("k must be within 1..100, got 1000")
    expect(page.locator("#results tbody tr")).to_have_count(0)
    assert page.get_attribute("#result-view", "data-motion") is None

    # An empty k says so (not "got 0"); so does an empty ε.
    _query(page, 120, 360, k=5)
    page.fill("#k", "")
    page.click("#run-query")
    expect(page.locator("#query-status")).to_have_text("k is empty: give a whole number within 1..100")
    expect(page.locator("#results tbody tr")).to_have_count(0)
    page.fill("#k", "5")
    page.fill("#epsilon", "")
    page.keyboard.press("Enter")
    expect(page.locator("#query-status")).to_have_text("ε is empty: give a number within 0..10")
    page.fill("#epsilon", "0.4")

    # Typed frames outside the motion are refused as the API refuses them, never clamped.
    page.fill("#range-start", "0")
    page.fill("#range-end", "600")
    page.click("#run-query")
    expect(page.locator("#query-status")).to_have_text("frame range 0:600 is outside 49_06's frames 1..481")
    assert page.input_value("#range-start") == "0" and page.input_value("#range-end") == "600"
    page.fill("#range-start", "300")
    page.fill("#range-end", "200")
    page.click("#run-query")
    expect(page.locator("#query-status")).to_have_text("frame range 300:200 is reversed")

    # The API's own messages for a range without an upper end.
    answer = page.request.get(page.server.url + "api/motions?offset=-1")
    assert answer.status == 400 and answer.json()["error"] == "offset must be at least 0, got -1"
    assert page.errors == []


def test_each_motion_starts_from_the_default_camera_unless_locked(page):
    _open_motion(page, "49_06", "cartwheel")
    _query(page, 120, 360, k=5)
    assert page.get_attribute("#result-view", "data-camera") == DEFAULT_CAMERA
    box = page.locator("#result-view").bounding_box()
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.mouse.wheel(0, -400)
    page.mouse.down()
    page.mouse.move(box["x"] + box["width"] / 2 + 60, box["y"] + box["height"] / 2, steps=3)
    page.mouse.up()
    zoomed = page.get_attribute("#result-view", "data-camera")
    assert zoomed != DEFAULT_CAMERA
    page.click("#results tbody tr[data-motion='49_07']")
    page.wait_for_selector("#result-view[data-motion='49_07']")
    assert page.get_attribute("#result-view", "data-camera") == DEFAULT_CAMERA  # a new motion: the default camera

    # Locked: the user's camera stays for the next result.
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.mouse.wheel(0, -400)
    zoomed = page.get_attribute("#result-view", "data-camera")
    page.check("#lock-result-camera")
    page.click("#results tbody tr[data-rank='1']")
    page.wait_for_selector("#result-view[data-motion='49_06']")
    assert page.get_attribute("#result-view", "data-camera") == zoomed
    # The query's view too: a new motion resets it.
    qbox = page.locator("#query-view").bounding_box()
    page.mouse.move(qbox["x"] + qbox["width"] / 2, qbox["y"] + qbox["height"] / 2)
    page.mouse.wheel(0, 300)
    assert page.get_attribute("#query-view", "data-camera") != DEFAULT_CAMERA
    _open_motion(page, "49_07", "cartwheel")
    assert page.get_attribute("#query-view", "data-camera") == DEFAULT_CAMERA
    assert page.errors == []


def test_keys_and_links_reload_and_walk_back_and_forward(page):
    _open_motion(page, "49_06", "cartwheel")
    # Keys: Space pauses, arrows step one frame (Shift: ten), I and O mark the range, Enter queries.
    page.keyboard.press(" ")
    expect(page.locator("#play")).to_have_text("Play")
    box = page.locator("#timeline").bounding_box()
    page.mouse.click(box["x"] + 30, box["y"] + box["height"] / 2)  # a click on the timeline jumps
    frame = int(page.get_attribute("#query-view", "data-frame"))
    assert frame < 60
    page.keyboard.press("ArrowRight")
    page.keyboard.press("Shift+ArrowRight")
    assert int(page.get_attribute("#query-view", "data-frame")) == frame + 11
    page.click("#step-back")
    assert int(page.get_attribute("#query-view", "data-frame")) == frame + 10
    for _ in range(10):
        page.keyboard.press("Shift+ArrowRight")  # to frame + 110
    page.keyboard.press("i")
    for _ in range(20):
        page.keyboard.press("Shift+ArrowRight")
    page.keyboard.press("o")
    start, end = frame + 110, frame + 310
    assert (int(page.input_value("#range-start")), int(page.input_value("#range-end"))) == (start, end)
    page.keyboard.press("ArrowLeft")
    page.keyboard.press("]")  # the other key for the end
    assert int(page.input_value("#range-end")) == end - 1
    page.keyboard.press("Enter")
    page.wait_for_selector("#results tbody tr.selected[data-motion='49_07']")  # the best other result
    # N / P walk the rows.
    page.keyboard.press("p")
    page.wait_for_selector("#results tbody tr.selected[data-rank='1']")
    page.keyboard.press("n")
    page.wait_for_selector("#results tbody tr.selected[data-motion='49_07']")
    page.wait_for_selector("#result-view[data-motion='49_07']")
    # ? shows the keys.
    page.keyboard.press("?")
    expect(page.locator("#keys-dialog")).to_be_visible()
    expect(page.locator("#keys-dialog")).to_contain_text("next / previous result")
    page.keyboard.press("Escape")
    expect(page.locator("#keys-dialog")).to_be_hidden()

    # The address holds motion, range, k, ε, the result and (paused) the frame.
    page.keyboard.press(" ")
    expect(page.locator("#play")).to_have_text("Play")
    page.keyboard.press("ArrowRight")
    paused = int(page.get_attribute("#query-view", "data-frame"))
    page.wait_for_function(f"() => location.hash.includes('frame={paused}')")
    state = _hash(page)
    rank = page.get_attribute("#results tbody tr.selected", "data-rank")
    assert state["motion"] and (state["start"], state["end"], state["k"], state["result"]) == (
        str(start), str(end - 1), "10", rank)
    link = page.url

    # The link, opened afresh, shows the same.
    with _page(page.context, link) as again:
        again.wait_for_selector(f"#results tbody tr.selected[data-rank='{rank}']")
        again.wait_for_selector("#result-view[data-motion='49_07'][data-frame]")
        assert again.get_attribute("#query-view", "data-frame") == str(paused)
        assert (again.input_value("#range-start"), again.input_value("#range-end")) == (str(start), str(end - 1))
        expect(again.locator("#play")).to_have_text("Play")
        assert again.errors == []

    # Back: the result shown before (P went to the first); forward: this one again.
    page.go_back()
    page.wait_for_selector("#results tbody tr.selected[data-rank='1']")
    page.wait_for_selector("#result-view[data-motion='49_06']")
    page.go_forward()
    page.wait_for_selector(f"#results tbody tr.selected[data-rank='{rank}']")
    page.wait_for_selector("#result-view[data-motion='49_07']")
    # Back to before the query (the range marked, which replaces the address, not adds to it): no results.
    for _ in range(3):
        page.go_back()
    expect(page.locator("#results tbody tr")).to_have_count(0)
    assert "result" not in _hash(page) and page.get_attribute("#result-view", "data-motion") is None
    assert page.input_value("#range-start") == str(start)
    assert page.errors == []


def test_result_list_by_motion_own_motion_switch_and_exports(page, tmp_path):
    # Words match their other forms, several at once.
    _filter(page, "jumps")
    descriptions = page.locator("#motion-list li .desc").all_inner_texts()
    assert len(descriptions) > 5 and all("jump" in d.lower() for d in descriptions)
    _filter(page, "jumping forward")
    expect(page.locator("#motion-list li[data-name='16_05']")).to_be_visible()
    assert all("forward" in d.lower() and "jump" in d.lower() for d in page.locator("#motion-list li .desc").all_inner_texts())
    # Thumbnails: a strip of poses beside each motion in view.
    page.wait_for_selector("#motion-list li[data-name='16_05'] canvas.thumb[data-poses='5']")

    _open_motion(page, "16_15")
    # Figures: a walk has a foot on the floor, and the page marks it (data-contact: l, r or both).
    expect(page.locator("#query-view")).to_have_attribute("data-contact", re.compile(r"^[lr]{1,2}$"))
    _query(page, 100, 340, k=20)
    rows = _rows(page)
    # One row per motion, its best passage; the query's own motion first (its self-match).
    ids = [r["motionId"] for r in rows]
    assert len(ids) == len(set(ids)) and rows[0]["motion"] == "16_15" and rows[0]["rank"] == "1"
    assert [int(r["rank"]) for r in rows] == sorted(int(r["rank"]) for r in rows)
    # Every passage of a motion, expanded.
    more = page.locator("#results tbody tr button.expand").first
    owner = more.evaluate("b => b.closest('tr').dataset.motionId")
    n_more = int(more.inner_text().split("+")[1])
    more.click()
    assert sum(1 for r in _rows(page) if r["motionId"] == owner) == n_more + 1
    # Flat: every passage.
    page.uncheck("#group-results")
    flat = _rows(page)
    assert len(flat) == 20 and [r["rank"] for r in flat] == [str(i) for i in range(1, 21)]
    page.check("#group-results")
    # The switch leaves the query's own motion out: the page asks again, for k passages of other motions.
    page.uncheck("#own-motion")
    page.wait_for_function("() => !document.getElementById('run-query').disabled")
    page.uncheck("#group-results")
    others = _rows(page)
    assert len(others) == 20 and all(r["motion"] != "16_15" for r in others)
    page.check("#group-results")
    # A mini-timeline shows where the passage lies in its motion.
    first = page.locator("#results tbody tr").first
    left = first.locator(".mini span").evaluate("s => parseFloat(s.style.left)")
    width = first.locator(".mini span").evaluate("s => parseFloat(s.style.width)")
    assert 0 <= left <= 100 and 0 < width <= 100 and left + width <= 100.01
    # Rows below the fold are reached in the list's own scroll box, the players stay in view.
    page.check("#own-motion")
    page.wait_for_function("() => !document.getElementById('run-query').disabled")
    page.uncheck("#group-results")
    page.click("#results tbody tr[data-rank='20']")
    page.wait_for_selector("#results tbody tr.selected[data-rank='20']")
    assert page.evaluate("document.getElementById('result-view').getBoundingClientRect().top") >= 0
    assert page.evaluate("window.scrollY") == 0
    page.check("#group-results")

    # Export: the results as CSV and JSON, read back.
    page.click("#export-button")
    expect(page.locator("#export-dialog")).to_be_visible()
    with page.expect_download() as got:
        page.click("#export-csv")
    table = list(csv.DictReader(io.StringIO(Path(got.value.path()).read_text())))
    assert got.value.suggested_filename == "smofinder-16_15-100-340.csv"
    assert len(table) == 20 and table[0]["motion"] == "16_15" and table[0]["rank"] == "1"
    assert {"start", "end", "distance", "description"} <= set(table[0])
    with page.expect_download() as got:
        page.click("#export-json")
    data = json.loads(Path(got.value.path()).read_text())
    assert data["query"]["start"] == 100 and data["query"]["end"] == 340 and len(data["results"]) == 20
    # the query as the server answered it (docs/web-api.md), none of the page's own state
    assert set(data["query"]) <= {"name", "start", "end", "k", "epsilon", "dtw", "per_motion", "exclude_motion",
                                  "elapsed"}, data["query"]
    assert [r["rank"] for r in data["results"]] == [int(r["rank"]) for r in table]
    assert all("path" not in r for r in data["results"])  # no file of the server's
    # a name or description a spreadsheet would run as a formula is written with a ' first
    cells = page.evaluate("""['=HYPERLINK("http://evil.example","x")', '+1', '-2', '@SUM(A1)', '\\tx', 'ok', 3, -4]
                             .map(csvCell)""")
    assert cells == ['"\'=HYPERLINK(""http://evil.example"",""x"")"', '"\'+1"', '"\'-2"', '"\'@SUM(A1)"', '"\'\tx"',
                     "ok", "3", "-4"]
    page.keyboard.press("Escape")
    assert page.errors == []


def _upload_plays_and_queries(page, motion: Path, mapping: Path | None, status: str) -> None:
    """Upload ``motion`` (with a mapping file, or none), see ``status`` ("NAME: N frames"),
    then the upload plays and answers a query."""
    page.set_input_files("#upload-motion", str(motion))
    page.set_input_files("#upload-mapping", str(mapping) if mapping else [])
    page.click("#upload-button")
    expect(page.locator("#upload-status")).to_have_text(status)
    page.wait_for_selector(f"#query-view[data-motion='{status.split(':')[0]}'][data-frame]")
    _query(page, 2, 200, k=2)
    assert page.get_attribute("#query-status", "class") in ("hint", "hint ")


def _renamed_bvh(bvh: Path, tmp_path: Path) -> tuple[Path, Path]:
    """A CMU take whose joints are renamed j1..jN (a rig no shipped mapping fits),
    and the mapping file (JSON) that names its joints for the canonical bones."""
    from smofinder.kinematics.rigs import BONES

    source = bvh / "cmu" / "02" / "02_01.bvh"
    skeleton, _ = smofinder.read_bvh(source)
    text = source.read_text()
    names = re.findall(r"(?:ROOT|JOINT)\s+(\S+)", text)
    new = {name: f"j{i + 1}" for i, name in enumerate(names)}
    head, motion = text.split("MOTION", 1)
    head = re.sub(r"((?:ROOT|JOINT)\s+)(\S+)", lambda m: m.group(1) + new[m.group(2)], head)
    clip = tmp_path / "rig.bvh"
    clip.write_text(head + "MOTION" + motion)
    sm = skeleton.mapping
    mapping = {"root": new[skeleton.joints[sm.root].name]}
    mapping.update({bone: new[skeleton.joints[i].name] for bone, i in zip(BONES, sm.start) if i >= 0})
    mapping_file = tmp_path / "rig.json"
    mapping_file.write_text(json.dumps(mapping))
    return clip, mapping_file


@pytest.mark.filterwarnings("ignore:.*zero length")
def test_index_panel_and_uploads_that_do_not_fit(browser, cmu, bvh, tmp_path):
    lib = tmp_path / "lib"
    (lib / "49").mkdir(parents=True)
    for name in ("49.asf", "49_06.amc", "49_07.amc"):
        shutil.copy(cmu / "49" / name, lib / "49" / name)
    (lib / "trials.tsv").write_text("trial\tdescription\n49_06\tcartwheel\n49_07\tcartwheel\n")
    report = smofinder.build_index(lib, tmp_path / "shards", jobs=1)
    assert not report.failures
    clip, mapping_file = _renamed_bvh(bvh, tmp_path)
    # No --library: the root is the folder the index was built from, and the panel says what it is for.
    with _open(browser, App(tmp_path / "shards")) as page:
        expect(page.locator("#index-info")).to_contain_text("library root")
        expect(page.locator("#index-info")).to_contain_text("--library")
        assert str(tmp_path) not in page.inner_text("#index-info")  # no folder of the server's
        page.fill("#build-folder", ".")
        page.click("#build-button")
        expect(page.locator("#build-status")).to_contain_text(re.compile(r"indexed \d+ motions \("), timeout=120_000)
        assert "outside the library root" not in page.inner_text("#build-status")
        assert "error" not in (page.get_attribute("#build-status", "class") or "")

        # A rig no mapping fits (a 3-joint chain: not even the automatic mapping) is refused
        # at upload, in one line naming no server path.
        chain = tmp_path / "chain.bvh"
        chain.write_text(rigs.chain())
        page.set_input_files("#upload-motion", str(chain))
        page.click("#upload-button")
        expect(page.locator("#upload-status")).to_contain_text("no skeleton mapping fits its rig")
        message = page.inner_text("#upload-status")
        assert "\n" not in message and "/tmp" not in message and str(tmp_path) not in message
        assert "--mapping" not in message and "mapping file" in message
        assert page.locator("#upload-list li").count() == 0
        # A rig of renamed joints with its mapping file uploads, plays and queries.
        _upload_plays_and_queries(page, clip, mapping_file, "rig: 343 frames")

        # A GLB (a cgspeed take written to glTF, its T-pose row kept) goes up in base64, plays and queries.
        from smofinder.formats.bvh import read_bvh_file
        from tests.oracles.gltf_writer import write_gltf

        glb = write_gltf(*read_bvh_file(bvh / "cmu" / "02" / "02_01.bvh"), tmp_path / "walk.glb")
        _upload_plays_and_queries(page, glb, None, "walk: 344 frames")

        # An AMC with another subject's ASF: read, but said.
        page.set_input_files("#upload-mapping", [])
        page.set_input_files("#upload-motion", str(cmu / "49/49_07.amc"))
        page.set_input_files("#upload-asf", str(cmu / "02/02.asf"))
        page.click("#upload-button")
        expect(page.locator("#upload-status")).to_contain_text("02.asf may not be 49_07's skeleton")
        assert "warning" in page.get_attribute("#upload-status", "class")
        # ... and one whose bones do not fit is refused, in one line.
        bad = tmp_path / "49bad.asf"
        text = (cmu / "49/49.asf").read_text()
        at = text.index("dof", text.index("name lfemur"))
        bad.write_text(text[:at] + "dof rx ry" + text[text.index("\n", at):])
        page.set_input_files("#upload-asf", str(bad))
        page.click("#upload-button")
        expect(page.locator("#upload-status")).to_have_text("upload refused: 49_07:30: bone 'lfemur' has 3 values, expected 2 (rx ry)")

        # The uploads are listed, tagged, and open again after another motion.
        expect(page.locator("#upload-list li")).to_have_count(3)
        assert page.locator("#upload-list li .tag").all_inner_texts() == ["uploaded"] * 3
        assert "GLTF, 344 frames" in page.inner_text("#upload-list li[data-name='walk']")
        page.click("#motion-list li[data-name='49_06']")
        page.wait_for_selector("#query-view[data-motion='49_06'][data-frame]")
        page.click("#upload-list li[data-name='rig']")
        page.wait_for_selector("#query-view[data-motion='rig'][data-frame]")
        assert "uploaded" in page.inner_text("#query-title")
        assert page.locator("#upload-list li.selected").get_attribute("data-name") == "rig"
        assert page.errors == []


def test_first_query_after_the_server_starts(browser, cmu, cmu_index, capsys):
    """Issue 17: the wait the page shows (request to the first frame played) for the first
    query of a `smofinder serve` process just started, as a user starts it after `make`,
    then for a warm one: both within 2 s."""
    server = subprocess.Popen([str(Path(sys.executable).parent / "smofinder"), "serve", "--shards",
                               str(cmu_index.directory), "--port", "0", "--library", str(cmu)],
                              stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        url = server.stdout.readline().split()[2]  # "SMoFinder on http://127.0.0.1:PORT — …"
        with _page(browser, url) as page:
            _open_motion(page, "49_06", "cartwheel")
            waits = []
            for k in (10, 5):
                page.fill("#range-start", "120")
                page.fill("#range-end", "360")
                page.fill("#k", str(k))
                page.click("#run-query")
                page.wait_for_function("() => document.getElementById('wait').dataset.ms !== undefined")
                waits.append(int(page.get_attribute("#wait", "data-ms")) / 1000)
                expect(page.locator("#wait")).to_contain_text("you waited")
                page.evaluate("delete document.getElementById('wait').dataset.ms")
            with capsys.disabled():
                print(f"\npage wait: first query after start {waits[0]:.2f} s, warm query {waits[1]:.2f} s")
            assert waits[0] <= 2.0 and waits[1] <= 2.0
            assert page.errors == []
    finally:
        server.terminate()
        server.wait(30)


def test_export_the_clip_and_a_result_passage_as_bvh_and_amc(page):
    """Needs the export route (GET /api/export?motion_id=ID&start=A&end=B&format=bvh|amc|asf)."""
    _open_motion(page, "49_06", "cartwheel")
    _query(page, 120, 360, k=5)
    page.click("#results tbody tr[data-motion='49_07']")
    page.wait_for_selector("#result-view[data-motion='49_07'][data-frame]")
    row = page.locator("#results tbody tr[data-motion='49_07']")
    lo, hi = int(row.get_attribute("data-start")), int(row.get_attribute("data-end"))
    page.click("#export-button")
    expect(page.locator("#export-result")).to_contain_text(f"49_07 {lo}–{hi}")
    files = {}
    for part, fmt in (("clip", "bvh"), ("result", "bvh"), ("result", "amc"), ("result", "asf")):
        with page.expect_download() as got:
            page.click(f"#export-{part} a.{fmt}")
        files[part, fmt] = Path(got.value.path()).read_text()
    bvh_frames = lambda text: int(re.search(r"Frames:\s*(\d+)", text).group(1))  # noqa: E731
    assert files["clip", "bvh"].startswith("HIERARCHY") and bvh_frames(files["clip", "bvh"]) == 360 - 120 + 1
    assert bvh_frames(files["result", "bvh"]) == hi - lo + 1
    assert ":version" in files["result", "asf"] and ":bonedata" in files["result", "asf"]
    assert len(re.findall(r"(?m)^\d+\s*$", files["result", "amc"])) == hi - lo + 1
    assert page.errors == []


ATTACK_PAGE = """<!doctype html><meta charset="utf-8"><title>attack</title><body><script>
const results = [];
let target = "";
async function attempt(what, run) {
  try { results.push([`${what} ${target}`, await run()]); } catch (e) { results.push([`${what} ${target}`, "failed: " + e.name]); }
}
async function attack(app) {
  target = app;
  const clip = JSON.stringify({motion_id: MID, start: 1, end: 100});
  await attempt("read index", async () => JSON.stringify(await (await fetch(app + "/api/index")).json()));
  await attempt("read positions", async () => (await fetch(app + "/api/motions/MID/positions")).text());
  await attempt("positions no-cors", async () => (await fetch(app + "/api/motions/MID/positions?step=1&start=1&end=400",
                                                            {mode: "no-cors"})).type);
  await attempt("query json", async () => (await fetch(app + "/api/query", {method: "POST", body: clip,
                                                        headers: {"Content-Type": "application/json"}})).text());
  await attempt("build text/plain", async () => (await fetch(app + "/api/index", {method: "POST", mode: "no-cors",
                                                  headers: {"Content-Type": "text/plain"}, body: '{"folder": "."}'})).type);
  await attempt("upload no-cors", async () => (await fetch(app + "/api/uploads", {method: "POST", mode: "no-cors",
                                                 body: JSON.stringify({name: "x.bvh", bvh: "HIERARCHY"})})).type);
  await attempt("query-file no-cors", async () => (await fetch(app + "/api/query-file", {method: "POST",
                                                   mode: "no-cors", body: '{"path": "/etc/passwd"}'})).type);
  await attempt("export img", () => new Promise((done) => {
    const img = new Image(); img.onload = () => done("loaded"); img.onerror = () => done("error");
    img.src = app + "/api/export?motion_id=MID&format=bvh";
  }));
  for (const route of ["/api/index", "/api/uploads"]) {  // a form post, as a page can make without asking
    await attempt("form " + route, () => new Promise((done) => {
      const frame = document.createElement("iframe"); frame.name = "f" + results.length;
      document.body.append(frame);
      const form = document.createElement("form");
      Object.assign(form, {method: "POST", action: app + route, enctype: "text/plain", target: frame.name});
      const input = document.createElement("input");
      input.name = '{"folder": ".", "name": "x.bvh", "bvh": "'; input.value = '"}';
      form.append(input); document.body.append(form);
      frame.onload = () => done("sent"); form.submit(); setTimeout(() => done("timeout"), 3000);
    }));
  }
}
(async () => { for (const app of TARGETS) await attack(app); window.attackDone = results; })();
</script>"""


def test_a_page_of_another_origin_gets_no_data_and_causes_no_build_or_upload(browser, cmu, cmu_index, tmp_path):
    """A page served from another port (and, through ``localhost``, another site) tries
    what a page can do without asking the user: reads, no-cors fetches, a JSON POST (its
    preflight), form POSTs and an image; it reads nothing, and the server builds, uploads,
    queries, exports and computes positions for none of them."""
    import http.server
    import logging
    import threading

    app = App(cmu_index.directory, library_root=cmu)
    calls = []
    for action in ("build", "upload", "query", "query_file", "export", "positions", "align"):
        original = getattr(app, action)
        setattr(app, action, lambda *a, _name=action, _f=original, **k: (calls.append(_name), _f(*a, **k))[1])
    lines = []
    handler = logging.Handler()
    handler.emit = lambda record: lines.append(record.getMessage())
    weblog = logging.getLogger("smofinder.web")
    level = weblog.level
    weblog.addHandler(handler)
    weblog.setLevel(logging.INFO)  # the answers' request lines and statuses
    try:
        with running(app) as server:
            port = server.server_address[1]
            mid = next(m["id"] for m in app.index.motions() if m["name"] == "49_06")
            (tmp_path / "attack.html").write_text(
                ATTACK_PAGE.replace("MID", str(mid))
                .replace("TARGETS", json.dumps([f"http://127.0.0.1:{port}", f"http://localhost:{port}"])))
            class Quiet(http.server.SimpleHTTPRequestHandler):
                def log_message(self, *args):
                    pass

            evil = http.server.ThreadingHTTPServer(("127.0.0.1", 0), lambda *a: Quiet(*a, directory=str(tmp_path)))
            threading.Thread(target=evil.serve_forever, daemon=True).start()
            try:
                with _page(browser, f"http://127.0.0.1:{evil.server_address[1]}/attack.html") as page:
                    page.wait_for_function("window.attackDone", timeout=60_000)
                    results = dict(page.evaluate("window.attackDone"))
                    time.sleep(0.5)  # the last answers logged
                    answered = [line for line in lines if re.search(r'"(GET|POST|OPTIONS) /api/', line)]
            finally:
                evil.shutdown()
                evil.server_close()
            assert call(server, "GET", "/api/index")[0] == 200  # the server's own requests still work
    finally:
        weblog.removeHandler(handler)
        weblog.setLevel(level)
        app.close()
    assert len(results) == 20, results
    for what, got in results.items():
        if what.startswith(("read", "query json")):
            assert got.startswith("failed"), (what, got)  # nothing read
    assert calls == [], calls  # no build, upload, query, export or positions
    assert not app.uploads._items and app.builder.status()["state"] == "idle"
    assert len(answered) == 20 and all(re.search(r'" (403|405) ', line) for line in answered), answered
    assert any("/api/index" in line and '" 403 ' in line for line in answered)


def test_a_server_with_a_token_opens_at_its_address_and_the_page_works(browser, cmu, cmu_index):
    """``/?token=…`` sets the cookie and goes on to ``/``: the page's requests carry it; without
    the token the page is a 401."""
    app = App(cmu_index.directory, library_root=cmu)
    with running(app, token="page-token-1234") as server:
        with _page(browser, server.url) as page:
            assert "token" in page.inner_text("body")  # the 401's message
        with _page(browser, server.page_url) as page:
            assert page.url == server.url  # sent on to / (the token is not left in the address)
            _open_motion(page, "49_06", "cartwheel")
            _query(page, 120, 360, k=3)
            assert page.errors == []
    app.close()
