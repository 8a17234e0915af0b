"""The local web app: a page to browse, play and query the index (``smofinder serve``).

:mod:`smofinder.web.api` does the work, :mod:`smofinder.web.server` speaks
HTTP, :mod:`smofinder.web.builder` builds the index in the background; the
page itself (``static/``) is a thin client of the JSON API.
"""
from .api import ApiError, App
from .server import Server, serve

__all__ = ["ApiError", "App", "Server", "serve"]
