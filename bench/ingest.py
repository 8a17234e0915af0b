"""Ingest speed and index size on the CMU set (issue 10, items 6–7; issue 30, item 4).

Ingest: ``smofinder index`` end to end (parse, kinematics, features,
segmentation, shard write) with 1 and 2 workers, each build in a fresh
process, on the CMU set replicated ``--copies`` times (hard links or copies of
its files under other names: real files through the normal ingest, so
that the start of the workers is paid once against enough work).  The
builds alternate 1, 2, 1, 2 …, and each pair's ratio is of the same minute
(a shared machine's load moves): MB/s of AMC (wall), the CPU seconds of the
build and its workers, MB per CPU second (what a worker does with a core to
itself), the 1-minute load before each build, and the peak resident memory
of the coordinating process and of the largest worker; beside them, what the
machine gives 2 processes against 1 for the files' work alone
(:func:`machine_ratio`), the bound of any 2-worker build here.
Then where one worker's time goes: the per-file stages of
:func:`smofinder.pipeline.worker.process_motion` in one warm process (CPU seconds,
each stage's best of three passes over the set), and the one-time start of
a fresh process (importing SMoFinder, the first compiled call).
Size: frames / landmarks at each δ; shard bytes (with their M-trees) against
raw AMC bytes and against all-frame float32 features.

``python -m bench.ingest [--quick] [--copies N] [--pairs N] [--pairs-only]``.
"""
from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

from .common import DATA, append_results, scratch, table

_CHILD = r"""
import json, os, resource, sys, time, smofinder
load = os.getloadavg()[0]
report = smofinder.build_index(sys.argv[1], sys.argv[2], jobs=int(sys.argv[3]), delta=float(sys.argv[4]),
                               feature=sys.argv[5])
from joblib.externals.loky import reusable_executor
if reusable_executor._executor is not None:  # the helpers' CPU time counts once they are reaped
    reusable_executor._executor.shutdown(wait=True)
own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({"seconds": report.seconds, "frames": report.frames, "landmarks": report.landmarks,
                  "bytes": report.bytes, "motions": report.motions, "rss_mb": own.ru_maxrss / 1024,
                  "child_rss_mb": kids.ru_maxrss / 1024, "load": load,
                  "cpu": own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime}))
"""


# The CMU set × 8 (1.2 GB of AMC, ~12 s with one worker): a build's fixed cost (a fresh
# process, numba's kernels loaded, the files listed: ~1.3 s) is a tenth of it, not the
# fifth it is at × 4, so that MB/s measures the per-file work.
COPIES = 8


def replicate(copies: int) -> Path:
    """The CMU set ``copies`` times under one folder (``copy-0/`` … each a full
    set, its files hard-linked where the file system allows, else copied)."""
    if copies == 1:
        return DATA / "cmu"
    root = scratch("bench-ingest-data-")
    for c in range(copies):
        for src in (DATA / "cmu").rglob("*"):
            if src.suffix.lower() not in (".amc", ".asf"):
                continue
            dst = root / f"copy-{c}" / src.relative_to(DATA / "cmu")
            dst.parent.mkdir(parents=True, exist_ok=True)
            try:
                os.link(src, dst)
            except OSError:
                shutil.copy2(src, dst)
    return root


