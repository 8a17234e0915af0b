"""The local web app: a page to browse, play and query the index (``smofinder serve``).

:mod:`smofinder.web.api` does the work (on values checked by
:mod:`~smofinder.web.validation`, with the motions of :mod:`~smofinder.web.uploads`
and the files of :mod:`~smofinder.web.downloads`); :mod:`smofinder.web.server`
speaks HTTP (:mod:`~smofinder.web.routes`, :mod:`~smofinder.web.connections`);
:mod:`smofinder.web.builder` builds the index in the background;
:mod:`smofinder.web.client` is ``smofinder query --server``'s client.  The page
itself (``static/``) is a thin client of the JSON API.
"""
from .api import App
from .validation import ApiError
from .server import Server, serve

__all__ = ["ApiError", "App", "Server", "serve"]
