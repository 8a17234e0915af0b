"""The server's connections below the routes: a request body read, and an answer written, by a deadline at a minimum rate; memory given back after a large body; host names; the page's static files."""
from __future__ import annotations

import ctypes
import ctypes.util
import io
import ipaddress
import re
import time
from importlib import resources
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from smofinder.web.server import Handler




CONTENT_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
                 ".css": "text/css; charset=utf-8", ".svg": "image/svg+xml", ".png": "image/png"}


MIN_BODY_RATE = 1 << 20  # bytes/s a body must keep arriving at (and an answer be read at), after the timeout's grace


BODY_CHUNK = 1 << 16  # a body is read in these, each with its deadline


HOST = re.compile(r"(?:\[([0-9A-Fa-f:.]{2,45})\]|([A-Za-z0-9.-]{1,253}))(?::([0-9]{1,5}))?")


CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f\ud800-\udfff]")


def load_static() -> dict[str, tuple[bytes, str]]:
    """The files of ``smofinder/web/static``: name -> (bytes, content type)."""
    folder = resources.files("smofinder.web") / "static"
    out = {}
    for entry in folder.iterdir():
        ext = "." + entry.name.rsplit(".", 1)[-1] if "." in entry.name else ""
        if entry.is_file() and ext in CONTENT_TYPES:
            out[entry.name] = (entry.read_bytes(), CONTENT_TYPES[ext])
    return out


def one_line(text: str, limit: int = 2000) -> str:
    """``text`` with control characters (newlines too) escaped, at most ``limit`` characters."""
    text = CONTROL.sub(lambda m: m.group().encode("unicode_escape", "backslashreplace").decode("ascii"), str(text))
    return text if len(text) <= limit else text[:limit - 1] + "…"


def host_name(host: str) -> str | None:
    """The name (``localhost``, ``127.0.0.1``, ``::1`` …) of a ``Host`` header's
    ``host[:port]`` (an IPv6 address in brackets, the port ASCII digits), or
    ``None`` if it is not one."""
    match = HOST.fullmatch(host)
    if not match or (match.group(3) is not None and int(match.group(3)) > 65535):
        return None
    if match.group(1) is not None:
        try:
            return ipaddress.IPv6Address(match.group(1)).compressed
        except ValueError:
            return None
    return match.group(2).lower()


class BodyReader(io.RawIOBase):
    """A connection's bytes, every read waiting at most until the handler's ``deadline``."""

    def __init__(self, handler: "Handler"):
        self.handler = handler

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:
        left = self.handler.deadline - time.monotonic()
        if left <= 0:
            raise TimeoutError("timed out")
        sock = self.handler.connection
        sock.settimeout(min(left, self.handler.server.request_timeout))
        n = sock.recv_into(buffer)
        self.handler.last_read = time.monotonic()
        return n


class AnswerWriter(io.BufferedIOBase):
    """Writes that send everything (or fail), the whole answer by its deadline: the
    server's timeout after it began, plus a second per MB sent (a client that reads
    it slowly, a piece at a time, is dropped as one that stalls)."""

    def __init__(self, handler: "Handler"):
        self.handler = handler

    def writable(self) -> bool:
        return True

    def write(self, data) -> int:
        handler, sock = self.handler, self.handler.connection
        with memoryview(data) as view:
            handler.sent += view.nbytes
            left = handler.answer_start + handler.server.request_timeout + handler.sent / MIN_BODY_RATE - time.monotonic()
            if left <= 0:
                raise TimeoutError("timed out")
            sock.settimeout(left)
            sock.sendall(view)
            return view.nbytes


def _malloc_trim():
    """glibc's ``malloc_trim`` (``None`` elsewhere)."""
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
    except (OSError, AttributeError, TypeError):
        return None


_MALLOC_TRIM = _malloc_trim()


LARGE_BODY = 1 << 20


def give_back_memory() -> None:
    """Hand the heap's free memory back to the system after a large body was
    parsed and dropped; the allocator keeps it otherwise (20 uploads of a 9 MB
    BVH text: 616 MB resident without this, 430 MB with it, 209 MB of them kept)."""
    if _MALLOC_TRIM is not None:
        _MALLOC_TRIM(0)
