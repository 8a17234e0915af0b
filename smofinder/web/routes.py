"""The web app's routes: each HTTP route to its :class:`~smofinder.web.api.App` method,
with its query-string parameters checked (:data:`GET_ROUTES`, :data:`POST_ROUTES`,
which :class:`~smofinder.web.server.Handler` dispatches; docs/web-api.md documents each)."""
from __future__ import annotations

import re
import urllib.parse

from smofinder.web.connections import LARGE_BODY, give_back_memory
from smofinder.web.downloads import Download
from smofinder.web.validation import MAX_STEP, ApiError, UrlText, require_int, shown

PAGE_POLICY = "default-src 'self'; img-src 'self' data:; frame-ancestors 'none'; base-uri 'none'; form-action 'none'"


def _params(query: str, allowed: set[str]) -> dict[str, str]:
    """Query-string parameters, each at most once, none unknown."""
    pairs = urllib.parse.parse_qsl(query, keep_blank_values=True, strict_parsing=False)
    out: dict[str, str] = {}
    for key, value in pairs:
        if key not in allowed:
            raise ApiError(400, f"unknown parameter {shown(key)} (allowed: {', '.join(sorted(allowed)) or 'none'})")
        if key in out:
            raise ApiError(400, f"parameter {shown(key)} given twice")
        out[key] = value
    return out


def _optional_int(params: dict, name: str, lo: int | None = None, hi: int | None = None) -> int | None:
    return None if params.get(name, "") == "" else require_int(UrlText(params[name]), name, lo, hi)


def _motion_id(text: str) -> int:
    if not re.fullmatch(r"[0-9]{1,12}", text):
        raise ApiError(400, f"a motion is addressed by its index motion id (an integer), not {shown(text)}")
    return int(text)


class Routes:
    """The route methods of :class:`~smofinder.web.server.Handler` (which sends, reads and checks)."""

    # -- pages --------------------------------------------------------------
    def page(self, query: str, name: str = "index.html") -> None:
        if name not in self.server.static:
            raise ApiError(404, f"no such file: /static/{name}")
        body, content_type = self.server.static[name]
        self._send(200, body, content_type, {"Content-Security-Policy": PAGE_POLICY, "Cache-Control": "no-cache"})

    # -- API ----------------------------------------------------------------
    def get_index(self, query: str) -> None:
        _params(query, set())
        self._json(200, {**self.server.app.index_status(), "max_body": self.server.max_body})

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
        self._stream_json(self.server.app.positions(source, _optional_int(p, "start"), _optional_int(p, "end"),
                                                    _optional_int(p, "step", 1, MAX_STEP)), "positions")

    def get_motion_positions(self, query: str, motion_id: str) -> None:
        self._positions(query, self.server.app.indexed_source(_motion_id(motion_id)))

    def get_upload_positions(self, query: str, upload_id: str) -> None:
        self._positions(query, self.server.app.uploads.get(upload_id))

    def get_export(self, query: str) -> None:
        p = _params(query, {"motion_id", "upload", "start", "end", "format"})
        if "format" not in p:
            raise ApiError(400, "give the format: bvh, amc or asf (the skeleton of the amc file)")
        motion_id = _motion_id(p["motion_id"]) if "motion_id" in p else None
        self._download(self.server.app.export(motion_id, p.get("upload"), _optional_int(p, "start"),
                                              _optional_int(p, "end"), p["format"]))

    def _post(self, query: str, action: str, status: int) -> None:
        """A POST route: the JSON body to ``App.<action>``, its answer back with ``status``
        (the body's bytes held in the server's reading budget until then)."""
        _params(query, set())
        length = self._content_length()
        if not self.server.reserve(length):
            self._drain(length)
            raise ApiError(503, "the server is busy reading other requests' bodies; retry")
        try:
            answer = getattr(self.server.app, action)(self._read_body(length))
        finally:
            self.server.release(length)
            if length >= LARGE_BODY:
                give_back_memory()
        if isinstance(answer, Download):
            self._download(answer)
        else:
            self._json(status, answer)


GET_ROUTES = [
    (r"/", Routes.page),
    (r"/static/([^/]+)", Routes.page),
    (r"/api/index", Routes.get_index),
    (r"/api/folders", Routes.get_folders),
    (r"/api/motions", Routes.get_motions),
    (r"/api/motions/([^/]+)", Routes.get_motion),
    (r"/api/motions/([^/]+)/positions", Routes.get_motion_positions),
    (r"/api/uploads/([^/]+)/positions", Routes.get_upload_positions),
    (r"/api/export", Routes.get_export),
]
POST_ROUTES = [(pattern, lambda handler, query, action=action, status=status: handler._post(query, action, status))
               for pattern, action, status in ((r"/api/uploads", "upload", 201), (r"/api/query", "query", 200),
                                               (r"/api/align", "align", 200), (r"/api/index", "build", 202),
                                               (r"/api/query-file", "query_file", 200))]
