"""Slow and many clients cannot starve the web server, and answers are bounded.

A real :class:`smofinder.web.Server` on 127.0.0.1 over an index of the demo
library: slowloris clients (headers a byte at a time, reconnecting when
dropped) and slow bodies (a byte at a time, some declaring 1 GB) while normal
queries must all be answered; a slow body is cut off after the grace, a
refused one is not read for long; positions answers stay within their budget
and are streamed; an upload's motion is bounded by its frames × joints.  All
traffic stays on 127.0.0.1; every loop is bounded in count and time.
"""
from __future__ import annotations

import json
import socket
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import smofinder
from smofinder.demo import unpack_demo_library
from smofinder.web import App
from smofinder.web import api as web_api, uploads as web_uploads
from smofinder.web.server import DRAIN_SECONDS, Handler
from tests.unit.test_server_robust import _connect, _parse, _read_answer, exchange, get, post, post_json, weblog  # noqa: F401
from tests.web_helpers import call, running

GRACE = 2.0  # the servers' timeout here (the default is 10 s)


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    root = tmp_path_factory.mktemp("slow")
    lib = unpack_demo_library(root)
    smofinder.build_index(lib, root / "shards", jobs=1)
    app = App(root / "shards", lib, jobs=1)
    yield app
    app.close()


@pytest.fixture(scope="module")
def texts(app) -> dict[str, str]:
    return {"amc": (app.root / "49/49_06.amc").read_text(encoding="latin-1"),
            "asf": (app.root / "49/49.asf").read_text(encoding="latin-1")}


class Slow:
    """Connections that send their request a byte at a time (``head``, then ``trickle``
    forever), opened again when the server drops them (at most ``reopen`` times)."""

    def __init__(self, server, head: bytes, trickle: bytes, count: int, reopen: int = 0):
        self.server, self.head, self.trickle, self.reopen = server, head, trickle, reopen
        self.socks = [self._open() for _ in range(count)]
        self.dropped = 0
        self.answers: list[bytes] = []

    def _open(self) -> socket.socket | None:
        try:
            sock = _connect(self.server, 5)
            sock.sendall(self.head)
            sock.setblocking(False)
            return sock
        except OSError:
            return None

    def tick(self) -> None:
        """One byte more on every connection; a closed one counted (and opened again while allowed)."""
        for i, sock in enumerate(self.socks):
            if sock is None:
                continue
            try:
                answer = sock.recv(1 << 16)
                closed = True
                if answer:
                    self.answers.append(answer)
            except BlockingIOError:
                closed = False
            except OSError:
                closed = True
            if not closed:
                try:
                    sock.send(self.trickle)
                except BlockingIOError:
                    pass
                except OSError:
                    closed = True
            if closed:
                sock.close()
                self.dropped += 1
                self.socks[i] = self._open() if self.reopen > 0 else None
                self.reopen -= 1

    def close(self) -> None:
        for sock in self.socks:
            if sock is not None:
                sock.close()


@pytest.mark.slow  # make test (not test-fast): seconds of work
def test_normal_queries_are_all_answered_beside_200_slowloris_and_32_slow_bodies(app):
    """(issue 33) 200 slowloris clients used to leave 3 of 118 normal queries answered, 32 slow
    bodies 0 of 297."""
    normal = [get("/api/index"), get("/api/motions?q=walk"), get("/api/motions/2"),
              get("/api/motions/4/positions?start=1&end=60"),
              post_json("/api/query", {"motion_id": 7, "start": 1, "end": 40, "k": 2})]
    with running(app, timeout=GRACE) as server:
        for data in normal:  # caches and the index warm before the attack
            assert exchange(server, data)[0] == 200
        t0 = time.monotonic()
        loris = Slow(server, b"GET /api/index HTTP/1.1\r\nHost: 127.0.0.1\r\n", b"X", 200, reopen=2000)
        bodies = Slow(server, post("/api/query", b"", length=b"1000000") + b"{", b" ", 16)
        huge = Slow(server, post("/api/uploads", b"", length=str(1 << 30).encode()) + b"{", b" ", 16)
        attackers = (loris, bodies, huge)
        statuses: list[int] = []

        def one(i: int) -> int:
            return exchange(server, normal[i % len(normal)], timeout=20)[0]

        with ThreadPoolExecutor(8) as pool:
            pending = [pool.submit(one, i) for i in range(100)]
            while not all(f.done() for f in pending) and time.monotonic() - t0 < 90:
                for a in attackers:
                    a.tick()
                time.sleep(0.2)
            statuses = [f.result(timeout=30) for f in pending]
        took = time.monotonic() - t0
        # Keep trickling until every slow body has been cut off (bounded in time).
        while (bodies.dropped < 16 or huge.dropped < 16) and time.monotonic() - t0 < took + GRACE + 10:
            bodies.tick()
            huge.tick()
            time.sleep(0.2)
        for a in attackers:
            a.close()
        assert statuses == [200] * 100, statuses
        assert took < 60, took
        assert loris.dropped > 100  # the slow ones made room for the others
        assert bodies.dropped == 16 and huge.dropped == 16
        codes = [_parse(a)[0] for a in bodies.answers + huge.answers]
        assert set(codes) <= {408, 413} and codes.count(413) == 16, codes
        assert exchange(server, get("/api/index"), timeout=5)[0] == 200


