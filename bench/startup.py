"""Start-up (issue 17): what a user at a shell waits for.

Every figure is the median of fresh processes (5, or 3 with ``--quick``):
``smofinder --help``; ``python -c "import smofinder"``; a cold
``smofinder-query`` on the CMU index (a new process, results printed), with
the phases of one in its process; and,
in one fresh process each, opening the CMU index and a grown index (2.5M
landmarks, 250k with ``--quick``: ``bench.scale``'s), timed after the
imports (``smofinder.service`` and numpy, h5py beneath it: the cold query's
figure has them) and with them, with the resident memory of the process that
has opened it beside the shards' bytes on disk.
The numba cache is warm and the optional ahead-of-time kernels built
(``python -m smofinder.warmup --aot`` runs first), as they are after ``make aot``.
"""
from __future__ import annotations

import json
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import smofinder
from smofinder.core.constants import DEFAULT_FPS, DEFAULT_SHARD_LANDMARKS
from smofinder.index.shard import MotionRecord
from smofinder.pipeline.lifecycle import build_from_records

from .common import DATA, append_results, scratch, table, warped_copy

SHARD = DEFAULT_SHARD_LANDMARKS  # the default: the grown index is what a user would build


def _grown_records(index, size: int, seed: int = 1) -> list[MotionRecord]:
    """Motions of grown landmarks (unscaled features), about ``size`` landmarks in all: the indexed
    motions' landmarks time-warped and with noise (:func:`bench.common.warped_copy`)."""
    rng = np.random.default_rng(seed)
    motions = [(sh.features[a:a + n].astype(np.float64), sh.span[a:a + n])
               for sh in index.shards for a, n in zip(sh.motions["lm_start"], sh.motions["lm_count"])]
    spread = np.concatenate([m for m, _ in motions]).std(axis=0)
    records, total = [], 0
    while total < size:
        feats, spans = motions[rng.integers(len(motions))]
        warped, t, factor = warped_copy(rng, feats, spread)
        span = np.maximum(1, np.rint(spans[np.rint(t).astype(int)] * factor)).astype(np.int64)
        frames = np.concatenate(([0], np.cumsum(span)[:-1]))
        records.append(MotionRecord(f"grown_{len(records)}", f"/grown/{len(records):07d}.amc", "", "", int(span.sum()), 1,
                                    DEFAULT_FPS, warped.astype(np.float32), frames, span))
        total += len(warped)
    return records

_PHASES = r"""
import contextlib, io, json, sys, time
t0 = time.perf_counter()
import numpy, h5py
t1 = time.perf_counter()
import click
from smofinder.cli import query_main
t2 = time.perf_counter()
import smofinder.service
t3 = time.perf_counter()
with contextlib.redirect_stdout(io.StringIO()):
    query_main(sys.argv[1:], standalone_mode=False)
t4 = time.perf_counter()
print(json.dumps({"numpy and h5py": t1 - t0, "click and smofinder.cli": t2 - t1,
                  "the library's modules (smofinder.service and below)": t3 - t2,
                  "open the index, read the clip, query, print": t4 - t3, "numba loaded": "numba" in sys.modules}))
"""

_OPEN = r"""
import json, sys, time
t0 = time.perf_counter()
import smofinder, smofinder.service  # numpy, h5py and the modules that read an index
t1 = time.perf_counter()
index = smofinder.Index.open(sys.argv[1])
t2 = time.perf_counter()
rss = next(int(line.split()[1]) for line in open("/proc/self/status") if line.startswith("VmRSS:")) / 1024
print(json.dumps({"seconds": t2 - t1, "with imports": t2 - t0, "rss_mb": rss, "bytes": index.stats()["bytes"],
                  "landmarks": index.stats()["landmarks"], "damaged": len(index.damaged)}))
"""


def _wall(cmd: list[str], runs: int) -> float:
    times = []
    for _ in range(runs):
        t0 = time.perf_counter()
        subprocess.run(cmd, capture_output=True, check=True)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _open(shards: Path, runs: int) -> dict:
    out = [json.loads(subprocess.run([sys.executable, "-c", _OPEN, str(shards)], capture_output=True, text=True,
                                     check=True).stdout) for _ in range(runs)]
    assert not any(o["damaged"] for o in out), out
    return {"seconds": statistics.median(o["seconds"] for o in out),
            "with imports": statistics.median(o["with imports"] for o in out),
            "rss_mb": statistics.median(o["rss_mb"] for o in out), "bytes": out[0]["bytes"], "landmarks": out[0]["landmarks"]}


