"""The web server on a network: no server path in any answer, CSV cells a
spreadsheet would run neutralised, the ``Host`` allow-list, cross-site
requests refused, the token, and ``/api/query-file`` confined to the library.

A real :class:`smofinder.web.Server` on 127.0.0.1 (port 0, in a thread) over
an index of the packaged demo library (with a file it cannot read, so that a
build reports a failure); requests carry forged headers as an attacker's
would.  All traffic stays on 127.0.0.1.
"""
from __future__ import annotations

import csv
import io
import json
import re
import shutil
import sys
import time
from pathlib import Path

import pytest

import smofinder
from smofinder.demo import unpack_demo_library
from smofinder.web import App, Server
from smofinder.web import server as web_server
from smofinder.web.downloads import csv_bytes
from tests.web_helpers import call, running

FORMULAS = ["=HYPERLINK(\"http://evil.example\",\"x\")", "+1+1", "-2+3", "@SUM(A1)", "\tx", "\rx"]
_OPENED: list[str] | None = None


def _audit(event: str, args) -> None:
    if event == "open" and _OPENED is not None and isinstance(args[0], (str, bytes, Path)):
        _OPENED.append(str(args[0]))


sys.addaudithook(_audit)  # records the files opened while a test sets _OPENED to a list


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    """``(root, lib, shards, trials)``: the demo library and its index, inside ``root``;
    the trials table gives every motion a description a spreadsheet would run (tab and CR
    cannot begin a TSV cell)."""
    root = tmp_path_factory.mktemp("websec")
    lib = unpack_demo_library(root)
    shards = root / "shards"
    assert not smofinder.build_index(lib, shards, jobs=1).failures
    names = [m["name"] for m in smofinder.open_index(shards).motions()]
    trials = root / "formulas" / "trials.tsv"
    trials.parent.mkdir()
    trials.write_text("trial\tdescription\n" + "".join(f"{n}\t{FORMULAS[i % 4]}\n"
                                                       for i, n in enumerate(names)))
    return root, lib, shards, trials


@pytest.fixture(scope="module")
def server(library):
    root, lib, shards, trials = library
    app = App(shards, lib, jobs=1, trials=trials)
    with running(app) as srv:
        yield srv
    app.close()


def _ids(server) -> dict[str, int]:
    return {m["name"]: m["id"] for m in call(server, "GET", "/api/motions?limit=100")[2]["motions"]}


# -- CSV ---------------------------------------------------------------------
def test_csv_cells_a_spreadsheet_would_run_begin_with_a_quote():
    rows = list(csv.reader(io.StringIO(csv_bytes(["a", "b"], [[f, 1] for f in FORMULAS] + [["ok", -3]]).decode(),
                                       newline="")))
    assert rows[0] == ["a", "b"]
    assert [r[0] for r in rows[1:-1]] == ["'" + f for f in FORMULAS]
    assert rows[-1] == ["ok", "-3"]  # a number is a number, and plain text stays as it is


