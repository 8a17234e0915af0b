"""The web app's HTTP server: the page, its static files and the JSON API.

The standard library's :class:`~http.server.ThreadingHTTPServer` (one thread
per connection, no dependency); :class:`~smofinder.web.api.App` does the work.
Routes (docs/web-api.md documents each):

==========  ==================================  ===================================================================
GET         ``/``                               the page
GET         ``/static/NAME``                    the page's files (only those the package ships)
GET         ``/api/index``                      index figures and build progress
GET         ``/api/folders``                    library folders a build can index
GET         ``/api/motions?q=&limit=&offset=``  indexed motions, filtered by name or description
GET         ``/api/motions/ID``                 one indexed motion
GET         ``/api/motions/ID/positions``       its joint positions (``start``, ``end``, ``step``)
GET         ``/api/uploads/ID/positions``       the same for an uploaded clip
GET         ``/api/export``                     a passage as a BVH, AMC or ASF file (an attachment)
POST        ``/api/uploads``                    upload an AMC with its ASF, or a BVH, glTF or GLB file
POST        ``/api/query``                      run a query (its results as JSON, or as a CSV file)
POST        ``/api/align``                      DTW alignment of the clip and one result
POST        ``/api/index``                      start building the index from a library folder
POST        ``/api/query-file``                 a query on a file below the library root (``smofinder-query --server``)
==========  ==================================  ===================================================================

Requests must name the server in their ``Host`` header (the address it
listens on, ``localhost``, ``127.0.0.1``, ``::1`` or one of ``allow_hosts``:
a web page elsewhere cannot reach it through DNS rebinding); an API request
a page of another site made (its ``Sec-Fetch-Site`` or ``Origin`` says so) is
refused; with a ``token`` (required on an address other than loopback) every
request must carry it, as the ``X-SMoFinder-Token`` header, ``Authorization:
Bearer`` or the cookie ``GET /?token=…`` sets; POST bodies must be JSON
(``Content-Type: application/json``, which a page elsewhere cannot send
without the browser asking first) of at most ``max_body`` bytes.

Every request is answered with a status and a one-line JSON error, never a
traceback; the server bounds what clients can hold: ``max_connections``
connections at a time (one more makes room by dropping the connection that
has waited longest for its client's bytes, a 503 at once when none waits),
``timeout`` seconds for a request's line and headers in all, a body that
must keep arriving at :data:`MIN_BODY_RATE` after ``timeout`` seconds of
grace (a 408 otherwise), a refused body read for at most
:data:`DRAIN_SECONDS`, answers written at the same rate, and at most
``max_reading`` bytes of request bodies being read and worked on at once (a
503 beyond them).
"""
from __future__ import annotations

import gzip
import hmac
import http.cookies
import io
import ipaddress
import json
import logging
import re
import secrets
import socket
import sys
import threading
import time
import urllib.parse
import zlib
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np

from smofinder.core.errors import FormatError, SkeletonMismatch
from smofinder.service import QueryError
from smofinder.web.api import App
from smofinder.web.client import TOKEN_HEADER
from smofinder.web.downloads import Download
from smofinder.web.validation import ApiError, shown
from smofinder.web.connections import BODY_CHUNK, MIN_BODY_RATE, AnswerWriter, BodyReader, host_name, load_static, one_line
from smofinder.web.routes import GET_ROUTES, POST_ROUTES, Routes

log = logging.getLogger("smofinder.web")

LOCAL_NAMES = {"localhost", "127.0.0.1", "::1"}
TOKEN_COOKIE = "smofinder_token_{port}"  # one per port: a browser sends a host's cookies to all its ports
TOKEN = re.compile(r"[A-Za-z0-9._~-]{8,256}")
SAME_SITE = {"same-origin", "none"}  # Sec-Fetch-Site of the server's own page, and of an address typed or bookmarked
DEFAULT_MAX_BODY = 64 << 20
DEFAULT_TIMEOUT = 10.0
DEFAULT_MAX_CONNECTIONS = 64
STREAM_BLOCK = 1 << 13  # numbers of a streamed answer made and written at a time
DRAIN_SECONDS = 2.0  # how long a refused body is read and dropped (so that its client sees the answer)


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


