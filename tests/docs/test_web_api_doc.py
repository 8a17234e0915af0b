"""docs/web-api.md documents exactly the routes the web server dispatches.

The routes come from the server's own tables (``GET_ROUTES`` and
``POST_ROUTES`` of :mod:`smofinder.web.server`, which its dispatch reads):
each is documented as ``GET /path`` or ``POST /path`` (a path parameter as an
upper-case word: ``/api/motions/ID``), every documented route exists, and a
real server answers each of them (not with its "no such endpoint" 404)."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from smofinder.web import App
from smofinder.web import server as web_server
from tests.web_helpers import call, running

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "web-api.md"
DOCUMENTED = re.compile(r"`(GET|POST|HEAD|PUT|DELETE|PATCH|OPTIONS) (/[^`\s?]*)")
PLACEHOLDER = re.compile(r"[A-Z][A-Z_]*")
NOT_ROUTED = "no such page or API endpoint"


def _routes() -> list[tuple[str, str]]:
    """``(method, path regex)`` of every route the server dispatches."""
    return ([("GET", pattern) for pattern, _ in web_server.GET_ROUTES]
            + [("POST", pattern) for pattern, _ in web_server.POST_ROUTES])


def _documented() -> set[tuple[str, str]]:
    return set(DOCUMENTED.findall(DOC.read_text(encoding="utf-8")))


def _documents(doc_path: str, pattern: str) -> bool:
    """Whether ``doc_path`` (``/api/motions/ID``) is the documented form of ``pattern``:
    the same literal parts, each path parameter an upper-case placeholder."""
    match = re.fullmatch(pattern, doc_path)
    return bool(match) and all(PLACEHOLDER.fullmatch(g or "") for g in match.groups())


def test_the_server_has_routes():
    routes = _routes()
    assert len(routes) >= 10 and all(method in ("GET", "POST") for method, _ in routes)


@pytest.mark.parametrize("method,pattern", _routes())
def test_every_route_is_documented(method: str, pattern: str):
    docs = [path for m, path in _documented() if m == method and _documents(path, pattern)]
    assert docs, (f"route {method} {pattern} of smofinder/web/server.py is not documented in docs/web-api.md "
                  f"(as `{method} /path`, path parameters in capitals)")


def test_every_documented_route_exists():
    routes = _routes()
    unknown = sorted(f"{m} {p}" for m, p in _documented()
                     if not any(m == method and _documents(p, pattern) for method, pattern in routes))
    assert not unknown, f"docs/web-api.md documents routes the server does not have: {unknown}"


SAMPLES = {"ID": {"motions": "0", "uploads": "0123456789abcdef"}, "NAME": "index.html"}


def _sample(doc_path: str) -> str:
    """A concrete path for a documented one (its placeholders filled in)."""
    parts = doc_path.split("/")
    for i, part in enumerate(parts):
        if PLACEHOLDER.fullmatch(part):
            sample = SAMPLES.get(part, "x")
            parts[i] = sample.get(parts[i - 1], "0") if isinstance(sample, dict) else sample
    return "/".join(parts)


def test_a_real_server_answers_every_documented_route(tmp_path):
    """Each route is routed (no index here: the API says 409 or 400, never "no such endpoint")."""
    app = App(tmp_path / "shards", tmp_path, jobs=1)
    try:
        with running(app) as server:
            for method, doc_path in sorted(_documented()):
                status, _, payload = call(server, method, _sample(doc_path), body={} if method == "POST" else None)
                message = payload.get("error", "") if isinstance(payload, dict) else ""
                assert status != 405 and NOT_ROUTED not in message, (method, doc_path, status, message)
    finally:
        app.close()


def test_the_servers_route_table_names_every_route():
    """The route table of smofinder/web/server.py's docstring lists every dispatched route, and no other."""
    table = re.findall(r"^(GET|POST)\s+``([^`?]+)", web_server.__doc__, re.M)
    listed = {(method, re.sub(r"[A-Z][A-Z_]*", "X", path)) for method, path in table}
    routed = {(method, re.sub(r"\(\[\^/\]\+\)", "X", pattern)) for method, pattern in _routes()}
    assert listed == routed, f"not in the table: {sorted(routed - listed)}; not routed: {sorted(listed - routed)}"
