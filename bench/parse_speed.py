"""Reader speed: the BVH reader beside the AMC reader, in one run.

The same 38 CMU takes as AMC (``cmu/``) and as BVH (``bvh/cmu``), then all 59
shared BVH files.  Every file is read five times by every reader, the
readers taking turns file by file (so that a busy machine slows all alike);
each file's fastest read counts.  MB/s is file bytes over seconds.  The BVH
reader is timed as users call it (``read_bvh``: T-pose test, skeleton
mapping and up axis included) and as a bare parser (``tpose="keep"``,
``up="y"``: hierarchy and rows; the mapping is still resolved).
"""
from __future__ import annotations

import sys
import time
import warnings

import smofinder

from .common import DATA, append_results, table


def run(quick: bool = False) -> None:
    repeats = 2 if quick else 5
    bvh = sorted((DATA / "bvh" / "cmu").rglob("*.bvh"))
    amc = [DATA / "cmu" / b.parent.name / f"{b.stem}.amc" for b in bvh]
    skeletons = {s: smofinder.read_asf(DATA / "cmu" / s / f"{s}.asf") for s in {b.parent.name for b in bvh}}
    every_bvh = sorted((DATA / "bvh").rglob("*.bvh"))
    readers = [
        ("AMC (read_amc)", amc, lambda f: smofinder.read_amc(f, skeletons[f.parent.name]).n_frames),
        ("BVH (read_bvh)", bvh, lambda f: smofinder.read_bvh(f)[1].n_frames),
        ("BVH, bare parse", bvh, lambda f: smofinder.read_bvh(f, tpose="keep", up="y")[1].n_frames),
        ("BVH, all 59 shared files (read_bvh)", every_bvh, lambda f: smofinder.read_bvh(f)[1].n_frames),
    ]
    best = {name: [float("inf")] * len(files) for name, files, _ in readers}
    frames = {name: sum(fn(f) for f in files) for name, files, fn in readers}  # also compiles and warms up
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for _ in range(repeats):
            for i in range(max(len(files) for _, files, _ in readers)):
                for name, files, fn in readers:
                    if i < len(files):
                        t0 = time.perf_counter()
                        fn(files[i])
                        best[name][i] = min(best[name][i], time.perf_counter() - t0)
    rows = []
    for name, files, _ in readers:
        size, seconds = sum(f.stat().st_size for f in files), sum(best[name])
        rows.append([name, len(files), f"{size / 1e6:.1f}", f"{seconds:.3f}", f"{size / 1e6 / seconds:.1f}",
                     f"{frames[name] / seconds:,.0f}"])
    body = table(["reader", "files", "MB", "seconds", "MB/s", "frames/s"], rows)
    append_results("Reader speed, AMC and BVH", body, quick)


if __name__ == "__main__":
    run(quick="--quick" in sys.argv)