def test_a_slow_body_is_cut_off_after_the_grace(app):
    with running(app, timeout=GRACE) as server:
        t0 = time.monotonic()
        with _connect(server) as sock:
            sock.sendall(post("/api/query", b"", length=b"4000000") + b"{")
            sock.settimeout(0.25)
            answer = b""
            for _ in range(int((GRACE + 5) / 0.25)):  # a byte every 0.25 s
                try:
                    sock.send(b" ")
                    answer = sock.recv(1 << 16)
                    break
                except socket.timeout:
                    continue
                except OSError:
                    break
            answer += _read_answer(sock, 2)
        status, _, payload = _parse(answer)
        assert status == 408 and "did not arrive in time" in payload["error"]
        assert GRACE <= time.monotonic() - t0 < GRACE + 2


def test_a_refused_body_is_not_read_for_long(app):
    """A 1 GB body used to be drained for 20 s + a second per MB."""
    with running(app, timeout=GRACE) as server, _connect(server) as sock:
        t0 = time.monotonic()
        sock.sendall(post("/api/uploads", b"", length=str(1 << 30).encode()) + b"{" + b" " * 1000)
        status, _, payload = _parse(_read_answer(sock, 10))
        assert status == 413 and "limit" in payload["error"]
        assert time.monotonic() - t0 < DRAIN_SECONDS + 1.5


def test_positions_answers_stay_within_their_budget_and_are_streamed(app, monkeypatch):
    monkeypatch.setattr(web_api, "POSITIONS_BUDGET", 3100)  # 100 frames of 31 joints
    with running(app) as server:
        mid = next(m["id"] for m in app.index.motions() if m["name"] == "49_06")  # 481 frames, 31 joints, 120 fps
        status, headers, pos = call(server, "GET", f"/api/motions/{mid}/positions")
        assert status == 200 and "Content-Length" not in headers and headers["Connection"] == "close"
        assert pos["step"] == 5 and len(pos["frames"]) * len(pos["joints"]) <= 3100  # 4 (30 fps) grew to 5
        assert len(pos["positions"]) == len(pos["frames"]) * len(pos["joints"]) * 3
        expect = app.indexed_source(mid).points[::5]
        assert np.allclose(np.reshape(pos["positions"], expect.shape), expect, atol=6e-4)
        status, _, payload = call(server, "GET", f"/api/motions/{mid}/positions?step=1")
        assert status == 413 and "step of at least 5" in payload["error"]
        status, _, pos = call(server, "GET", f"/api/motions/{mid}/positions?start=1&end=100&step=1")
        assert status == 200 and pos["frames"] == list(range(1, 101))
        # gzipped as it is made, and the same numbers
        import gzip
        import http.client

        conn = http.client.HTTPConnection(*server.server_address[:2], timeout=30)
        conn.request("GET", f"/api/motions/{mid}/positions", headers={"Accept-Encoding": "gzip"})
        r = conn.getresponse()
        zipped = json.loads(gzip.decompress(r.read()))
        conn.close()
        assert r.getheader("Content-Encoding") == "gzip" and zipped == call(server, "GET", f"/api/motions/{mid}/positions")[2]
        with _connect(server) as sock:
            sock.sendall(f"HEAD /api/motions/{mid}/positions HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n".encode())
            head, _, body = _read_answer(sock).partition(b"\r\n\r\n")
        assert head.startswith(b"HTTP/1.0 200") and body == b""


