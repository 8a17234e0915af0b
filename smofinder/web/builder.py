"""Building the web app's index in a background thread, with progress.

One build at a time: :meth:`IndexBuilder.start` returns ``False`` while one
runs.  A build is one of :mod:`smofinder.pipeline.lifecycle`'s runs (:data:`MODES`):
``reindex`` makes the index match the folder, ``ingest`` adds the folder's
motions, ``index`` builds a new index from the folder alone.  The files are
processed in worker processes, so the server's threads keep answering; the
index the server answers from is replaced when the new one is published
(``on_done``).
"""
from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Callable

from smofinder.pipeline.lifecycle import build_index, ingest, reindex

MODES = {"reindex": reindex, "ingest": lambda folder, shards, **o: ingest([folder], shards, **o),
         "index": build_index}


class IndexBuilder:
    """Runs :func:`build_index` of a folder into ``shards`` and reports its state."""

    def __init__(self, shards: Path, jobs: int = 2, on_done: Callable[[], None] | None = None):
        self.shards = shards
        self.jobs = jobs
        self.on_done = on_done
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._state = {"state": "idle", "mode": None, "folder": None, "done": 0, "total": 0, "started": None,
                       "finished": None, "message": "", "failures": []}

    def status(self) -> dict:
        """``state`` (idle, running, done, failed), ``mode``, ``folder``, ``done``/``total``
        motions, ``started``/``finished`` (Unix times), ``message``, ``failures``."""
        with self._lock:
            return dict(self._state, failures=list(self._state["failures"]))

    def start(self, folder: Path, mode: str = "reindex") -> bool:
        """Start a ``mode`` run (:data:`MODES`) on ``folder``; ``False`` if one is running."""
        with self._lock:
            if self._thread is not None and self._thread.is_alive():
                return False
            self._state.update(state="running", mode=mode, folder=str(folder), done=0, total=0, started=time.time(),
                               finished=None, message="finding motions", failures=[])
            self._thread = threading.Thread(target=self._run, args=(folder, mode), name="smofinder-build", daemon=True)
            self._thread.start()
        return True

    def wait(self, timeout: float | None = None) -> None:
        """Wait for the running build (if any) to finish."""
        thread = self._thread
        if thread is not None:
            thread.join(timeout)

    def _progress(self, done: int, total: int) -> None:
        with self._lock:
            self._state.update(done=done, total=total, message=f"indexed {done} of {total} motions")

    def _waiting(self, message: str) -> None:
        with self._lock:
            self._state.update(message=f"waiting for another writer of the index: {message}")

    def _run(self, folder: Path, mode: str) -> None:
        try:
            report = MODES[mode](folder, self.shards, jobs=self.jobs, progress=self._progress, on_wait=self._waiting)
        except (OSError, ValueError, RuntimeError) as e:
            with self._lock:
                self._state.update(state="failed", finished=time.time(), message=f"build failed: {e}")
            return
        if self.on_done:
            self.on_done()
        with self._lock:
            self._state.update(
                state="done", finished=time.time(), failures=report.failures,
                message=f"indexed {report.motions} motions ({report.landmarks} landmarks) in {report.seconds:.1f} s"
                        + (f"; {len(report.failures)} file(s) skipped" if report.failures else ""))
