"""What an index holds and answers, as plain values, to compare two indexes
(motion ids aside: they depend on the index's history), and running the
command line in a real subprocess."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import smofinder


def contents(shards: Path) -> dict[str, tuple]:
    """Every motion of the index by path: its table row (id aside) and its landmarks' bytes."""
    out = {}
    with smofinder.open_index(shards) as index:
        assert not index.damaged, index.damaged
        for sh in index.shards:
            for row in range(sh.n_motions):
                m = {k: v[row] for k, v in sh.motions.items()}
                lo, hi = int(m["lm_start"]), int(m["lm_start"] + m["lm_count"])
                assert m["path"] not in out, f"{m['path']} is indexed twice"
                out[m["path"]] = (m["name"], m["skeleton"], m["sha256"], m["skeleton_sha256"], int(m["n_frames"]),
                                  int(m["first_frame"]), float(m["fps"]), sh.features[lo:hi].tobytes(),
                                  sh.frame[lo:hi].tobytes(), sh.span[lo:hi].tobytes())
    return out


def answers(shards: Path, clips: list[tuple[Path, int, int]], k: int = 10, backend=None) -> list[list[tuple]]:
    """The top ``k`` of each clip query: (path, start, end, distance) of every match."""
    with smofinder.open_index(shards, backend=backend) as index:
        return [[(m.path, m.start, m.end, m.distance) for m in index.query(amc, a, b, k=k)] for amc, a, b in clips]


def copy_trials(cmu: Path, lib: Path, subject: str, trials: list[str] | None = None) -> None:
    """Copy a CMU subject's skeleton and trials (all, or the ones named) into ``lib/subject``."""
    (lib / subject).mkdir(parents=True, exist_ok=True)
    shutil.copy(cmu / subject / f"{subject}.asf", lib / subject)
    for amc in sorted((cmu / subject).glob("*.amc")):
        if trials is None or amc.stem in trials:
            shutil.copy(amc, lib / subject)


class Run:
    """``smofinder ARGS…`` running in a real subprocess of its own process group,
    its output going to temporary files (not pipes: worker processes that
    outlive a killed writer would hold a pipe open)."""

    def __init__(self, *args, env: dict | None = None):
        self._out, self._err = tempfile.TemporaryFile("w+"), tempfile.TemporaryFile("w+")
        self.proc = subprocess.Popen([sys.executable, "-c", "from smofinder.cli import main; main()", *map(str, args)],
                                     stdout=self._out, stderr=self._err, text=True, start_new_session=True,
                                     env={**os.environ, **(env or {})})

    def poll(self) -> int | None:
        return self.proc.poll()

    def wait_for_stderr(self, text: str, timeout: float = 60) -> None:
        """Wait until the command has written ``text`` to stderr (AssertionError after ``timeout`` seconds)."""
        deadline = time.monotonic() + timeout
        while text not in os.pread(self._err.fileno(), 1 << 20, 0).decode(errors="replace"):
            assert self.proc.poll() is None, f"the command ended before it wrote {text!r}"
            assert time.monotonic() < deadline, f"the command did not write {text!r} in {timeout} s"
            time.sleep(0.05)

    def kill(self) -> None:
        self.proc.kill()

    def wait(self, timeout: float = 120) -> subprocess.CompletedProcess:
        """Wait for the command, end what it left running, and return its status and output."""
        try:
            self.proc.wait(timeout)
        finally:
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)  # orphaned workers of a killed writer
            except ProcessLookupError:
                pass
        self._out.seek(0)
        self._err.seek(0)
        return subprocess.CompletedProcess(self.proc.args, self.proc.returncode, self._out.read(), self._err.read())


def run_cli(*args, env: dict | None = None, timeout: float = 120) -> subprocess.CompletedProcess:
    """Run ``smofinder ARGS…`` in a subprocess to its end."""
    return Run(*args, env=env).wait(timeout)
