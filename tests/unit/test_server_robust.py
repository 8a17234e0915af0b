"""The web server answers every request with a status, never a traceback.

A real :class:`smofinder.web.Server` on 127.0.0.1 (port 0, in a thread), over
an index of the packaged demo library built in a temporary folder; requests
go out as raw bytes (malformed headers and bodies included).  Each defect of
the issue has its regression test; the last test sends them all again with a
bounded flood and 30 slow clients, and checks that no answer is a 500, that
nothing logs a traceback, that the server still answers at once afterwards
and that its memory stays bounded.  All traffic stays on 127.0.0.1 and every
loop is bounded in count and time.
"""
from __future__ import annotations

import json
import logging
import resource
import socket
import struct
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

import smofinder
import smofinder.motions.load
from smofinder.demo import unpack_demo_library
from smofinder.web import App
from smofinder.web import uploads as web_uploads
from tests.web_helpers import running

TIMEOUT = 1.5  # the servers' read timeout here (the default is 20 s)
TINY_BVH = ("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n"
            " End Site\n {\n  OFFSET 0 1 0\n }\n}\nMOTION\nFrames: 2\nFrame Time: {ft}\n0 0 0\n1 1 1\n")


# -- fixtures and helpers ---------------------------------------------------
@pytest.fixture(scope="module")
def library(tmp_path_factory) -> tuple[Path, Path]:
    """The demo library and an index of it: ``(library, shards)``."""
    root = tmp_path_factory.mktemp("robust")
    lib = unpack_demo_library(root)
    shards = root / "shards"
    report = smofinder.build_index(lib, shards, jobs=1)
    assert not report.failures, report.failures
    return lib, shards


@pytest.fixture(scope="module")
def texts(library) -> dict[str, str]:
    lib, _ = library
    return {"amc": (lib / "49/49_06.amc").read_text(encoding="latin-1"),
            "asf": (lib / "49/49.asf").read_text(encoding="latin-1")}


@pytest.fixture(scope="module")
def app(library):
    """The app most tests share (one server, for speed)."""
    lib, shards = library
    app = App(shards, lib, jobs=1)
    yield app
    app.close()


@pytest.fixture()
def fresh_app(library):
    """An app of its own, for a test that changes its limits."""
    lib, shards = library
    app = App(shards, lib, jobs=1)
    yield app
    app.close()


@pytest.fixture(scope="module")
def server(app):
    """The shared server, with the default options."""
    with running(app) as srv:
        yield srv


@pytest.fixture(scope="module")
def timed_server(app):
    """A server whose read timeout is short (:data:`TIMEOUT`)."""
    with running(app, timeout=TIMEOUT) as srv:
        yield srv


class _Records(logging.Handler):
    def __init__(self):
        super().__init__(logging.DEBUG)
        self.lines: list[str] = []
        self.setFormatter(logging.Formatter("%(levelname)s %(message)s"))

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(self.format(record))  # with the traceback, if the record has one

    @property
    def text(self) -> str:
        return "\n".join(self.lines)


@pytest.fixture()
def weblog():
    """What the 'smofinder.web' logger says (INFO and up), tracebacks included."""
    logger = logging.getLogger("smofinder.web")
    handler, level = _Records(), logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    yield handler
    logger.removeHandler(handler)
    logger.setLevel(level)


def _no_traceback(weblog: _Records, capfd) -> None:
    err = capfd.readouterr().err
    assert "Traceback" not in weblog.text, weblog.text
    assert "Traceback" not in err, err


def _connect(server, timeout: float = 10.0) -> socket.socket:
    return socket.create_connection(server.server_address[:2], timeout=timeout)


def _read_answer(sock: socket.socket, limit: float = 10.0) -> bytes:
    out, deadline = b"", time.monotonic() + limit
    while time.monotonic() < deadline and len(out) < 50 << 20:
        try:
            chunk = sock.recv(1 << 16)
        except (ConnectionResetError, socket.timeout):
            break
        if not chunk:
            break
        out += chunk
    return out