def test_an_upload_is_bounded_by_its_frames_times_joints(app, texts, monkeypatch):
    monkeypatch.setattr(web_uploads, "MAX_UPLOAD_WORK", 10_000)  # 49_06: 481 frames of 31 points
    with running(app) as server:
        before = len(app.uploads._items)
        status, _, payload = call(server, "POST", "/api/uploads", {"name": "big.amc", **texts})
        assert status == 413 and "481 frames of 31 joints" in payload["error"] and "10,000" in payload["error"]
        assert len(app.uploads._items) == before and not any(app.uploads.folder.iterdir())


def test_a_long_motion_s_positions_are_computed_for_the_frames_sent_only(app, monkeypatch):
    """Above :data:`KEEP_POINTS` a motion's joint positions are not computed whole: the
    frames sent are, a block at a time, and they are the same numbers."""
    mid = next(m["id"] for m in app.index.motions() if m["name"] == "49_06")
    source = app.indexed_source(mid)
    whole = source.points
    with running(app) as server:
        kept = call(server, "GET", f"/api/motions/{mid}/positions?start=7&end=400&step=3")[2]
        monkeypatch.setattr(web_api, "KEEP_POINTS", 1000)
        monkeypatch.setattr(web_uploads, "POINTS_BLOCK", 31 * 3 * 10)  # ten frames sent per block
        source.drop_points()
        blocks = call(server, "GET", f"/api/motions/{mid}/positions?start=7&end=400&step=3")[2]
        assert "points" not in source.__dict__  # nothing computed whole, nothing kept
    assert blocks["frames"] == kept["frames"] == list(range(7, 401, 3))
    assert np.allclose(blocks["positions"], kept["positions"], atol=1e-9)
    assert np.allclose(np.reshape(blocks["positions"], (-1, 31, 3)), np.round(whole[6:400:3], 3), atol=1e-9)
    assert blocks["ground"] >= kept["ground"]  # the floor of the frames sent


def test_an_answer_read_slowly_is_cut_off_at_its_deadline(app, weblog, monkeypatch):
    """The whole answer must go out within the timeout plus a second per MB (it was: each
    piece of it, so that a reader that takes a piece just in time held the connection for
    as many timeouts as the answer has pieces).  The sockets' buffers are made small, as
    on a network where an answer is much larger than they are."""
    setup = Handler.setup

    def small_buffers(handler):
        setup(handler)
        handler.connection.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 8192)

    monkeypatch.setattr(Handler, "setup", small_buffers)
    with running(app, timeout=1.0) as server:
        sock = socket.socket()
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 16)
        sock.connect(server.server_address[:2])
        t0 = time.monotonic()
        sock.sendall(get("/api/motions/3/positions?step=1"))  # 1854 frames of 31 joints: about 1.2 MB
        got, ended = 0, False
        with sock:
            sock.settimeout(5)
            while time.monotonic() - t0 < 30:  # at most 32 kB every 0.1 s: each piece in time, not all
                try:
                    chunk = sock.recv(1 << 15)
                except OSError:
                    chunk = b""
                if not chunk:
                    ended = True
                    break
                got += len(chunk)
                time.sleep(0.1)
        assert ended and got < 1_000_000, got  # cut off, not all of it
        assert time.monotonic() - t0 < 1.0 + 1.2 + 3
    assert any("connection dropped (TimeoutError" in line for line in weblog.lines), weblog.lines


def test_a_streamed_answer_is_never_held_whole(app):
    """The 1.2 MB positions answer of 02_05 (172,000 numbers) is made a block at a time: the
    server's allocations while answering (about 4 MB, most of them the frames' array and
    the camera's sums) stay far below those of the whole answer's list of numbers and its
    text (12.6 MB when it was made at once)."""
    import tracemalloc

    with running(app) as server:
        path = "/api/motions/3/positions?step=1"
        whole = call(server, "GET", path)[2]  # the motion read and its positions kept
        assert len(whole["positions"]) == 1854 * 31 * 3
        tracemalloc.start()
        try:
            with _connect(server) as sock:
                sock.sendall(get(path))
                chunks = []
                while chunk := sock.recv(1 << 16):
                    chunks.append(chunk)
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
    status, _, body = _parse(b"".join(chunks))
    assert status == 200 and body == whole
    assert peak < 6 << 20, peak  # the client's 1.2 MB of chunks included
