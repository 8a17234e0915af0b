"""Errors raised for bad input files.

Every reader error is a :class:`FormatError`, a ``ValueError`` whose message
names the file, the 1-based line and the problem, as ``path:line: problem``,
so command-line tools can print it as it is.
"""
from __future__ import annotations

from pathlib import Path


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