def build(jobs: int, delta: float, feature: str, data: Path | None = None) -> dict:
    shards = scratch("bench-ingest-")
    out = subprocess.run([sys.executable, "-c", _CHILD, str(data or DATA / "cmu"), shards, str(jobs), str(delta),
                          feature], capture_output=True, text=True, check=True)
    shutil.rmtree(shards, ignore_errors=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def pairs(data: Path, n: int, feature: str, delta: float) -> tuple[list[list], list[float], float]:
    """``n`` interleaved builds with 1 and 2 workers: table rows, each pair's
    ratio (seconds with 1 / with 2), and the MB of AMC."""
    raw = sum(p.stat().st_size for p in data.rglob("*.amc"))
    rows, ratios = [], []
    for i in range(n):
        one, two = build(1, delta, feature, data), build(2, delta, feature, data)
        ratios.append(one["seconds"] / two["seconds"])
        for jobs, r in ((1, one), (2, two)):
            rows.append([i + 1, jobs, f"{r['load']:.2f}", f"{r['seconds']:.2f}", f"{raw / 1e6 / r['seconds']:.1f}",
                         f"{raw / 1e6 / r['seconds'] / jobs:.1f}", f"{r['cpu']:.2f}", f"{raw / 1e6 / r['cpu']:.1f}",
                         f"{r['rss_mb']:.0f}", f"{r['child_rss_mb']:.0f}",
                         f"{ratios[-1]:.2f}x" if jobs == 2 else ""])
        print(rows[-2], rows[-1], flush=True)
    return rows, ratios, raw / 1e6


_CEILING = r"""
import json, sys, time, warnings
warnings.simplefilter("ignore")
from multiprocessing import get_context
from smofinder.feature.kinds import default_delta
from smofinder.pipeline.options import BuildReport
from smofinder.pipeline.plan import find_files
from smofinder.pipeline.worker import process_safely

def work(files, barrier, out):
    for f in files[:3]:  # warm: kernels loaded, caches filled
        process_safely(*f)
    barrier.wait()
    t0 = time.perf_counter()
    for f in files:
        process_safely(*f)
    out.put(time.perf_counter() - t0)

delta = default_delta(sys.argv[2])
files = [(f.path, f.skeleton, sys.argv[2], delta, 120.0, None) for f in find_files([sys.argv[1]], None, BuildReport())]
ctx, seconds = get_context("fork"), {}
for n in (1, 2):
    barrier, out = ctx.Barrier(n), ctx.Queue()
    procs = [ctx.Process(target=work, args=(files[i::n], barrier, out)) for i in range(n)]
    for p in procs:
        p.start()
    seconds[n] = max(out.get() for _ in procs)
    for p in procs:
        p.join()
print(json.dumps(seconds))
"""


def machine_ratio(data: Path, feature: str) -> float:
    """What 2 processes give against 1 on this machine for the same files' own work (parse to
    landmarks), with nothing else: forked, warm, the files dealt out in turn, no pool, no write."""
    out = subprocess.run([sys.executable, "-c", _CEILING, str(data), feature], capture_output=True, text=True,
                         check=True, env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parent.parent)})
    seconds = json.loads(out.stdout.strip().splitlines()[-1])
    return seconds["1"] / seconds["2"]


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


def pairs_section(copies: int, n_pairs: int) -> str:
    """The builds alternating 1 and 2 workers on the CMU set × ``copies``, as a results section's text."""
    from smofinder.core.constants import DEFAULT_FEATURE
    from smofinder.feature.kinds import default_delta

    data = replicate(copies)
    rows, ratios, mb = pairs(data, n_pairs, DEFAULT_FEATURE, default_delta(DEFAULT_FEATURE))
    machine = [machine_ratio(data, DEFAULT_FEATURE) for _ in range(n_pairs)]
    return (f"{DEFAULT_FEATURE}, the CMU set × {copies} ({mb:.0f} MB of AMC), builds alternating 1 and 2 workers "
            f"(`python -m bench.ingest --copies {copies} --pairs {n_pairs}`); 2 workers against 1 in the same pair: "
            f"**{statistics.median(ratios):.2f}x** median ({', '.join(f'{r:.2f}' for r in ratios)}). What this "
            f"machine gives 2 processes against 1 for the same files' own work alone (forked, warm, no pool, no "
            f"write; {n_pairs} runs after the builds): {statistics.median(machine):.2f}x median "
            f"({', '.join(f'{r:.2f}' for r in machine)}).\n\n" +
            table(["pair", "workers", "load (1 min) before", "seconds", "MB/s of AMC", "MB/s per worker",
                   "CPU s (all processes)", "MB per CPU s", "peak RSS MB (main)", "peak RSS MB (largest worker)",
                   "2 vs 1"], rows))


def run(quick: bool = False, copies: int | None = None, n_pairs: int | None = None) -> None:
    from smofinder.core.constants import DEFAULT_FEATURE
    from smofinder.feature.kinds import default_delta
    from smofinder.feature.weights import feature_columns
    from smofinder.kinematics.rigs import CMU

    copies = copies or (1 if quick else COPIES)
    n_pairs = n_pairs or (1 if quick else 3)
    raw = sum(p.stat().st_size for p in (DATA / "cmu").rglob("*.amc"))
    build(2, 0.1, "angles28")  # warm the numba cache and the OS file cache
    ingest = pairs_section(copies, n_pairs)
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


def _arg(name: str) -> int | None:
    return int(sys.argv[sys.argv.index(name) + 1]) if name in sys.argv else None


if __name__ == "__main__":
    if "--pairs-only" in sys.argv:  # the alternating builds alone
        build(2, 0.1, "angles28")  # warm the numba cache and the OS file cache
        append_results("Ingest, 1 and 2 workers alternating", pairs_section(_arg("--copies") or COPIES, _arg("--pairs") or 3),
                       False)
    else:
        run(quick="--quick" in sys.argv, copies=_arg("--copies"), n_pairs=_arg("--pairs"))
