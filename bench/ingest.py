"""Ingest speed and index size on the CMU set (issue 10, items 6–7).

Ingest: ``smofinder index`` end to end (parse, kinematics, features,
segmentation, shard write) with 1 and 2 workers, each in a fresh process;
MB/s of AMC and frames/s; peak resident memory of the coordinating process
and of the largest worker (``ru_maxrss`` of the process and its children).
Then where one worker's time goes: the per-file stages of
:func:`smofinder.pipeline.worker.process_motion` in one warm process (CPU seconds,
each stage's best of three passes over the set), and the one-time start of
a fresh process (importing SMoFinder, the first compiled call).
Size: frames / landmarks at each δ; shard bytes (with their M-trees) against
raw AMC bytes and against all-frame float32 features.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from .common import DATA, append_results, scratch, table

_CHILD = r"""
import json, resource, sys, smofinder
report = smofinder.build_index(sys.argv[1], sys.argv[2], jobs=int(sys.argv[3]), delta=float(sys.argv[4]),
                               feature=sys.argv[5])
own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss
print(json.dumps({"seconds": report.seconds, "frames": report.frames, "landmarks": report.landmarks,
                  "bytes": report.bytes, "motions": report.motions, "rss_mb": own / 1024, "child_rss_mb": kids / 1024}))
"""


def build(jobs: int, delta: float, feature: str) -> dict:
    shards = scratch("bench-ingest-")
    out = subprocess.run([sys.executable, "-c", _CHILD, str(DATA / "cmu"), shards, str(jobs), str(delta), feature],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


_START = r"""
import time
t0 = time.perf_counter()
import smofinder
t1 = time.perf_counter()
smofinder.segment([[0.0]], [1.0])  # the first call of a compiled kernel starts numba (and loads the cache)
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def stages(repeats: int = 3) -> list[list]:
    """Rows ``[stage, CPU seconds, MB/s of AMC]`` for one warm process: the
    stages of :func:`~smofinder.pipeline.worker.process_motion`, each the best
    of ``repeats`` passes over the set."""
    from smofinder.core.constants import DEFAULT_FEATURE, DEFAULT_FPS
    from smofinder.feature.kinds import default_delta
    from smofinder.formats.library import SkeletonFinder
    from smofinder.pipeline.worker import process_motion

    find = SkeletonFinder(None, None)
    files = [(str(f), str(find(f))) for f in sorted((DATA / "cmu").rglob("*.amc"))]
    raw = sum(Path(f).stat().st_size for f, _ in files)
    names = {"read": "read file + sha256", "parse": "parse AMC (read_amc)", "features": f"kinematics + {DEFAULT_FEATURE}",
             "segment": "segment"}
    best: dict[str, float] = {}
    for _ in range(repeats):
        spent: dict[str, float] = {}
        for f, asf in files:
            process_motion(f, asf, DEFAULT_FEATURE, default_delta(DEFAULT_FEATURE), DEFAULT_FPS, timings=spent)
        best = {k: min(best.get(k, float("inf")), spent[k]) for k in names}
    rows = [[names[k], f"{v:.3f}", f"{raw / 1e6 / v:.0f}"] for k, v in best.items()]
    total = sum(best.values())
    rows.append(["all per-file stages", f"{total:.3f}", f"{raw / 1e6 / total:.0f}"])
    out = subprocess.run([sys.executable, "-c", _START], capture_output=True, text=True, check=True)
    imp, first = (float(x) for x in out.stdout.split())
    rows += [["start: import smofinder (wall)", f"{imp:.3f}", "—"], ["start: first compiled call (wall)", f"{first:.3f}", "—"]]
    return rows


def run(quick: bool = False) -> None:
    from smofinder.core.constants import DEFAULT_FEATURE
    from smofinder.feature.kinds import default_delta
    from smofinder.feature.weights import feature_columns
    from smofinder.kinematics.rigs import CMU

    raw = sum(p.stat().st_size for p in (DATA / "cmu").rglob("*.amc"))
    build(2, 0.1, "angles28")  # warm the numba cache and the OS file cache
    rows = []
    for feature in dict.fromkeys((DEFAULT_FEATURE, "angles28")):  # the default beside the paper's feature
        for jobs in (1, 2):
            r = build(jobs, default_delta(feature), feature)
            rows.append([feature, default_delta(feature), jobs, f"{r['seconds']:.2f}", f"{raw / 1e6 / r['seconds']:.1f}",
                         f"{r['frames'] / r['seconds']:,.0f}", f"{r['rss_mb']:.0f}", f"{r['child_rss_mb']:.0f}"])
    ingest = table(["feature", "δ", "workers", "seconds", "MB/s of AMC", "frames/s", "peak RSS MB (main)",
                    "peak RSS MB (largest worker)"], rows)
    ingest += "\n\nPer-file stages in one warm process, and the start of a fresh one:\n\n" + \
        table(["stage", "seconds", "MB/s of AMC"], stages(1 if quick else 3))
    sizes = []
    base = default_delta(DEFAULT_FEATURE)
    for delta in ((base,) if quick else (base / 2, base, base * 2)):
        r = build(2, delta, DEFAULT_FEATURE)
        all_frames = r["frames"] * len(feature_columns(CMU, DEFAULT_FEATURE)) * 4
        sizes.append([delta, r["landmarks"], f"{r['frames'] / r['landmarks']:.1f}", f"{r['bytes'] / 1e6:.2f}",
                      f"1/{raw / r['bytes']:.0f}", f"1/{all_frames / r['bytes']:.1f}"])
    size = f"Sizes, {DEFAULT_FEATURE} (with the second stage's frame samples):\n\n" + \
        table(["δ", "landmarks", "frames/landmark", "shard MB", "vs raw AMC", "vs all-frame float32 features"], sizes)
    body = (f"CMU shared set: {r['motions']} motions, {r['frames']:,} frames, {raw / 1e6:.1f} MB of AMC.\n\n{ingest}\n\n{size}\n\n"
            "The paper: 1112 MB of all-frame features -> 44.7 MB of landmarks (1/25) on 2,434 CMU motions.")
    append_results("Ingest and size, CMU", body, quick)


if __name__ == "__main__":
    run(quick="--quick" in sys.argv)
