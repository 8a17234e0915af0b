"""The files the API hands out rather than JSON: :class:`Download`, file names, CSV (every CSV the app makes, spreadsheet formulas neutralised)."""
from __future__ import annotations

import csv
import io
import re
from dataclasses import dataclass




EXPORT_FORMATS = ("bvh", "amc", "asf")  # GET /api/export: an AMC export is its .amc and its .asf, one request each


RESULT_FORMATS = ("json", "csv")  # POST /api/query


CSV_FIELDS = ("rank", "motion", "motion_id", "start", "end", "start_seconds", "end_seconds", "distance", "fps",
              "description", "file")


FORMULA_START = ("=", "+", "-", "@", "\t", "\r")  # what makes a spreadsheet run a cell (OWASP's list)


@dataclass(frozen=True)
class Download:
    """An answer that is a file to save, not JSON: the server sends ``body``
    as an attachment named ``filename``."""

    filename: str
    body: bytes
    content_type: str = "application/octet-stream"


def file_stem(name: str) -> str:
    """``name`` as a file name's stem: ASCII letters, digits, ``.``, ``_`` and ``-`` only."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._") or "motion"


def csv_bytes(header, rows) -> bytes:
    """A CSV file (UTF-8, CRLF) of a header row and ``rows``, every text cell that begins with
    :data:`FORMULA_START` prefixed with ``'`` so that a spreadsheet shows it and never runs it
    (the one writer of every CSV the app makes)."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\r\n")
    for row in (header, *rows):
        writer.writerow(["'" + v if isinstance(v, str) and v.startswith(FORMULA_START) else v for v in row])
    return out.getvalue().encode("utf-8")


def results_csv(answer: dict) -> bytes:
    """The results of a query answer as CSV (:data:`CSV_FIELDS`, one row per result, a header row first)."""
    rows = (dict(r, start_seconds=r["seconds"][0], end_seconds=r["seconds"][1]) for r in answer["results"])
    return csv_bytes(CSV_FIELDS, ([row.get(f, "") for f in CSV_FIELDS] for row in rows))
