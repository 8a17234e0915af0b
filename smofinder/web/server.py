"""The web app's HTTP server: the page, its static files and the JSON API.

The standard library's :class:`~http.server.ThreadingHTTPServer` (one thread
per request, no dependency); :class:`~smofinder.web.api.App` does the work.
Routes (docs/web-api.md documents each):

==========  ==================================  ===============================================
GET         ``/``                               the page
GET         ``/static/NAME``                    the page's files (only those the package ships)
GET         ``/api/index``                      index figures and build progress
GET         ``/api/folders``                    library folders a build can index
GET         ``/api/motions?q=&limit=&offset=``  indexed motions, filtered by name or description
GET         ``/api/motions/ID``                 one indexed motion
GET         ``/api/motions/ID/positions``       its joint positions (``start``, ``end``, ``step``)
GET         ``/api/uploads/ID/positions``       the same for an uploaded clip
POST        ``/api/uploads``                    upload an AMC with its ASF, or a BVH file
POST        ``/api/query``                      run a query
POST        ``/api/align``                      DTW alignment of the clip and one result
POST        ``/api/index``                      start building the index from a library folder
==========  ==================================  ===============================================

Requests must name this machine in their ``Host`` header when the server
listens on a loopback address (so that a web page elsewhere cannot reach it
through DNS rebinding), POST bodies must be JSON (``Content-Type:
application/json``, which a page elsewhere cannot send without the browser
asking first) of at most ``max_body`` bytes.
"""
from __future__ import annotations

import gzip
import ipaddress
import json
import logging
import re
import socket
import urllib.parse
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources

from smofinder.errors import FormatError, SkeletonMismatch
from smofinder.service import QueryError
from .api import MAX_STEP, ApiError, App, UrlText, require_int

log = logging.getLogger("smofinder.web")

CONTENT_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                 ".css": "text/css; charset=utf-8", ".svg": "image/svg+xml", ".png": "image/png"}
PAGE_POLICY = "default-src 'self'; img-src 'self' data:; frame-ancestors 'none'; base-uri 'none'; form-action 'none'"
LOCAL_NAMES = {"localhost", "127.0.0.1", "::1"}
DEFAULT_MAX_BODY = 64 << 20
DRAIN_LIMIT = 1 << 30


def load_static() -> dict[str, tuple[bytes, str]]:
    """The files of ``smofinder/web/static``: name -> (bytes, content type)."""
    folder = resources.files("smofinder.web") / "static"
    out = {}
    for entry in folder.iterdir():
        ext = "." + entry.name.rsplit(".", 1)[-1] if "." in entry.name else ""
        if entry.is_file() and ext in CONTENT_TYPES:
            out[entry.name] = (entry.read_bytes(), CONTENT_TYPES[ext])
    return out


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


class Server(ThreadingHTTPServer):
    """The HTTP server of one :class:`App`."""

    daemon_threads = True

    def __init__(self, app: App, host: str = "127.0.0.1", port: int = 8000, max_body: int = DEFAULT_MAX_BODY):
        self.app = app
        self.max_body = max_body
        self.static = load_static()
        self.loopback_only = _is_loopback(host)
        if ":" in host:
            self.address_family = socket.AF_INET6
        super().__init__((host, port), Handler)

    @property
    def url(self) -> str:
        host, port = self.server_address[:2]
        return f"http://{'[' + host + ']' if ':' in host else host}:{port}/"


def _params(query: str, allowed: set[str]) -> dict[str, str]:
    """Query-string parameters, each at most once, none unknown."""
    pairs = urllib.parse.parse_qsl(query, keep_blank_values=True, strict_parsing=False)
    out: dict[str, str] = {}
    for key, value in pairs:
        if key not in allowed:
            raise ApiError(400, f"unknown parameter {key!r} (allowed: {', '.join(sorted(allowed)) or 'none'})")
        if key in out:
            raise ApiError(400, f"parameter {key!r} given twice")
        out[key] = value
    return out


def _optional_int(params: dict, name: str, lo: int | None = None, hi: int | None = None) -> int | None:
    return None if params.get(name, "") == "" else require_int(UrlText(params[name]), name, lo, hi)


def _motion_id(text: str) -> int:
    if not re.fullmatch(r"\d{1,12}", text):
        raise ApiError(400, f"a motion is addressed by its index motion id (an integer), not {text!r}")
    return int(text)


