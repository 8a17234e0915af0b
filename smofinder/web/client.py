"""The HTTP client of ``smofinder query --server URL``: a query answered by a running
``smofinder serve`` (``POST /api/query-file``), its results as
:class:`~smofinder.query.select.Match` es, the ones a local query returns."""
from __future__ import annotations

import json
import os
import urllib.error
import urllib.request
from dataclasses import fields
from pathlib import Path

from smofinder.core.errors import ServerError
from smofinder.query.select import Match

TOKEN_HEADER = "X-SMoFinder-Token"  #: the header that carries a server's token (docs/web-api.md)
TOKEN_ENV = "SMOFINDER_TOKEN"  #: the environment variable the client takes the token from


def query_file(server: str, motion: Path, start: int, end: int, *, k: int, epsilon: float, dtw: str,
               asf: Path | None = None, fps: float | None = None, tpose: str | None = None, up: str | None = None,
               mapping: Path | None = None, per_motion: int | None = None, exclude_motion: bool = False,
               timeout: float = 600) -> list[Match]:
    """The matches of frames ``start``..``end`` of ``motion`` (a file in the server's library, or an
    indexed motion) on the server at ``server``; each result's ``path`` is its file relative to the
    server's library (no server path is answered).  :class:`ServerError` when the server refuses
    (its one-line message) or does not answer."""
    body = {"path": str(motion.resolve()), "start": start, "end": end, "k": k, "epsilon": epsilon, "dtw": dtw,
            "exclude_motion": exclude_motion}
    body.update({key: value for key, value in (("asf", str(asf.resolve()) if asf else None), ("fps", fps),
                                               ("per_motion", per_motion), ("tpose", tpose), ("up", up),
                                               ("mapping", str(mapping.resolve()) if mapping else None))
                 if value is not None})
    token = os.environ.get(TOKEN_ENV)
    request = urllib.request.Request(server.rstrip("/") + "/api/query-file", data=json.dumps(body).encode(),
                                     headers={"Content-Type": "application/json", **({TOKEN_HEADER: token} if token else {})},
                                     method="POST")
    try:
        with urllib.request.urlopen(request, timeout=timeout) as response:
            results = json.loads(response.read())["results"]
    except urllib.error.HTTPError as e:
        try:
            message = json.loads(e.read()).get("error", str(e))
        except ValueError:
            message = str(e)
        raise ServerError(f"{server}: {message}") from None
    except (urllib.error.URLError, OSError) as e:
        reason = getattr(e, "reason", e)
        raise ServerError(f"no SMoFinder server answers at {server} ({reason}); start one with "
                          f"'smofinder serve --shards DIR'") from None
    names = [f.name for f in fields(Match)]
    return [Match(**{name: r["file"] if name == "path" else r[name] for name in names}) for r in results]