def _parse(answer: bytes) -> tuple[int, dict[str, str], object]:
    head, _, body = answer.partition(b"\r\n\r\n")
    lines = head.decode("latin-1").split("\r\n")
    assert lines[0].startswith("HTTP/1."), answer[:200]
    headers = dict(line.split(": ", 1) for line in lines[1:] if ": " in line)
    if headers.get("Content-Type", "").startswith("application/json"):
        body = json.loads(body)
    return int(lines[0].split()[1]), headers, body


def exchange(server, data: bytes, timeout: float = 10.0) -> tuple[int, dict[str, str], object]:
    """``(status, headers, JSON or bytes)`` of one raw request."""
    with _connect(server, timeout) as sock:
        sock.sendall(data)
        try:
            sock.shutdown(socket.SHUT_WR)
        except OSError:
            pass
        return _parse(_read_answer(sock, timeout))


def get(path: str, host: str = "127.0.0.1") -> bytes:
    return f"GET {path} HTTP/1.1\r\nHost: {host}\r\n\r\n".encode()


def post(path: str, body: bytes, length: bytes | None = None, host: bytes = b"127.0.0.1") -> bytes:
    length = str(len(body)).encode() if length is None else length
    return (b"POST " + path.encode() + b" HTTP/1.1\r\nHost: " + host + b"\r\nContent-Type: application/json\r\n"
            b"Content-Length: " + length + b"\r\n\r\n" + body)


def post_json(path: str, payload) -> bytes:
    return post(path, json.dumps(payload).encode())


def assert_one_line_error(status: int, payload, lo: int = 400, hi: int = 499) -> str:
    assert lo <= status <= hi, (status, payload)
    assert isinstance(payload, dict) and set(payload) == {"error", "status"} and payload["status"] == status, payload
    message = payload["error"]
    assert message and "\n" not in message and "\r" not in message and "Traceback" not in message, message
    return message