class Server(ThreadingHTTPServer):
    """The HTTP server of one :class:`App`."""

    daemon_threads = True
    request_queue_size = 64  # connections waiting to be accepted (a burst of clients is not refused by the system)

    def __init__(self, app: App, host: str = "127.0.0.1", port: int = 8000, max_body: int = DEFAULT_MAX_BODY,
                 timeout: float = DEFAULT_TIMEOUT, max_connections: int = DEFAULT_MAX_CONNECTIONS,
                 max_reading: int | None = None, allow_hosts=(), token: str | None = None):
        names = {h: host_name(f"[{h}]" if ":" in h else h) for h in (host, *allow_hosts)}
        bad = [h for h, name in names.items() if name is None]
        if bad:
            raise ValueError(f"not a host name or address: {shown(bad[0])}")
        if token is not None and not TOKEN.fullmatch(token):
            raise ValueError("a token must be 8 to 256 letters, digits or . _ ~ -")
        self.allowed_hosts = LOCAL_NAMES | set(names.values())
        self.loopback = _is_loopback(host)
        self.token = token if token is not None or self.loopback else secrets.token_urlsafe(18)
        self.app = app
        self.max_body = max_body
        self.request_timeout = float(timeout)
        self.max_connections = max_connections
        self.max_reading = 2 * max_body if max_reading is None else max_reading
        self._open = 0  # connections accepted and not yet closed
        self._waiting: set[Handler] = set()  # of them, those waiting for their client's bytes
        self._open_lock = threading.Lock()
        self._reading = 0
        self._reading_lock = threading.Lock()
        self.static = load_static()
        if ":" in host:
            self.address_family = socket.AF_INET6
        super().__init__((host, port), Handler)

    # -- bounds on what clients hold --------------------------------------
    def process_request(self, request, client_address) -> None:
        """A thread for the connection; when ``max_connections`` are open, room made by
        dropping the one that has waited longest for its client (a slow or idle one), or a 503
        at once when every connection is being answered."""
        with self._open_lock:
            if self._open >= self.max_connections and not self._drop_slowest():
                busy = True
            else:
                busy, self._open = False, self._open + 1
        if busy:
            return self._busy(request, client_address)
        try:
            super().process_request(request, client_address)
        except BaseException:
            self._closed()
            raise

    def process_request_thread(self, request, client_address) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self._closed()

    def _closed(self) -> None:
        with self._open_lock:
            self._open -= 1

    def waiting(self, handler: "Handler", waits: bool) -> None:
        """Whether ``handler``'s connection waits for its client's bytes (and may be dropped for a new one)."""
        with self._open_lock:
            (self._waiting.add if waits else self._waiting.discard)(handler)

    def _drop_slowest(self) -> bool:
        """Shut the waiting connection whose client sent nothing for the longest (the lock held);
        ``False`` when none waits.  Its thread ends as its next read finds the connection closed."""
        if not self._waiting:
            return False
        slowest = min(self._waiting, key=lambda h: h.last_read)
        self._waiting.discard(slowest)
        log.info("%s: dropped: the connection that waited longest (%.1f s) of %d, for a new one",
                 slowest.client_address[0], time.monotonic() - slowest.last_read, self._open)
        try:
            slowest.connection.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        return True

    def _busy(self, request, client_address) -> None:
        log.warning("%s: refused: %d connections are open", client_address[0], self.max_connections)
        body = json.dumps({"error": f"the server is busy ({self.max_connections} connections are open); retry",
                           "status": 503}).encode()
        head = (f"HTTP/1.0 503 Service Unavailable\r\nContent-Type: application/json\r\n"
                f"Content-Length: {len(body)}\r\nRetry-After: 1\r\nConnection: close\r\n\r\n").encode()
        try:
            request.settimeout(0.5)
            request.sendall(head + body)
            request.setblocking(False)
            request.recv(1 << 16)  # what the client sent already, so that closing does not reset the answer
        except OSError:
            pass
        self.shutdown_request(request)

    def reserve(self, length: int) -> bool:
        """Hold ``length`` bytes of the ``max_reading`` budget while a body is read and
        worked on (one body alone always fits); ``False`` when the budget is spent."""
        with self._reading_lock:
            if self._reading and self._reading + length > self.max_reading:
                return False
            self._reading += length
            return True

    def release(self, length: int) -> None:
        with self._reading_lock:
            self._reading -= length

    def handle_error(self, request, client_address) -> None:
        """An error outside a route's answer: one line for a connection the client
        dropped or let stall, the traceback (a bug) otherwise."""
        error = sys.exc_info()[1]
        if isinstance(error, OSError):
            log.info("%s: connection dropped (%s)", client_address[0], one_line(f"{type(error).__name__}: {error}"))
        else:
            log.exception("error on the connection of %s", client_address[0])

    @property
    def url(self) -> str:
        host, port = self.server_address[:2]
        return f"http://{'[' + host + ']' if ':' in host else host}:{port}/"

    @property
    def page_url(self) -> str:
        """The address to open the page at: :attr:`url`, with ``?token=`` when the server has one."""
        return self.url + (f"?token={self.token}" if self.token else "")


