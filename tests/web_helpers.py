"""Running the web app's server in a thread and talking to it over HTTP."""
from __future__ import annotations

import http.client
import json
import os
import shutil
import threading
from contextlib import contextmanager
from typing import Iterator

from smofinder.web import App, Server

# The browsers the real-browser tests drive (Debian's chromium; never one a test tool downloads).
CHROMIUM_NAMES = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def chromium_path() -> str | None:
    """``$SMOFINDER_CHROMIUM``, else the first of :data:`CHROMIUM_NAMES` on the PATH; ``None``: no chromium."""
    given = os.environ.get("SMOFINDER_CHROMIUM")
    if given:
        return given
    return next((path for path in map(shutil.which, CHROMIUM_NAMES) if path), None)


def chromium_or_skip() -> str:
    """:func:`chromium_path`, or the test skipped saying there is none."""
    import pytest

    executable = chromium_path()
    if executable is None:
        pytest.skip(f"no chromium found (looked for {', '.join(CHROMIUM_NAMES)} on PATH and $SMOFINDER_CHROMIUM); "
                    "'make test' installs Debian's chromium when run as root")
    return executable


@contextmanager
def serving(shards, library) -> Iterator[Server]:
    """An :class:`App` of the index ``shards`` and the library folder ``library``, served
    (:func:`running`) until the block ends, then closed."""
    app = App(shards, library_root=library)
    try:
        with running(app) as server:
            yield server
    finally:
        app.close()


@contextmanager
def running(app: App, **options) -> Iterator[Server]:
    """``app`` served on a free port of 127.0.0.1 until the block ends."""
    server = Server(app, "127.0.0.1", 0, **options)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        yield server
    finally:
        server.shutdown()
        server.server_close()
        thread.join(5)


def call(server: Server, method: str, path: str, body=None, headers: dict | None = None,
         raw: bytes | None = None) -> tuple[int, dict, object]:
    """``(status, headers, decoded JSON or bytes)`` of one request; ``body`` is sent as JSON."""
    conn = http.client.HTTPConnection(*server.server_address[:2], timeout=60)
    headers = dict(headers or {})
    data = raw
    if body is not None:
        data = json.dumps(body).encode()
        headers.setdefault("Content-Type", "application/json")
    conn.request(method, path, body=data, headers=headers)
    response = conn.getresponse()
    payload = response.read()
    conn.close()
    if response.getheader("Content-Type", "").startswith("application/json"):
        payload = json.loads(payload)
    return response.status, dict(response.getheaders()), payload


def query_in_page(page, start: int, end: int, k: int = 10, row: str = "#results tbody tr") -> None:
    """Mark frames ``start..end`` in a real browser's page, ask for ``k`` passages, and wait
    for ``row`` and the result player."""
    page.fill("#range-start", str(start))
    page.fill("#range-end", str(end))
    page.fill("#k", str(k))
    page.click("#run-query")
    page.wait_for_selector(row)
    page.wait_for_selector("#result-view[data-motion][data-frame]")

