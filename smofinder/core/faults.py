"""Fault injection: named points where a writer can be made to die.

The crash-safety tests run a real ``smofinder ingest`` / ``reindex`` in a
subprocess with ``SMOFINDER_CRASH_AT=POINT`` (or ``POINT:N``, the N-th time
the point is reached) and the process SIGKILLs itself there, as ``kill -9``
would.  Without the variable, :func:`crash_point` does nothing.

Points: ``shard-temp`` (a shard's temporary file is complete, not yet
renamed), ``shard-written`` (a new shard is in place, not yet published),
``compaction`` (likewise, for a shard that holds compacted motions),
``before-manifest`` (every new shard is written), ``manifest-temp`` (the new
manifest's temporary file is complete), ``after-manifest`` (published, old
files not yet deleted).
"""
from __future__ import annotations

import os
import signal
from collections import Counter

ENV = "SMOFINDER_CRASH_AT"
_reached: Counter[str] = Counter()


def crash_point(name: str) -> None:
    """SIGKILL this process if ``SMOFINDER_CRASH_AT`` asks for a crash at ``name`` (now)."""
    wanted = os.environ.get(ENV)
    if not wanted:
        return
    point, _, nth = wanted.partition(":")
    if point != name:
        return
    _reached[name] += 1
    if _reached[name] == int(nth or 1):
        os.kill(os.getpid(), signal.SIGKILL)