class Handler(BaseHTTPRequestHandler):
    """Routes one request to the :class:`App` and writes its JSON answer."""

    server: Server
    server_version = "SMoFinder"

    # -- plumbing -----------------------------------------------------------
    def log_message(self, format: str, *args) -> None:
        log.info("%s %s", self.address_string(), format % args)

    def _send(self, status: int, body: bytes, content_type: str, headers: dict[str, str] | None = None) -> None:
        if len(body) > 2048 and "gzip" in self.headers.get("Accept-Encoding", "") and not content_type.startswith("image/"):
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

    def _json(self, status: int, payload) -> None:
        self._send(status, json.dumps(payload, separators=(",", ":")).encode(), "application/json",
                   {"Cache-Control": "no-store"})

    def _error(self, status: int, message: str) -> None:
        self._json(status, {"error": message, "status": status})

    def _host_allowed(self) -> bool:
        if not self.server.loopback_only:
            return True
        host = self.headers.get("Host", "")
        name = host[1:host.index("]")] if host.startswith("[") and "]" in host else host.rsplit(":", 1)[0]
        return name.lower() in LOCAL_NAMES

    def _body(self) -> dict:
        if self.headers.get("Content-Type", "").split(";")[0].strip().lower() != "application/json":
            raise ApiError(415, "the request body must be JSON (Content-Type: application/json)")
        length = self.headers.get("Content-Length")
        if length is None or not length.isdigit():
            raise ApiError(411, "the request needs a Content-Length")
        length = int(length)
        if length > self.server.max_body:
            self._drain(length)
            raise ApiError(413, f"the request body has {length} bytes; the limit is {self.server.max_body} "
                                f"(start the server with a larger --max-upload-mb)")
        try:
            body = json.loads(self.rfile.read(length))
        except (ValueError, UnicodeDecodeError) as e:
            raise ApiError(400, f"the request body is not valid JSON: {e}") from None
        if not isinstance(body, dict):
            raise ApiError(400, "the request body must be a JSON object")
        return body

    def _drain(self, length: int) -> None:
        """Read and drop a refused body, so the client sees the answer (not a reset)."""
        if length > DRAIN_LIMIT:
            self.close_connection = True
            return
        while length > 0:
            chunk = self.rfile.read(min(length, 1 << 20))
            if not chunk:
                break
            length -= len(chunk)

    def _dispatch(self, routes) -> None:
        if not self._host_allowed():
            return self._error(403, f"Host {self.headers.get('Host')!r} is not this server (use {self.server.url})")
        url = urllib.parse.urlsplit(self.path)
        path = urllib.parse.unquote(url.path)
        try:
            for pattern, handler in routes:
                match = re.fullmatch(pattern, path)
                if match:
                    return handler(self, url.query, *match.groups())
            if any(re.fullmatch(p, path) for p, _ in (GET_ROUTES if self.command == "POST" else POST_ROUTES)):
                raise ApiError(405, f"{self.command} is not allowed on {path}")
            raise ApiError(404, f"no such page or API endpoint: {path}")
        except ApiError as e:
            self._error(e.status, e.message)
        except (QueryError, FormatError, SkeletonMismatch) as e:
            self._error(400, str(e))
        except (BrokenPipeError, ConnectionResetError):
            pass
        except Exception as e:  # a bug: say so, keep serving
            log.exception("error answering %s %s", self.command, self.path)
            self._error(500, f"internal error: {type(e).__name__}: {e}")

    def do_GET(self) -> None:
        self._dispatch(GET_ROUTES)

    def do_HEAD(self) -> None:
        self._dispatch(GET_ROUTES)

    def do_POST(self) -> None:
        self._dispatch(POST_ROUTES)

    def _refuse(self) -> None:
        self._error(405, f"{self.command} is not allowed here")

    do_PUT = do_DELETE = do_PATCH = do_OPTIONS = _refuse

    # -- pages --------------------------------------------------------------
    def page(self, query: str, name: str = "index.html") -> None:
        if name not in self.server.static:
            raise ApiError(404, f"no such file: /static/{name}")
        body, content_type = self.server.static[name]
        self._send(200, body, content_type, {"Content-Security-Policy": PAGE_POLICY, "Cache-Control": "no-cache"})

    # -- API ----------------------------------------------------------------
    def get_index(self, query: str) -> None:
        _params(query, set())
        self._json(200, self.server.app.index_status())

    def get_folders(self, query: str) -> None:
        _params(query, set())
        self._json(200, self.server.app.folders())

    def get_motions(self, query: str) -> None:
        p = _params(query, {"q", "limit", "offset"})
        self._json(200, self.server.app.list_motions(
            q=p.get("q", "")[:200], limit=_optional_int(p, "limit", 1, 10000) or 200,
            offset=_optional_int(p, "offset", 0) or 0))

    def get_motion(self, query: str, motion_id: str) -> None:
        _params(query, set())
        self._json(200, self.server.app.motion_info(_motion_id(motion_id)))

    def _positions(self, query: str, source) -> None:
        p = _params(query, {"start", "end", "step"})
        self._json(200, self.server.app.positions(source, _optional_int(p, "start"), _optional_int(p, "end"),
                                                  _optional_int(p, "step", 1, MAX_STEP)))

    def get_motion_positions(self, query: str, motion_id: str) -> None:
        self._positions(query, self.server.app.indexed_source(_motion_id(motion_id)))

    def get_upload_positions(self, query: str, upload_id: str) -> None:
        self._positions(query, self.server.app.uploads.get(upload_id))

    def _post(self, query: str, action: str, status: int) -> None:
        """A POST route: the JSON body to ``App.<action>``, its answer back with ``status``."""
        _params(query, set())
        self._json(status, getattr(self.server.app, action)(self._body()))


GET_ROUTES = [
    (r"/", Handler.page),
    (r"/static/([^/]+)", Handler.page),
    (r"/api/index", Handler.get_index),
    (r"/api/folders", Handler.get_folders),
    (r"/api/motions", Handler.get_motions),
    (r"/api/motions/([^/]+)", Handler.get_motion),
    (r"/api/motions/([^/]+)/positions", Handler.get_motion_positions),
    (r"/api/uploads/([^/]+)/positions", Handler.get_upload_positions),
]
POST_ROUTES = [(pattern, lambda handler, query, action=action, status=status: handler._post(query, action, status))
               for pattern, action, status in ((r"/api/uploads", "upload", 201), (r"/api/query", "query", 200),
                                               (r"/api/align", "align", 200), (r"/api/index", "build", 202))]


def serve(app: App, host: str = "127.0.0.1", port: int = 8000, max_body: int = DEFAULT_MAX_BODY,
          ready=None) -> None:
    """Serve ``app`` until interrupted; ``ready(url)`` is called once it listens."""
    server = Server(app, host, port, max_body)
    if ready:
        ready(server.url)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
        app.close()