def rss() -> int:
    """The process's resident memory now (bytes)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def _reset(sock: socket.socket) -> None:
    """Close with a reset (RST), as a client that leaves early."""
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    sock.close()


# The bad requests of the issue: each a 4xx with a one-line JSON error.
BAD_REQUESTS = {
    "nul folder": post_json("/api/index", {"folder": "\u0000"}),
    "200,000 [": post("/api/index", b"[" * 200_000),
    "nested objects": post("/api/query", b'{"a":' * 50_000 + b"1" + b"}" * 50_000),
    "Content-Length: \u00b2": post("/api/index", b"{}", length="\u00b2".encode("latin-1")),
    "Content-Length: \u0662 (UTF-8)": post("/api/index", b"{}", length="\u0662".encode()),
    "Content-Lengths that disagree": post("/api/index", b"{}", length=b"2\r\nContent-Length: 3"),
    "lone surrogate in an upload": post_json("/api/uploads", {"bvh": "\ud800"}),
    "lone surrogate in an ASF": post_json("/api/uploads", {"amc": "1\n", "asf": "x\udfff"}),
    "Frame Time: 1e-320": post_json("/api/uploads", {"bvh": TINY_BVH.replace("{ft}", "1e-320")}),
    "Frame Time: 1e300": post_json("/api/uploads", {"bvh": TINY_BVH.replace("{ft}", "1e300")}),
    "Host with @": get("/api/index", "localhost:8000@evil.com"),
    "two Hosts": get("/api/index", "127.0.0.1\r\nHost: evil.com"),
    "Unicode digit id": get("/api/motions/%D9%A1"),
    "Unicode digit limit": get("/api/motions?limit=%D9%A1"),
    "Unicode digit start": get("/api/motions/1/positions?start=%D9%A1"),
    "absolute target": get("http://evil.com/api/index"),
    "HTTP/0.9": b"GET /api/index\r\n",
    "bad version": b"GET /api/index HTTP/\xb9.\xb9\r\nHost: 127.0.0.1\r\n\r\n",
    "header too long": b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\nX: " + b"a" * 70_000 + b"\r\n\r\n",
    "body shorter than its length": post("/api/query", b"{}", length=b"10"),
    "deep value": post("/api/query", b'{"k": ' + b"[" * 900 + b"]" * 900 + b"}"),
    "surrogate folder": post_json("/api/index", {"folder": "\ud800"}),
}


# -- 11. 500s with tracebacks -----------------------------------------------
@pytest.mark.parametrize("name", list(BAD_REQUESTS))
def test_bad_request_is_a_4xx_with_a_one_line_json_error(server, weblog, capfd, name):
    status, headers, payload = exchange(server, BAD_REQUESTS[name])
    message = assert_one_line_error(status, payload)
    assert "smofinder-uploads" not in message and str(server.app.uploads.folder) not in message
    _no_traceback(weblog, capfd)


def test_nul_in_a_folder_is_a_400(server):
    status, _, payload = exchange(server, post_json("/api/index", {"folder": "\u0000"}))
    assert status == 400 and "NUL" in assert_one_line_error(status, payload)
    assert server.app.builder.status()["state"] == "idle"


@pytest.mark.parametrize("body", [b"[" * 200_000, b'{"a":' * 100_000 + b"1" + b"}" * 100_000, b"[" * 5000 + b"]" * 5000])
def test_deeply_nested_json_is_a_400(server, body):
    status, _, payload = exchange(server, post("/api/index", body))
    assert status == 400 and "nested too deeply" in assert_one_line_error(status, payload)


@pytest.mark.parametrize("length", ["\u00b2".encode("latin-1"), "\u0661".encode(), b"1e2", b"-1", b"0x10", b" 2 2"])
def test_content_length_is_ascii_digits(server, length):
    status, _, payload = exchange(server, post("/api/index", b"{}", length=length))
    assert status == 400 and "Content-Length" in assert_one_line_error(status, payload)


def test_an_upload_with_a_lone_surrogate_is_a_400(server, texts):
    for body, field in (({"bvh": "ok\ud800"}, "'bvh'"), ({"amc": texts["amc"] + "\udc80", "asf": texts["asf"]}, "'amc'"),
                        ({"amc": texts["amc"], "asf": "\ud800" + texts["asf"]}, "'asf'")):
        status, _, payload = exchange(server, post_json("/api/uploads", body))
        message = assert_one_line_error(status, payload)
        assert status == 400 and field in message and "surrogate" in message


def test_an_upload_whose_frame_time_overflows_is_a_400(server):
    status, _, payload = exchange(server, post_json("/api/uploads", {"bvh": TINY_BVH.replace("{ft}", "1e-320")}))
    assert status == 400 and assert_one_line_error(status, payload).startswith("upload refused")


@pytest.mark.parametrize("frame_time", ["1e300", "10", "1e-7"])
def test_an_upload_at_a_frame_rate_no_query_can_sample_is_a_400(server, frame_time):
    """A 1e-300 Hz clip used to upload, then its query asked for an array of more than 2**63 rows (a 500)."""
    status, _, payload = exchange(server, post_json("/api/uploads", {"bvh": TINY_BVH.replace("{ft}", frame_time)}))
    assert status == 400 and "rate" in assert_one_line_error(status, payload)


def test_any_reader_error_is_a_400_without_server_paths(server, weblog, capfd, monkeypatch):
    """A reader's defect (another engineer's, as OverflowError on 'Frame Time: 1e-320' was) is still a
    400 naming no path of the server, logged in one line."""
    def broken_reader(path, **options):
        raise OverflowError(f"cannot convert float infinity to integer (reading {path})")

    monkeypatch.setattr(smofinder.motions.load, "read_bvh", broken_reader)
    monkeypatch.setattr(web_uploads, "read_bvh", broken_reader)
    status, _, payload = exchange(server, post_json("/api/uploads", {"name": "mine.bvh", "bvh": "HIERARCHY\n"}))
    message = assert_one_line_error(status, payload)
    assert status == 400 and message.startswith("upload refused: mine") and "OverflowError" in message
    assert str(server.app.uploads.folder) not in message and "clip.bvh" not in message and "/" not in message
    assert any("unexpected reader error" in line for line in weblog.lines)
    _no_traceback(weblog, capfd)
    assert not any(server.app.uploads.folder.iterdir())  # nothing of the refused upload is left


def test_an_internal_error_names_no_detail(server, weblog, monkeypatch):
    """A bug is a 500 with one line (its type), the details (paths among them) only in the log."""
    def broken(*args, **kwargs):
        raise FileNotFoundError(2, "No such file", "/secret/server/path.h5")

    monkeypatch.setattr(server.app, "index_status", broken)
    status, _, payload = exchange(server, get("/api/index"))
    message = assert_one_line_error(status, payload, 500, 500)
    assert "/secret" not in message and "FileNotFoundError" in message
    assert "Traceback" in weblog.text  # a bug keeps its traceback, in the log


# -- 12. clients that leave early or stall ----------------------------------
def test_a_client_that_leaves_early_logs_one_line(server, weblog, capfd):
    # Gone while sending its request line; gone before a large answer; gone before an error answer.
    sock = _connect(server)
    sock.sendall(b"GET /api/mot")
    time.sleep(0.2)
    _reset(sock)
    for request in (get("/api/motions/3/positions?step=1"), get("/api/nothing"), get("/api/motions/1"),
                    post_json("/api/query", {"motion_id": 1, "start": 1, "end": 100})):
        sock = _connect(server)
        sock.sendall(request)
        _reset(sock)
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and not any("connection dropped" in line for line in weblog.lines):
        time.sleep(0.05)
    time.sleep(0.3)
    dropped = [line for line in weblog.lines if "connection dropped" in line]
    assert dropped and all("\n" not in line for line in dropped), weblog.text
    _no_traceback(weblog, capfd)
    assert exchange(server, get("/api/index"))[0] == 200


def test_a_body_shorter_than_its_length_times_out(timed_server):
    t0 = time.monotonic()
    with _connect(timed_server) as sock:
        sock.sendall(post("/api/query", b'{"motion_id": 1, "start": 1, "end": 100}', length=b"80")[:-20])
        status, headers, payload = _parse(_read_answer(sock, 10))
    assert status == 408 and "did not arrive" in assert_one_line_error(status, payload)
    assert TIMEOUT * 0.9 <= time.monotonic() - t0 < TIMEOUT + 3


def test_a_stalled_request_line_or_header_is_dropped(timed_server):
    for start in (b"GET /api/ind", b"GET /api/index HTTP/1.1\r\nHost: 127.0.0.1\r\nAccept: "):
        t0 = time.monotonic()
        with _connect(timed_server) as sock:
            sock.sendall(start)
            assert _read_answer(sock, 10) == b""  # closed without an answer
        assert time.monotonic() - t0 < TIMEOUT + 3


def test_a_trickled_request_is_dropped_at_its_deadline(timed_server):
    """A byte every 0.3 s never lets a read time out, but the headers have ``timeout`` seconds in all."""
    t0 = time.monotonic()
    with _connect(timed_server, 0.3) as sock:
        closed = False
        for _ in range(int(4 * TIMEOUT / 0.3) + 10):
            try:
                sock.sendall(b"X")
                closed = sock.recv(100) == b""
            except socket.timeout:
                continue
            except OSError:
                closed = True
            if closed:
                break
    assert closed and time.monotonic() - t0 < TIMEOUT + 3


def test_a_connection_beyond_the_cap_drops_the_one_that_waited_longest(fresh_app):
    """Four stalled connections fill a cap of 4: a fifth is answered at once, the stalled one
    that sent nothing for the longest is closed."""
    with running(fresh_app, timeout=5.0, max_connections=4) as server:
        stalled = [_connect(server) for _ in range(4)]
        try:
            for sock in stalled:
                sock.sendall(b"GET /api/index HTTP/1.1\r\n")
                time.sleep(0.1)
            time.sleep(0.3)
            t0 = time.monotonic()
            assert exchange(server, get("/api/index"))[0] == 200 and time.monotonic() - t0 < 1.5
            stalled[0].settimeout(2)
            assert stalled[0].recv(100) == b""  # the oldest was dropped
        finally:
            for sock in stalled:
                sock.close()


def test_connections_beyond_the_cap_all_being_answered_get_a_quick_503(fresh_app, monkeypatch):
    release = threading.Event()
    status_of = fresh_app.index_status
    monkeypatch.setattr(fresh_app, "index_status", lambda: (release.wait(10), status_of())[1])
    with running(fresh_app, timeout=5.0, max_connections=4) as server:
        with ThreadPoolExecutor(4) as pool:
            busy = [pool.submit(exchange, server, get("/api/index")) for _ in range(4)]
            time.sleep(0.5)
            t0 = time.monotonic()
            status, headers, payload = exchange(server, get("/api/index"))
            assert status == 503 and headers.get("Retry-After") == "1" and "busy" in assert_one_line_error(status, payload, 503, 503)
            assert time.monotonic() - t0 < 1.5
            release.set()
            assert [f.result()[0] for f in busy] == [200] * 4
        assert exchange(server, get("/api/index"))[0] == 200


def test_bodies_being_read_are_bounded(fresh_app):
    """The bytes of the bodies read at once are bounded: a second large one waits its turn (503)."""
    with running(fresh_app, timeout=5.0, max_body=1 << 20, max_reading=(1 << 20) + (1 << 19)) as server:
        with _connect(server) as slow:
            slow.sendall(post("/api/uploads", b"", length=str(1 << 20).encode()) + b'{"bvh": "' + b" " * 1000)
            time.sleep(0.3)
            big = post("/api/uploads", json.dumps({"bvh": " " * ((1 << 20) - 20)}).encode())
            status, _, payload = exchange(server, big)
            assert status == 503 and "busy" in assert_one_line_error(status, payload, 503, 503)
            assert exchange(server, post_json("/api/query", {"k": 0}))[0] == 400  # small ones still fit
        deadline, status = time.monotonic() + 5, 503
        while time.monotonic() < deadline and status == 503:
            status = exchange(server, big)[0]
        assert status == 400  # read now (and refused: it is no BVH file)


# -- 13. Host, ids, memory --------------------------------------------------
@pytest.mark.parametrize("host, status", [
    ("localhost:8000@evil.com", 400), ("localhost@evil.com", 400), ("evil.com#localhost", 400),
    ("localhost:80:80", 400), ("localhost:99999", 400), ("localhost:", 400), ("localhost:\u0668\u0660", 400),
    ("[::1", 400), ("[::1]x", 400), ("[evil.com]", 400), ("localhost evil.com", 400), ("", 400),
    ("evil.com", 403), ("localhost.evil.com", 403), ("evil.com:8000", 403), ("127.0.0.2", 403), ("[::2]:80", 403),
    ("localhost", 200), ("LocalHost:8000", 200), ("127.0.0.1:1", 200), ("[::1]", 200), ("[::1]:8000", 200),
    ("[0:0:0:0:0:0:0:1]:80", 200),
])
def test_the_host_header_is_parsed_exactly(server, host, status):
    got, _, payload = exchange(server, get("/api/index", host))
    assert got == status, (host, payload)
    if status != 200:
        assert_one_line_error(got, payload)


@pytest.mark.parametrize("path", [
    "/api/motions/%D9%A1", "/api/motions/%EF%BC%91", "/api/motions/%C2%B2", "/api/motions/%D9%A1/positions",
    "/api/motions?limit=%D9%A1", "/api/motions?offset=%D9%A1", "/api/motions/1/positions?start=%D9%A1",
    "/api/motions/1/positions?step=%D9%A2", "/api/motions/1/positions?end=%F0%9D%9F%99",
    "/api/uploads/0123456789abcdef%0A/positions", "/api/motions/1%0A",
])
def test_ids_and_numbers_in_urls_are_ascii_digits(server, path):
    status, _, payload = exchange(server, get(path))
    assert status == 400, (path, payload)
    assert_one_line_error(status, payload)
    assert exchange(server, get("/api/motions/1"))[0] == 200


def test_uploads_hold_bounded_memory(fresh_app, texts):
    """At most N uploads and at most M bytes of their motions and joint positions; the
    positions of only the few last used are kept."""
    fresh_app.uploads.max_bytes = 1 << 20  # 49_06 has 481 frames: 0.24 MB of values, 0.36 MB of positions
    with running(fresh_app) as server:
        ids = []
        for i in range(8):
            status, _, up = exchange(server, post_json("/api/uploads", {"name": f"c{i}.amc", **texts}))
            assert status == 201, up
            ids.append(up["id"])
            status, _, pos = exchange(server, get(f"/api/uploads/{up['id']}/positions"))
            assert status == 200 and pos["n_frames"] == 481
            kept = list(fresh_app.uploads._items.values())
            assert sum(s.nbytes() for s in kept) <= fresh_app.uploads.max_bytes
            assert sum("points" in s.__dict__ for s in kept) <= web_uploads.KEEP_POSITIONS
        assert 1 < len(fresh_app.uploads._items) < 8 and list(fresh_app.uploads._items)[-1] == ids[-1]
        status, _, payload = exchange(server, get(f"/api/uploads/{ids[0]}/positions"))
        assert status == 404 and "at most 1 MB" in assert_one_line_error(status, payload)
        # A clip whose motion alone would take more than half the budget is refused.
        fresh_app.uploads.max_bytes = 300 << 10
        status, _, payload = exchange(server, post_json("/api/uploads", {"name": "big.amc", **texts}))
        assert status == 413 and "at most 0.146 MB" in assert_one_line_error(status, payload)
        # Every kept upload still plays (its positions computed again).
        status, _, pos = exchange(server, get(f"/api/uploads/{ids[-1]}/positions?start=1&end=10&step=1"))
        assert status == 200 and pos["frames"] == list(range(1, 11))


def test_uploads_beyond_the_count_are_dropped(fresh_app, texts):
    fresh_app.uploads.max_count = 3
    with running(fresh_app) as server:
        ids = [exchange(server, post_json("/api/uploads", {"name": f"c{i}.amc", **texts}))[2]["id"]
               for i in range(5)]
        assert list(fresh_app.uploads._items) == ids[-3:]
        assert not any(fresh_app.uploads.folder.iterdir())  # the files are read, not kept


# -- the flood ---------------------------------------------------------------
def test_a_flood_with_slow_clients_gets_no_500_nor_a_traceback(app, texts, weblog, capfd):
    normal = [get("/api/index"), get("/api/motions?q=walk"), get("/api/motions/2"),
              get("/api/motions/4/positions?start=1&end=60"),
              post_json("/api/uploads", {"name": "flood.amc", **texts}),
              post_json("/api/query", {"motion_id": 7, "start": 1, "end": 40, "k": 2})]
    requests = [(name, data) for name, data in BAD_REQUESTS.items()] + [("normal", data) for data in normal]
    flood = [requests[i % len(requests)] for i in range(200)]

    with running(app, timeout=2.0) as server:
        for data in normal:  # warm up the caches and the index before measuring
            assert exchange(server, data)[0] in (200, 201)
        before = rss()
        t0 = time.monotonic()

        # 30 clients send half a body and stall (held until the server drops them).
        slow = []
        for _ in range(30):
            try:
                sock = _connect(server, 10)
                sock.sendall(post("/api/query", b"", length=b"2000") + b'{"motion_id": 1, ' + b" " * 980)
                slow.append(sock)
            except OSError:
                pass
        slow_answers: list[int] = []

        def wait_slow(sock: socket.socket) -> None:
            with sock:
                answer = _read_answer(sock, 15)
            slow_answers.append(_parse(answer)[0] if answer else 0)

        waiters = [threading.Thread(target=wait_slow, args=(s,), daemon=True) for s in slow]
        for w in waiters:
            w.start()

        def send(item: tuple[str, bytes]) -> tuple[str, int]:
            name, data = item
            for _ in range(60):  # a 503 (busy) is retried, at most 60 times
                try:
                    status = exchange(server, data, timeout=15)[0]
                except (OSError, AssertionError):  # refused while busy: a reset, no answer
                    status = 0
                if status not in (0, 503):
                    return name, status
                time.sleep(0.1)
            return name, status

        with ThreadPoolExecutor(20) as pool:
            results = list(pool.map(send, flood))
        for w in waiters:
            w.join(15)

        statuses = [status for _, status in results]
        assert 500 not in statuses and 500 not in slow_answers
        for name, status in results:
            assert (200 <= status < 300) if name == "normal" else (400 <= status < 500), (name, status)
        assert all(status in (0, 408, 503) for status in slow_answers), slow_answers
        assert len(slow_answers) == len(slow)

        t1 = time.monotonic()
        status, _, payload = exchange(server, get("/api/index"), timeout=5)
        assert status == 200 and payload["stats"]["motions"] == 12 and time.monotonic() - t1 < 2
        assert len(app.uploads._items) <= web_uploads.MAX_UPLOADS
        assert rss() - before < 200 << 20, (before >> 20, rss() >> 20)
        assert time.monotonic() - t0 < 60
    _no_traceback(weblog, capfd)
    assert not [line for line in weblog.lines if line.startswith("ERROR")], weblog.text
