"""Compiling the kernels ahead of their first use: ``python -m smofinder.warmup``.

Every compiled kernel is cached on disk by numba (``cache=True``) the first
time it runs; until then, its first call compiles it, which takes seconds.
:func:`warm` runs each kernel once on small real data (two trials of the
demo library, a tiny BVH file), so that the cache is full: ``make`` runs it
after installing, and ``smofinder serve`` at start (in the background), so
that no user's first query pays for compilation.  With a full cache it
takes about a second (loading the cached kernels).

``python -m smofinder.warmup`` (what ``make`` runs) then compiles the same
kernels, for the argument types the warm-up gave them, into one
ahead-of-time module (:func:`smofinder.core.compiled.build`, about a minute), so
that a fresh process (``smofinder-query``) need not load numba at all; only
when the sources changed since the last build, or with ``--force``.
"""
from __future__ import annotations

import shutil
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


def warm() -> float:
    """Run every compiled kernel once (filling numba's on-disk cache); returns the seconds it took."""
    t0 = time.perf_counter()
    from smofinder.demo import unpack_demo_library
    from smofinder.feature.kinds import features
    from smofinder.formats.bvh import read_bvh_file
    from smofinder.kinematics.bvh import positions as bvh_positions
    from smofinder.motions.load import read_motion
    from smofinder.core.backend import Backend
    from smofinder.pipeline.lifecycle import build_index
    from smofinder.service import open_index

    with tempfile.TemporaryDirectory(prefix="smofinder-warmup-") as tmp:
        tmp = Path(tmp)
        demo = unpack_demo_library(tmp / "demo")
        lib = tmp / "lib" / "49"
        lib.mkdir(parents=True)
        for name in ("49.asf", "49_06.amc", "49_07.amc"):
            shutil.copy(demo / "49" / name, lib / name)
        with Backend("threading", jobs=1) as backend:  # in this process: its kernels are the ones cached
            build_index(lib.parent, tmp / "shards", backend=backend)
        skeleton, motion = read_motion(lib / "49_06.amc", lib / "49.asf")
        for kind in ("posH93", "posH93rel"):
            features(skeleton, motion.slice(0, 30), kind)
        with open_index(tmp / "shards", jobs=1) as index:
            for dtw in ("exact", "banded"):
                matches = index.query(lib / "49_06.amc", 120, 360, k=3, dtw=dtw)
            clip = index.clip_features(lib / "49_06.amc", 120, 360)
            index.alignment(clip, matches[0].motion_id, matches[0].start, matches[0].end)
        (tmp / "tiny.bvh").write_text(_BVH)
        bvh_skeleton, bvh_motion = read_bvh_file(tmp / "tiny.bvh")
        bvh_positions(bvh_skeleton, bvh_motion)
    return time.perf_counter() - t0


def main() -> int:
    from smofinder.core.compiled import build, stale_reason, use_jit

    use_jit()  # the warm-up fills numba's cache and shows the build every kernel's argument types
    seconds = warm()
    print(f"smofinder: compiled kernels ready ({seconds:.1f} s)", file=sys.stderr)
    if stale_reason() is None and "--force" not in sys.argv[1:]:
        print("smofinder: the ahead-of-time kernels are up to date", file=sys.stderr)
        return 0
    t0 = time.perf_counter()
    try:
        versions = build()
    except Exception as e:  # no C compiler, an unwritable install: the JIT serves every call
        print(f"warning: smofinder: no ahead-of-time kernels ({e}); each new process loads numba's instead",
              file=sys.stderr)
    else:
        print(f"smofinder: {versions} kernel versions compiled ahead of time ({time.perf_counter() - t0:.0f} s)",
              file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
