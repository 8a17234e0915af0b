"""Running the web app's server in a thread and talking to it over HTTP."""
from __future__ import annotations

import http.client
import json
import threading
from contextlib import contextmanager
from typing import Iterator

from smofinder.web import App, Server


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
