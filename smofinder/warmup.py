"""Compiling the kernels ahead of their first use: ``python -m smofinder.warmup``.

Every compiled kernel is cached on disk by numba (``cache=True``) the first
time it runs; until then, its first call compiles it, which takes seconds.
The warm-up runs kernels once on small real data (two trials of the demo
library, a tiny BVH file), so that the cache holds them: ``make`` runs it
after installing, and ``smofinder serve`` at start (in the background,
:func:`warm`: every part), so that no user's first query pays for
compilation.  With a full cache it takes about a second (loading the cached
kernels).

``python -m smofinder.warmup`` (what ``make`` runs) compiles only what a
first run needs, on two cores: the ``first-run`` part (indexing, an exact
query: what ``make demo`` does) in this process while a child process
compiles the ``formats`` part (other features, BVH files) at a lower priority; the banded DTW
and the alignment (the web app's) compile at their first use, or in
``serve``'s warm-up.  ``--part NAME`` runs one part.  ``--aot`` then also
runs every part here and compiles the same kernels, for the argument types
the warm-up gave them, into the optional ahead-of-time module
(:func:`smofinder.core.compiled.build`, about a minute; the ``aot`` extra: numba's
``pycc`` needs setuptools), so that a fresh process (``smofinder-query``)
need not load numba; only when the sources changed since the last build, or
with ``--force``.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT Chest
  {
    OFFSET 0 5 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 5 0
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0333333
0 10 0 0 0 0 0 0 0
0 10 1 5 0 0 10 0 0
0 10 2 10 0 0 20 0 0
"""


def _demo_trials(tmp: Path) -> Path:
    """Two trials of the demo library, copied into ``tmp/lib/49``; returns that folder."""
    from smofinder.demo import unpack_demo_library

    demo = unpack_demo_library(tmp / "demo")
    lib = tmp / "lib" / "49"
    lib.mkdir(parents=True)
    for name in ("49.asf", "49_06.amc", "49_07.amc"):
        shutil.copy(demo / "49" / name, lib / name)
    return lib


def _first_run(tmp: Path, every_query: bool) -> None:
    """Indexing and an exact query (``make demo``'s kernels); with ``every_query``,
    the banded DTW and the alignment too."""
    from smofinder.core.backend import Backend
    from smofinder.service import Index

    lib = _demo_trials(tmp)
    with Backend("threading", jobs=1) as backend:  # in this process: its kernels are the ones cached
        Index.build(lib.parent, tmp / "shards", backend=backend).close()
    with Index.open(tmp / "shards", jobs=1) as index:
        for dtw in ("exact", "banded") if every_query else ("exact",):
            matches = index.query(lib / "49_06.amc", 120, 360, k=3, dtw=dtw)
        if every_query:
            clip = index.clip_features(lib / "49_06.amc", 120, 360)
            index.alignment(clip, matches[0].motion_id, matches[0].start, matches[0].end)


def _formats(tmp: Path) -> None:
    """The features no default index uses (posH93, posH93rel) and a BVH file's positions."""
    from smofinder.feature.kinds import features
    from smofinder.formats.bvh import read_bvh_file
    from smofinder.kinematics.bvh import positions as bvh_positions
    from smofinder.motions.load import read_motion

    lib = _demo_trials(tmp)
    skeleton, motion = read_motion(lib / "49_06.amc", lib / "49.asf")
    for kind in ("posH93", "posH93rel"):
        features(skeleton, motion.slice(0, 30), kind)
    (tmp / "tiny.bvh").write_text(_BVH)
    bvh_skeleton, bvh_motion = read_bvh_file(tmp / "tiny.bvh")
    bvh_positions(bvh_skeleton, bvh_motion)


PARTS = {"first-run": lambda tmp: _first_run(tmp, every_query=False), "formats": _formats,
         "queries": lambda tmp: _first_run(tmp, every_query=True)}


def warm(parts: tuple[str, ...] = ("queries", "formats")) -> float:
    """Run the kernels of ``parts`` (default: every kernel) once, in this process,
    filling numba's on-disk cache; returns the seconds it took."""
    t0 = time.perf_counter()
    for part in parts:
        with tempfile.TemporaryDirectory(prefix="smofinder-warmup-") as tmp:
            PARTS[part](Path(tmp))
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:
    from smofinder.core.compiled import use_jit

    args = sys.argv[1:] if argv is None else argv
    use_jit()  # the warm-up fills numba's cache (and shows the AOT build every kernel's argument types)
    if "--part" in args:
        warm((args[args.index("--part") + 1],))
        return 0
    if "--aot" in args:
        seconds = warm()
    else:  # the first run's kernels here, the formats' in a child on the other core
        child = subprocess.Popen([sys.executable, "-m", "smofinder.warmup", "--part", "formats"],
                                 preexec_fn=_lower_priority if hasattr(os, "nice") else None)
        seconds = warm(("first-run",))
        if child.wait():
            print("warning: smofinder: the formats' warm-up failed; those kernels compile at first use",
                  file=sys.stderr)
    print(f"smofinder: compiled kernels ready ({seconds:.1f} s)", file=sys.stderr)
    if "--aot" in args:
        _build_aot(force="--force" in args)
    return 0


def _lower_priority() -> None:
    """The formats' child yields the processor to the first run's compilation (on a busy machine too)."""
    os.nice(10)


def _build_aot(force: bool) -> None:
    from smofinder.core.compiled import build, stale_reason

    if stale_reason() is None and not force:
        print("smofinder: the ahead-of-time kernels are up to date", file=sys.stderr)
        return
    t0 = time.perf_counter()
    try:
        versions = build()
    except Exception as e:  # no setuptools (the aot extra), no C compiler: the JIT serves every call
        print(f"warning: smofinder: no ahead-of-time kernels ({e}); each new process loads numba's instead",
              file=sys.stderr)
    else:
        print(f"smofinder: {versions} kernel versions compiled ahead of time ({time.perf_counter() - t0:.0f} s)",
              file=sys.stderr)


if __name__ == "__main__":
    sys.exit(main())