def _served(bin_dir: Path, shards: Path, clip: list[str], runs: int) -> list[list]:
    """``smofinder-query --server`` against a running ``smofinder serve``: the whole
    process, and the HTTP round trip alone (median of 20, from this process)."""
    import urllib.request

    server = subprocess.Popen([str(bin_dir / "smofinder"), "serve", "--shards", str(shards), "--port", "0",
                               "--library", str(DATA / "cmu")], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                              text=True)
    try:
        url = server.stdout.readline().split()[2]  # "SMoFinder on http://127.0.0.1:PORT — …"
        query = [str(bin_dir / "smofinder-query"), "--server", url, *clip]
        subprocess.run(query, capture_output=True, check=True)  # the server's first query (its warm-up may still run)
        process = _wall(query, runs)
        body = json.dumps({"path": str(Path(clip[0]).resolve()), "start": 100, "end": 340}).encode()
        trips = []
        for _ in range(20):
            t0 = time.perf_counter()
            request = urllib.request.Request(url + "/api/query-file", data=body, method="POST",
                                             headers={"Content-Type": "application/json"})
            with urllib.request.urlopen(request, timeout=60) as response:
                response.read()
            trips.append(time.perf_counter() - t0)
    finally:
        server.terminate()
        server.wait(30)
    return [["smofinder-query --server, the whole process", f"{process:.3f}", "smofinder-query --server URL …"],
            ["… its HTTP round trip alone (POST /api/query-file)", f"{statistics.median(trips):.3f}", "urllib, 20 requests"]]


def run(quick: bool = False) -> None:
    runs = 3 if quick else 5
    bin_dir = Path(sys.executable).parent
    subprocess.run([sys.executable, "-m", "smofinder.warmup", "--aot"], capture_output=True, check=True)
    cmu_shards = scratch("bench-startup-cmu-")
    smofinder.Index.build(DATA / "cmu", cmu_shards, jobs=2).close()
    clip = [str(DATA / "cmu" / "16" / "16_15.amc"), "--frames", "100:340"]
    rows = [
        ["smofinder --help", f"{_wall([str(bin_dir / 'smofinder'), '--help'], runs):.3f}", f"{bin_dir / 'smofinder'} --help"],
        ['python -c "import smofinder"', f"{_wall([sys.executable, '-c', 'import smofinder'], runs):.3f}",
         f'{sys.executable} -c "import smofinder"'],
        ['python -c "import numpy, h5py" (what this machine takes for the two, for scale)',
         f"{_wall([sys.executable, '-c', 'import numpy, h5py'], runs):.3f}", f'{sys.executable} -c "import numpy, h5py"'],
        ["smofinder-query, cold (CMU index)", f"{_wall([str(bin_dir / 'smofinder-query'), '--shards', str(cmu_shards), *clip], runs):.3f}",
         f"smofinder-query --shards CMU {' '.join(clip)}"],
    ]
    phases = [json.loads(subprocess.run([sys.executable, "-c", _PHASES, "--shards", str(cmu_shards), *clip],
                                        capture_output=True, text=True, check=True).stdout) for _ in range(runs)]
    loaded = {p.pop("numba loaded") for p in phases}
    profile = table(["phase of a cold smofinder-query (in the process, after Python's own start)", "seconds (median)"],
                    [[name, f"{statistics.median(p[name] for p in phases):.3f}"] for name in phases[0]])
    profile += ("\n\nThe query ran the ahead-of-time kernels; numba was never loaded." if loaded == {False} else
                "\n\nnumba was loaded by the query: the ahead-of-time kernels are missing or stale (make aot: python -m smofinder.warmup --aot).")
    rows += _served(bin_dir, cmu_shards, clip, runs)
    size = 250_000 if quick else 2_500_000
    grown = scratch("bench-startup-grown-")
    with smofinder.Index.open(cmu_shards) as real:
        build_from_records(_grown_records(real, size), grown, real.shards[0].spec, shard_landmarks=SHARD)
    memory = []
    for name, shards in (("CMU", cmu_shards), (f"grown, {size:,} landmarks", grown)):
        o = _open(shards, runs)
        rows.append([f"open the {name} index", f"{o['seconds']:.3f}",
                     "smofinder.open_index(DIR) in a fresh process, after importing smofinder.service"])
        rows.append(["the same, with the imports (python -c 'import smofinder; smofinder.open_index(DIR)')",
                     f"{o['with imports']:.3f}", "in the same processes"])
        memory.append([name, f"{o['landmarks']:,}", f"{o['bytes'] / 1e6:.1f}", f"{o['rss_mb']:.0f}",
                       f"{o['rss_mb'] * 1e6 / o['bytes']:.1f}x"])
    body = (table(["what", "seconds (median)", "command"], rows) + "\n\n" + profile + "\n\n"
            "Resident memory of a process that has opened the index (Python, numpy and h5py included; opening loads no numba; "
            "the shards are memory-mapped, and their pages count once opening has read them, which checking their "
            "checksums does: they are the page cache's, shared with other readers and reclaimable), "
            "against the shards' bytes on disk:\n\n"
            + table(["index", "landmarks", "shards MB", "RSS MB", "RSS / bytes"], memory))
    append_results("Start-up", body, quick)