def test_the_result_csv_neutralises_names_and_descriptions_and_has_no_path(server):
    ids = _ids(server)
    status, headers, body = call(server, "POST", "/api/query", {"motion_id": ids["49_06"], "start": 1, "end": 200,
                                                                "k": 6, "format": "csv"})
    assert status == 200 and headers["Content-Type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(body.decode("utf-8"), newline="")))
    assert rows and "path" not in rows[0] and all(r["file"].endswith((".amc", ".bvh")) for r in rows)
    assert all(r["description"].startswith("'") and r["description"][1] in "=+-@" for r in rows), rows
    assert not any(cell.startswith(tuple("=+-@\t\r")) for r in rows for cell in r.values())


# -- no server path anywhere -------------------------------------------------
def _wait_build(srv) -> dict:
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        status = call(srv, "GET", "/api/index")[2]
        if status["build"]["state"] != "running":
            return status
        time.sleep(0.1)
    raise AssertionError("the build did not finish")


def test_no_answer_of_any_route_names_a_server_folder(library, tmp_path):
    """Every route, its successes and its errors (a deleted file's 410, query-file's 403, a
    build that fails on a file): no answer names the library root, the index folder or the
    uploads folder, in its body or its headers."""
    _, demo, _, _ = library
    lib = tmp_path / "lib"
    shutil.copytree(demo, lib)
    shards = tmp_path / "shards"
    smofinder.build_index(lib, shards, jobs=1)
    (lib / "broken").mkdir()
    (lib / "broken" / "bad.bvh").write_text("HIERARCHY\nROOT x\n")
    shutil.copy(lib / "49" / "49_06.amc", lib / "broken" / "lost.amc")  # no ASF beside it
    app = App(shards, lib, jobs=1)
    secrets = [str(tmp_path), str(tmp_path.resolve()), str(app.uploads.folder), "/proc/"]
    answers, routed = [], set()
    try:
        with running(app) as srv:
            def ask(method, path, body=None):
                status, headers, payload = call(srv, method, path, body)
                answers.append((method, path, status, json.dumps(dict(headers)), payload if isinstance(payload, bytes)
                                else json.dumps(payload)))
                table = web_server.GET_ROUTES if method == "GET" else web_server.POST_ROUTES
                routed.update(p for p, _ in table if re.fullmatch(p, path.split("?")[0]))
                return status, payload

            ids = _ids(srv)
            mid = ids["49_06"]
            ask("GET", "/")
            ask("GET", "/static/app.js")
            ask("GET", "/api/index")
            ask("GET", "/api/folders")
            ask("GET", "/api/motions?q=cartwheel")
            ask("GET", f"/api/motions/{mid}")
            ask("GET", "/api/motions/99999")
            ask("GET", f"/api/motions/{mid}/positions?start=1&end=20")
            ask("GET", f"/api/motions/{mid}/positions?start=0")
            amc = (lib / "49" / "49_06.amc").read_text(encoding="latin-1")
            asf = (lib / "49" / "49.asf").read_text(encoding="latin-1")
            status, up = ask("POST", "/api/uploads", {"name": "mine.amc", "amc": amc, "asf": asf})
            assert status == 201
            ask("POST", "/api/uploads", {"name": "bad.bvh", "bvh": "HIERARCHY\nROOT x\n"})
            ask("POST", "/api/uploads", {"name": "bad.amc", "amc": "1\nroot 0 0\n", "asf": asf})
            ask("GET", f"/api/uploads/{up['id']}/positions?start=1&end=10")
            ask("GET", "/api/uploads/0123456789abcdef/positions")
            for fmt in ("bvh", "amc", "asf"):
                ask("GET", f"/api/export?motion_id={mid}&start=1&end=30&format={fmt}")
            ask("GET", f"/api/export?upload={up['id']}&format=bvh")
            status, answer = ask("POST", "/api/query", {"motion_id": mid, "start": 1, "end": 200, "k": 5})
            assert status == 200 and all("path" not in r and "/" in r["file"] for r in answer["results"])
            ask("POST", "/api/query", {"motion_id": mid, "start": 1, "end": 200, "format": "csv"})
            ask("POST", "/api/query", {"upload_id": up["id"], "start": 1, "end": 99999})
            ask("POST", "/api/align", {"motion_id": mid, "start": 1, "end": 100,
                                       "result": {"motion_id": ids["49_07"], "start": 1, "end": 100}})
            for body in ({"path": str(lib / "49" / "49_06.amc"), "start": 1, "end": 200},
                         {"path": "49/49_06.amc", "start": 1, "end": 99999},
                         {"path": str(lib / "49" / "nothing.amc"), "start": 1, "end": 20},
                         {"path": "/etc/passwd", "start": 1, "end": 20},
                         {"path": "49/49_06.amc", "asf": str(tmp_path / "x.asf"), "start": 1, "end": 20},
                         {"path": "broken/lost.amc", "start": 1, "end": 20}):
                ask("POST", "/api/query-file", body)
            ask("POST", "/api/index", {"folder": "../"})
            ask("POST", "/api/index", {"folder": "nothing"})
            assert ask("POST", "/api/index", {"folder": ".", "mode": "reindex"})[0] == 202
            built = _wait_build(srv)
            assert built["build"]["state"] == "done" and built["build"]["failures"], built
            assert sorted(f.split(":")[0] for f in built["build"]["failures"]) == ["broken/bad.bvh", "broken/lost.amc"], \
                built["build"]["failures"]
            answers.append(("GET", "/api/index", 200, "", json.dumps(built)))
            ids = _ids(srv)
            (lib / "49" / "49_07.amc").unlink()
            assert ask("GET", f"/api/motions/{ids['49_07']}/positions")[0] == 410
            assert ask("GET", f"/api/export?motion_id={ids['49_07']}&format=amc")[0] == 410
            ask("GET", "/api/nothing")
    finally:
        app.close()
    assert routed == {p for p, _ in web_server.GET_ROUTES + web_server.POST_ROUTES}, "a route was not called"
    for method, path, status, headers, body in answers:
        text = body.decode("utf-8", "replace") if isinstance(body, bytes) else body
        for secret in secrets:
            assert secret not in text and secret not in headers, (method, path, status, secret, text[:300])


def test_an_app_without_an_index_names_no_folder(tmp_path):
    app = App(tmp_path / "shards", tmp_path, jobs=1)
    try:
        with running(app) as srv:
            for path in ("/api/index", "/api/folders", "/api/motions", "/api/motions/1/positions"):
                status, _, payload = call(srv, "GET", path)
                assert str(tmp_path) not in json.dumps(payload), (path, payload)
    finally:
        app.close()


# -- Host, Origin, Sec-Fetch-Site --------------------------------------------
def test_the_host_allow_list_holds_whatever_the_bind_address(library, monkeypatch):
    _, lib, shards, _ = library
    app = App(shards, lib, jobs=1)
    try:
        with running(app, allow_hosts=("studio.lan", "192.168.7.7")) as srv:
            for host, status in (("studio.lan:8000", 200), ("192.168.7.7", 200), ("localhost", 200),
                                 ("[::1]:1", 200), ("rebind.evil.example", 403), ("studio.lan.evil.example", 403)):
                got, _, payload = call(srv, "GET", "/api/index", headers={"Host": host})
                assert got == status, (host, payload)
        with pytest.raises(ValueError, match="not a host name"):
            Server(app, "127.0.0.1", 0, allow_hosts=("evil.com/x",))
        # An address other than loopback (taken for one here: nothing listens beyond loopback)
        # answers the same names, and a token is made.
        monkeypatch.setattr(web_server, "_is_loopback", lambda host: False)
        wide = Server(app, "127.0.0.1", 0, allow_hosts=("studio.lan",))
        try:
            assert not wide.loopback and wide.token and len(wide.token) >= 20
            assert wide.allowed_hosts == {"localhost", "127.0.0.1", "::1", "studio.lan"}
            assert wide.page_url.endswith(f"/?token={wide.token}")
        finally:
            wide.server_close()
    finally:
        app.close()


CROSS_SITE = [{"Sec-Fetch-Site": "cross-site"}, {"Sec-Fetch-Site": "same-site"}, {"Origin": "http://evil.example"},
              {"Origin": "null"}, {"Origin": "http://127.0.0.1:1"}, {"Origin": "http://localhost@evil.example"}]


def _protected(ids: dict, upload: str, texts: dict) -> list[tuple[str, str, dict | None]]:
    mid = ids["49_06"]
    return [("POST", "/api/uploads", {"name": "x.amc", **texts}),
            ("POST", "/api/index", {"folder": "."}),
            ("POST", "/api/query-file", {"path": "49/49_06.amc", "start": 1, "end": 100}),
            ("POST", "/api/query", {"motion_id": mid, "start": 1, "end": 100}),
            ("POST", "/api/align", {"motion_id": mid, "start": 1, "end": 50, "result": {"motion_id": mid, "start": 1,
                                                                                       "end": 50}}),
            ("GET", f"/api/export?motion_id={mid}&format=bvh", None),
            ("GET", f"/api/motions/{mid}/positions", None),
            ("GET", f"/api/uploads/{upload}/positions", None),
            ("GET", "/api/index", None), ("GET", "/api/motions", None)]


@pytest.mark.parametrize("forged", CROSS_SITE, ids=lambda h: ": ".join(*h.items()))
def test_a_cross_site_request_is_refused_and_changes_nothing(server, library, forged):
    _, lib, _, _ = library
    texts = {"amc": (lib / "49/49_06.amc").read_text(encoding="latin-1"),
             "asf": (lib / "49/49.asf").read_text(encoding="latin-1")}
    status, _, up = call(server, "POST", "/api/uploads", {"name": "mine.amc", **texts})
    assert status == 201
    uploads = list(server.app.uploads._items)
    for method, path, body in _protected(_ids(server), up["id"], texts):
        status, _, payload = call(server, method, path, body, headers={"Host": "127.0.0.1", **forged})
        assert status == 403 and "cross-site request refused" in payload["error"], (method, path, payload)
        assert "\n" not in payload["error"] and set(payload) == {"error", "status"}
    assert list(server.app.uploads._items) == uploads and server.app.builder.status()["state"] == "idle"


def test_the_server_s_own_page_and_a_link_from_elsewhere_are_answered(server):
    host = "%s:%d" % server.server_address[:2]
    mid = _ids(server)["49_06"]
    own = {"Host": host, "Origin": f"http://{host}", "Sec-Fetch-Site": "same-origin"}
    assert call(server, "POST", "/api/query", {"motion_id": mid, "start": 1, "end": 100}, headers=own)[0] == 200
    assert call(server, "GET", f"/api/motions/{mid}/positions?end=20", headers={"Sec-Fetch-Site": "none"})[0] == 200
    assert call(server, "GET", "/", headers={"Sec-Fetch-Site": "cross-site"})[0] == 200  # a link to the page


# -- the token ----------------------------------------------------------------
def test_with_a_token_every_request_carries_it(library):
    _, lib, shards, _ = library
    app = App(shards, lib, jobs=1)
    token = "s3cret-token_1"
    try:
        with running(app, token=token) as srv:
            for method, path, body in (("GET", "/", None), ("GET", "/static/app.js", None), ("GET", "/api/index", None),
                                       ("POST", "/api/index", {"folder": "."}), ("GET", "/?token=wrong-token", None)):
                status, headers, payload = call(srv, method, path, body)
                assert status == 401 and "token" in payload["error"] and token not in payload["error"], (path, payload)
                assert headers.get("WWW-Authenticate") == "Bearer"
            assert app.builder.status()["state"] == "idle"
            for headers in ({"X-SMoFinder-Token": token}, {"Authorization": f"Bearer {token}"},
                            {"Cookie": f"other=1; smofinder_token_{srv.server_address[1]}={token}"}):
                assert call(srv, "GET", "/api/index", headers=headers)[0] == 200, headers
            status, headers, _ = call(srv, "GET", f"/?token={token}")
            assert status == 303 and headers["Location"] == "/"
            cookie = headers["Set-Cookie"]
            assert cookie.startswith(f"smofinder_token_{srv.server_address[1]}={token};") and "HttpOnly" in cookie and "SameSite=Strict" in cookie
            assert call(srv, "GET", "/", headers={"Cookie": cookie.split(";")[0]})[0] == 200
            for bad in ({"X-SMoFinder-Token": token[:-1]}, {"Cookie": f"smofinder_token_{srv.server_address[1]}={token}x"},
                        {"Cookie": f"smofinder_token_1={token}"},
                        {"Authorization": f"Basic {token}"}):
                assert call(srv, "GET", "/api/index", headers=bad)[0] == 401, bad
        with pytest.raises(ValueError, match="token"):
            Server(app, "127.0.0.1", 0, token="short")
    finally:
        app.close()


# -- /api/query-file ------------------------------------------------------------
def test_query_file_opens_nothing_outside_the_library_and_tells_nothing_of_it(server, library, tmp_path):
    global _OPENED
    _, lib, _, _ = library
    outside = tmp_path / "outside.asf"
    shutil.copy(lib / "49" / "49.asf", outside)
    (lib / "49" / "link.asf").symlink_to(outside)
    try:
        good = {"path": str(lib / "49" / "49_06.amc"), "start": 1, "end": 100, "k": 2}
        assert call(server, "POST", "/api/query-file", good)[0] == 200
        assert call(server, "POST", "/api/query-file", dict(good, path="49/49_06.amc"))[0] == 200  # relative to the root
        refusals = {}
        _OPENED = []
        for key, value in (("asf", str(outside)), ("asf", "/etc/passwd"), ("asf", str(tmp_path / "none.asf")),
                           ("asf", "49/link.asf"), ("asf", "../outside.asf"), ("asf", "49/none.asf"),
                           ("mapping", str(outside)), ("mapping", "/etc/hostname"), ("mapping", "/nothing.toml"),
                           ("path", str(outside)), ("path", "/etc/passwd"), ("path", "/nothing.amc")):
            status, _, payload = call(server, "POST", "/api/query-file", dict(good, **{key: value}))
            refusals.setdefault(key, set()).add((status, payload["error"]))
            assert value not in payload["error"] and str(lib) not in payload["error"]
        opened, _OPENED = _OPENED, None
        assert all(len(seen) == 1 and next(iter(seen))[0] == 403 for seen in refusals.values()), refusals
        assert not [p for p in opened if str(tmp_path) in p or p.startswith("/etc") or "link.asf" in p], opened
    finally:
        _OPENED = None
        (lib / "49" / "link.asf").unlink()


def test_serve_on_a_network_address_warns_and_prints_the_address_with_its_token(library, monkeypatch):
    """``smofinder serve --host 0.0.0.0``: a warning naming the Host names answered, and the
    address to open with the token; ``--allow-host`` and ``--token`` reach the server (its
    listening is faked here: nothing listens beyond loopback)."""
    from types import SimpleNamespace

    from click.testing import CliRunner

    import smofinder.web
    from smofinder.cli import main

    _, lib, shards, _ = library
    given = {}

    def fake_serve(app, host, port, max_body, ready, **options):
        given.update(options, host=host)
        app.close()
        ready(SimpleNamespace(loopback=False, allowed_hosts={"localhost", "0.0.0.0", "studio.lan"},
                              page_url=f"http://0.0.0.0:{port}/?token=made-at-start"))

    monkeypatch.setattr(smofinder.web, "serve", fake_serve)
    result = CliRunner().invoke(main, ["serve", "--shards", str(shards), "--library", str(lib), "--host", "0.0.0.0",
                                       "--allow-host", "studio.lan", "--allow-host", "10.0.0.2"])
    assert result.exit_code == 0, result.output
    assert given == {"host": "0.0.0.0", "allow_hosts": ("studio.lan", "10.0.0.2"), "token": None}
    assert "warning: listening on 0.0.0.0, not on loopback" in result.output and "studio.lan" in result.output
    assert "SMoFinder on http://0.0.0.0:8000/?token=made-at-start" in result.output