class Handler(Routes, BaseHTTPRequestHandler):
    """Routes one request to the :class:`App` and writes its JSON answer."""

    server: Server
    server_version = "SMoFinder"

    # -- plumbing -----------------------------------------------------------
    def setup(self) -> None:
        """The connection's files: reads bounded by :attr:`deadline`, writes by the timeout."""
        self.connection = self.request
        self.deadline = self.last_read = self.answer_start = time.monotonic()
        self.sent = 0  # bytes of the answer written
        self.rfile = io.BufferedReader(BodyReader(self), 1 << 16)
        self.wfile = AnswerWriter(self)

    def finish(self) -> None:
        self.server.waiting(self, False)
        super().finish()

    def handle_one_request(self) -> None:
        """One request: its line and headers within the timeout (waiting, the connection may be
        dropped for a new one), then its answer."""
        self.deadline = time.monotonic() + self.server.request_timeout
        self.server.waiting(self, True)
        super().handle_one_request()

    def send_response(self, code: int, message: str | None = None) -> None:
        """The status line, which starts the answer's write deadline (:class:`AnswerWriter`)."""
        self.answer_start, self.sent = time.monotonic(), 0
        super().send_response(code, message)

    def log_message(self, format: str, *args) -> None:
        log.info("%s %s", self.address_string(), one_line(format % args))

    def parse_request(self) -> bool:
        if not super().parse_request():
            return False
        if self.request_version == "HTTP/0.9":
            self.send_error(400, "HTTP/0.9 requests are not answered (name the HTTP version)")
            return False
        return True

    def send_error(self, code: int, message: str | None = None, explain: str | None = None) -> None:
        """The errors :mod:`http.server` finds (a malformed request line or headers), as JSON
        (after a status line: never an HTTP/0.9 answer)."""
        self.close_connection = True
        if self.request_version == "HTTP/0.9":
            self.request_version = "HTTP/1.0"
        self._error(code, message or self.responses.get(code, ("error",))[0])

    def _send(self, status: int, body: bytes, content_type: str, headers: dict[str, str] | None = None) -> None:
        request_headers = getattr(self, "headers", None) or {}
        if len(body) > 2048 and "gzip" in request_headers.get("Accept-Encoding", "") and not content_type.startswith("image/"):
            body = gzip.compress(body, compresslevel=5)
            headers = dict(headers or {}, **{"Content-Encoding": "gzip"})
        self.send_response(status)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("X-Content-Type-Options", "nosniff")
        for key, value in (headers or {}).items():
            self.send_header(key, value)
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: int, payload, headers: dict[str, str] | None = None) -> None:
        self._send(status, json.dumps(payload, separators=(",", ":")).encode(), "application/json",
                   {"Cache-Control": "no-store", **(headers or {})})

    def _stream_json(self, answer: dict, key: str) -> None:
        """A 200 JSON answer whose ``answer[key]`` (an array) is written as a flat list of numbers
        (3 decimals) while it is made, a block of frames at a time, gzipped when the client
        accepts it: no ``Content-Length``, the connection's end is the answer's."""
        array = answer[key]
        gzipped = "gzip" in self.headers.get("Accept-Encoding", "")
        self.close_connection = True
        self.send_response(200)
        for header, value in (("Content-Type", "application/json"), ("X-Content-Type-Options", "nosniff"),
                              ("Cache-Control", "no-store"), ("Connection", "close")) + \
                (("Content-Encoding", "gzip"),) * gzipped:
            self.send_header(header, value)
        self.end_headers()
        if self.command == "HEAD":
            return
        head = {k: v for k, v in answer.items() if k != key}
        rows = max(1, STREAM_BLOCK // max(1, array[0].size if len(array) else 1))

        def pieces():
            yield json.dumps(head, separators=(",", ":"))[:-1] + f',"{key}":['
            for i in range(0, len(array), rows):
                numbers = json.dumps(np.round(array[i:i + rows], 3).reshape(-1).tolist(), separators=(",", ":"))
                yield ("," if i else "") + numbers[1:-1]
            yield "]}"

        packer = zlib.compressobj(5, zlib.DEFLATED, 31) if gzipped else None
        for piece in pieces():
            data = piece.encode()
            self.wfile.write(packer.compress(data) if packer else data)
        if packer:
            self.wfile.write(packer.flush())

    def _download(self, download: Download) -> None:
        """A file to save: ``Content-Disposition: attachment`` with its name."""
        name = download.filename
        self._send(200, download.body, download.content_type,
                   {"Content-Disposition": f"attachment; filename=\"{name}\"; filename*=UTF-8''{urllib.parse.quote(name)}",
                    "Cache-Control": "no-store"})

    def _error(self, status: int, message: str) -> None:
        headers = {"Retry-After": "1"} if status == 503 else {"WWW-Authenticate": "Bearer"} if status == 401 else {}
        if self.close_connection:
            headers["Connection"] = "close"
        self._json(status, {"error": one_line(self.server.app.scrub(message)), "status": status}, headers)

    def _check_host(self) -> None:
        """A 400 for a malformed or repeated ``Host``; a 403 for a name the server does not
        answer to (:attr:`Server.allowed_hosts`)."""
        hosts = self.headers.get_all("Host") or []
        if len(hosts) > 1:
            raise ApiError(400, "the request has more than one Host header")
        name = host_name(hosts[0].strip()) if hosts else None
        if hosts and name is None:
            raise ApiError(400, f"Host {shown(hosts[0])} is not a host[:port]")
        if name not in self.server.allowed_hosts:
            raise ApiError(403, f"Host {shown(hosts[0]) if hosts else '(none)'} is not this server "
                                f"(use {self.server.url}, or start it with --allow-host NAME)")

    def _check_site(self) -> None:
        """A 403 for a request a page of another site made: its ``Sec-Fetch-Site`` is neither
        ``same-origin`` nor ``none``, or its ``Origin`` is not the ``Host`` it asks."""
        site = self.headers.get("Sec-Fetch-Site")
        if site is not None and site.strip().lower() not in SAME_SITE:
            raise ApiError(403, f"cross-site request refused (Sec-Fetch-Site: {shown(site)}): only the server's own "
                                f"page may use its API")
        origin = self.headers.get("Origin")
        if origin is not None:
            url = urllib.parse.urlsplit(origin.strip())
            if url.scheme not in ("http", "https") or url.netloc.lower() != self.headers.get("Host", "").strip().lower():
                raise ApiError(403, f"cross-site request refused (Origin {shown(origin)} is not this server): only "
                                    f"the server's own page may use its API")

    def _check_token(self, path: str, query: str) -> bool:
        """Whether the request carries the server's token (a header, or the cookie), when it
        has one; ``GET /?token=TOKEN`` sets the cookie and is sent on to ``/`` (``False``:
        answered); anything else is a 401."""
        token = self.server.token
        if token is None:
            return True
        name = TOKEN_COOKIE.format(port=self.server.server_address[1])
        if path == "/" and query:
            given = urllib.parse.parse_qs(query).get("token", [""])[-1]
            if hmac.compare_digest(given.encode(), token.encode()):
                self.send_response(303)
                self.send_header("Location", "/")
                self.send_header("Set-Cookie", f"{name}={token}; Path=/; HttpOnly; SameSite=Strict")
                self.send_header("Content-Length", "0")
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                return False
        auth = self.headers.get("Authorization", "")
        given = [self.headers.get(TOKEN_HEADER, ""), auth[7:] if auth[:7].lower() == "bearer " else ""]
        try:
            cookie = http.cookies.SimpleCookie(self.headers.get("Cookie", ""))
            given.append(cookie[name].value if name in cookie else "")
        except http.cookies.CookieError:
            pass
        if any(g and hmac.compare_digest(g.strip().encode(), token.encode()) for g in given):
            return True
        raise ApiError(401, f"this server needs its token: open the address it printed at start (…/?token=…), "
                            f"or send it as the {TOKEN_HEADER} header")

    def _content_length(self) -> int:
        """The length of a JSON body to read: 415 (not JSON), 411 (no length), 400, 413 (too large)."""
        if self.headers.get("Content-Type", "").split(";")[0].strip().lower() != "application/json":
            raise ApiError(415, "the request body must be JSON (Content-Type: application/json)")
        lengths = {value.strip() for value in self.headers.get_all("Content-Length") or []}
        if not lengths:
            raise ApiError(411, "the request needs a Content-Length")
        if len(lengths) > 1:
            self.close_connection = True
            raise ApiError(400, "the request has Content-Length headers that disagree")
        length = lengths.pop()
        if not re.fullmatch(r"[0-9]{1,18}", length):
            self.close_connection = True
            raise ApiError(400, f"Content-Length must be a number of bytes (ASCII digits), not {shown(length)}")
        length = int(length)
        if length > self.server.max_body:
            self._drain(length)
            raise ApiError(413, f"the request body has {length} bytes, over this server's limit of "
                                f"{self.server.max_body} bytes for one request (its --max-upload-mb)")
        return length

    def _read_body(self, length: int) -> dict:
        """The JSON object of ``length`` bytes, arriving at :data:`MIN_BODY_RATE` at least
        after the timeout's grace (each :data:`BODY_CHUNK` by its deadline)."""
        data, got = bytearray(length), 0
        start = time.monotonic()
        self.server.waiting(self, True)
        try:
            with memoryview(data) as view:
                while got < length:
                    self.deadline = start + self.server.request_timeout + (got + BODY_CHUNK) / MIN_BODY_RATE
                    n = self.rfile.readinto(view[got:got + BODY_CHUNK])
                    if not n:
                        break
                    got += n
        except TimeoutError:
            self.close_connection = True
            raise ApiError(408, f"the request body did not arrive in time (after {self.server.request_timeout:g} s "
                                f"it must keep coming at {MIN_BODY_RATE >> 10} kB/s)") from None
        finally:
            self.server.waiting(self, False)
        if got < length:
            self.close_connection = True
            raise ApiError(400, f"the request body ended after {got} of its {length} bytes")
        try:
            body = json.loads(data)
        except RecursionError:
            raise ApiError(400, "the request body is not valid JSON: it is nested too deeply") from None
        except (ValueError, UnicodeDecodeError) as e:
            raise ApiError(400, f"the request body is not valid JSON: {e}") from None
        if not isinstance(body, dict):
            raise ApiError(400, "the request body must be a JSON object")
        return body

    def _drain(self, length: int) -> None:
        """Read and drop a refused body for at most :data:`DRAIN_SECONDS`, so that a client
        that sends it fast sees the answer (not a reset); the connection is closed after it."""
        self.close_connection = True
        self.deadline = time.monotonic() + DRAIN_SECONDS
        try:
            while length > 0:
                chunk = self.rfile.read(min(length, 1 << 20))
                if not chunk:
                    break
                length -= len(chunk)
        except OSError:  # a timeout too: answer anyway
            pass

    def _dispatch(self, routes) -> None:
        self.server.waiting(self, False)
        try:
            self._check_host()
            if not self.path.startswith("/") or self.path.startswith("//"):
                raise ApiError(400, f"the request target must be a path, not {shown(self.path)}")
            url = urllib.parse.urlsplit(self.path)
            path = urllib.parse.unquote(url.path)
            if path.startswith("/api/"):
                self._check_site()
            if not self._check_token(path, url.query):
                return
            for pattern, handler in routes:
                match = re.fullmatch(pattern, path)
                if match:
                    return handler(self, url.query, *match.groups())
            if any(re.fullmatch(p, path) for p, _ in (GET_ROUTES if self.command == "POST" else POST_ROUTES)):
                raise ApiError(405, f"{self.command} is not allowed on {one_line(path, 300)}")
            raise ApiError(404, f"no such page or API endpoint: {one_line(path, 300)}")
        except ApiError as e:
            self._error(e.status, e.message)
        except (QueryError, FormatError, SkeletonMismatch) as e:
            self._error(400, str(e))
        except (ConnectionError, TimeoutError) as e:  # the client left, or stopped reading
            self.close_connection = True
            log.info("%s: connection dropped (%s)", self.address_string(), one_line(f"{type(e).__name__}: {e}"))
        except MemoryError:
            log.error("out of memory answering %s %s", self.command, one_line(self.path, 200))
            self._error(503, "the server is out of memory for this request; retry, or ask for less")
        except Exception as e:  # a bug: say so, keep serving
            log.exception("error answering %s %s", self.command, one_line(self.path, 200))
            self._error(500, f"internal error ({type(e).__name__}); the server's log has the details")

    def do_GET(self) -> None:
        self._dispatch(GET_ROUTES)

    def do_HEAD(self) -> None:
        self._dispatch(GET_ROUTES)

    def do_POST(self) -> None:
        self._dispatch(POST_ROUTES)

    def _refuse(self) -> None:
        self._error(405, f"{self.command} is not allowed here")

    do_PUT = do_DELETE = do_PATCH = do_OPTIONS = _refuse


def serve(app: App, host: str = "127.0.0.1", port: int = 8000, max_body: int = DEFAULT_MAX_BODY,
          ready=None, **options) -> None:
    """Serve ``app`` until interrupted; ``ready(server)`` is called once it listens
    (``options``: ``timeout``, ``max_connections``, ``max_reading``, ``allow_hosts``, ``token``
    of :class:`Server`)."""
    server = Server(app, host, port, max_body, **options)
    if ready:
        ready(server)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
        app.close()
