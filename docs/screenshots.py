"""Regenerate the web app's screenshots of the docs, in Debian's chromium.

    .venv/bin/python docs/screenshots.py --shards shards/ [--chromium /usr/bin/chromium]

(``shards/`` an index of ``data/cmu``: ``make index DATA=data/cmu``.)  It serves
the index, opens the page, finds the cartwheel 49_06, marks frames 120–360,
queries and writes:

* ``docs/web-app.png``: the results list (one row per motion) beside the players;
* ``docs/web-export.png``: the export dialog;
* ``docs/web-link.png``: the link of the second result, reloaded in a new page;
* ``docs/web-phone.png``: the same on a 390×844 phone (touch, pixel ratio 2), scrolled to the figures;
* ``docs/web-4k.png``: a 3840×2160 screen (its canvases drawn at full size), saved at half size.
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
DOCS = ROOT / "docs"
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync"]


def _cartwheel(page, click=None) -> None:
    """Open 49_06, mark 120-360 and query: the page opens on the other cartwheel, 49_07."""
    click = click or page.click
    page.fill("#filter", "cartwheel")
    page.wait_for_selector("#motion-list[data-q='cartwheel'] li[data-name='49_06']")
    click("#motion-list li[data-name='49_06']")
    page.wait_for_selector("#query-view[data-motion='49_06'][data-frame]")
    page.fill("#range-start", "120")
    page.fill("#range-end", "360")
    click("#run-query")
    page.wait_for_selector("#result-view[data-motion='49_07'][data-frame]")
    page.wait_for_selector("#results canvas.thumb[data-poses]")
    page.wait_for_selector("#motion-list canvas.thumb[data-poses]")


def _devices(pw, chromium: str, url: str) -> None:
    from PIL import Image

    browser = pw.chromium.launch(executable_path=chromium, headless=True, args=FLAGS)
    phone = browser.new_context(viewport={"width": 390, "height": 844}, device_scale_factor=2,
                                has_touch=True, is_mobile=True)
    page = phone.new_page()
    page.goto(url)
    _cartwheel(page, page.tap)
    page.evaluate("document.getElementById('query-view').scrollIntoView()")
    time.sleep(1.2)
    page.screenshot(path=str(DOCS / "web-phone.png"))
    phone.close()
    big = browser.new_context(viewport={"width": 3840, "height": 2160})
    page = big.new_page()
    page.goto(url)
    _cartwheel(page)
    page.fill("#filter", "")  # a tall screen lists many motions
    page.wait_for_selector("#motion-list[data-q=''] li:nth-child(30) canvas.thumb[data-poses]")
    time.sleep(1.2)
    page.screenshot(path=str(DOCS / "web-4k.png"))
    big.close()
    browser.close()
    image = Image.open(DOCS / "web-4k.png").convert("RGB")  # half size, 256 colours: the docs need not carry 8 megapixels
    half = image.resize((image.width // 2, image.height // 2), Image.LANCZOS)
    half.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(DOCS / "web-4k.png", optimize=True)


def main() -> None:
    from playwright.sync_api import sync_playwright

    from smofinder.web import App
    from tests.web_helpers import running

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--shards", default="shards")
    parser.add_argument("--library", default=None)
    parser.add_argument("--chromium", default=shutil.which("chromium") or "/usr/bin/chromium")
    args = parser.parse_args()
    app = App(args.shards, args.library)
    with running(app) as server, sync_playwright() as pw, tempfile.TemporaryDirectory() as profile:
        browser = pw.chromium.launch_persistent_context(profile, executable_path=args.chromium, headless=True,
                                                        args=FLAGS, viewport={"width": 1400, "height": 950})
        page = browser.new_page()
        page.goto(server.url)
        _cartwheel(page)
        time.sleep(1.2)
        page.mouse.move(2, 2)  # no hover preview over the list
        page.keyboard.press(" ")  # paused: the frame goes into the link
        time.sleep(0.5)
        page.screenshot(path=str(DOCS / "web-app.png"))
        page.click("#export-button")
        time.sleep(0.3)
        page.screenshot(path=str(DOCS / "web-export.png"))
        page.keyboard.press("Escape")
        link = page.url
        again = browser.new_page()
        again.goto(link)
        again.wait_for_selector("#result-view[data-motion='49_07'][data-frame]")
        again.wait_for_selector("#motion-list canvas.thumb[data-poses]")
        time.sleep(0.8)
        again.screenshot(path=str(DOCS / "web-link.png"))
        browser.close()
        _devices(pw, args.chromium, server.url)
        print(f"wrote docs/web-app.png, docs/web-export.png, docs/web-link.png, docs/web-phone.png, docs/web-4k.png "
              f"(link {link.split('/', 3)[-1]})")
    app.close()


if __name__ == "__main__":
    main()
