"""Timing the phases of a piece of work (a leaf: imports nothing of the package)."""
from __future__ import annotations

import time
from typing import Callable


class Clock:
    """Adds the seconds since the last lap to ``timings[name]`` (nothing if
    ``timings`` is None); ``timer``: wall time by default, ``time.process_time`` for CPU time."""

    def __init__(self, timings: dict | None, timer: Callable[[], float] = time.perf_counter):
        self.timings, self.timer = timings, timer
        self.t = timer()

    def lap(self, name: str) -> None:
        now = self.timer()
        if self.timings is not None:
            self.timings[name] = self.timings.get(name, 0.0) + now - self.t
        self.t = now
