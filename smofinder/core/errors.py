"""The errors SMoFinder raises for what a user can put right: bad input
files, an index that is missing or damaged, a request that cannot be done as
asked.  Each message is one line the command line prints as it is (the
classes are defined here, in a leaf, so that the command line can catch them
without importing the modules that raise them).

Every reader error is a :class:`FormatError`, a ``ValueError`` whose message
names the file, the 1-based line and the problem, as ``path:line: problem``.
"""
from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path


def one_line(error: Exception | str) -> str:
    """An error's message on one line (its white space runs, newlines too, as single spaces)."""
    return " ".join(str(error).split())


class FormatError(ValueError):
    """A motion or skeleton file that cannot be read.

    ``path`` is the file, ``line`` the 1-based line number (``None`` when the
    problem is the file as a whole) and ``problem`` the reason.
    """

    def __init__(self, path: str | Path, line: int | None, problem: str):
        self.path = str(path)
        self.line = line
        self.problem = problem
        where = self.path if line is None else f"{self.path}:{line}"
        super().__init__(f"{where}: {problem}")


class SkeletonMismatch(ValueError):
    """A skeleton whose bones do not match what an index or motion expects."""


class QueryError(ValueError):
    """A query that cannot be answered as asked (bad range, wrong skeleton …)."""


class ServerError(RuntimeError):
    """A SMoFinder server (``smofinder serve``) that does not answer, or refuses a request (its message)."""


class RenderError(ValueError):
    """A render that cannot be made as asked (frames out of range, unknown format, no ffmpeg …)."""


class ExportError(ValueError):
    """An export that cannot be made as asked (frames out of range, unknown
    suffix, a conversion that does not exist, the output is the source …)."""


class LockBusy(RuntimeError):
    """Another writer holds the lock, and this one was told not to wait (that long)."""


class BackendError(RuntimeError):
    """A backend that cannot be used as asked (unknown, dask missing, no scheduler)."""


class SettingsMismatch(ValueError):
    """Asked to ingest or reindex with another feature or δ than the index has."""


class MappingError(SkeletonMismatch):
    """A BVH skeleton that a mapping does not fit; ``missing`` lists the bones without a joint."""

    def __init__(self, message: str, missing: tuple[str, ...] = ()):
        super().__init__(message)
        self.missing = missing
        self.detail = message  # the whole story (every mapping tried): what 'smofinder mapping' prints


class WriteError(RuntimeError):
    """A file of the index that cannot be written: no space left, a quota or file
    size limit, a read-only folder (:func:`writing`); the previous index stays as it was."""


@contextmanager
def writing(path: str | Path):
    """Turn an ``OSError`` of writing ``path`` inside the block into one line, a :class:`WriteError`."""
    import errno

    try:
        yield
    except OSError as e:
        path = Path(path)
        reason = e.strerror or type(e).__name__
        if e.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
            raise WriteError(f"no space left on {path.parent} while writing {path.name} ({reason})") from None
        raise WriteError(f"cannot write {path.name} in {path.parent} ({reason})") from None


class ShardError(RuntimeError):
    """A shard file that is missing, damaged or of another format."""


class ManifestError(RuntimeError):
    """No index, or a manifest that cannot be read."""


class DamagedManifest(ManifestError):
    """A ``manifest.json`` that is there but is not a manifest this SMoFinder can
    read: not JSON, not an object, wrong ``format`` or ``format_version``,
    fields of the wrong type.  ``reindex`` rebuilds it from the shard files."""


def plain_warnings(stream=None) -> None:
    """Show every warning as one plain line, ``warning: FILE: …`` (no source
    line, no ``UserWarning``): what the command line prints."""
    import sys
    import warnings

    def show(message, category, filename, lineno, file=None, line=None):
        print(f"warning: {one_line(str(message))}", file=stream or file or sys.stderr)

    warnings.showwarning = show
