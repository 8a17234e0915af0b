"""A query's memory (issue 30, item 3): what opening an index and its first
query add to a process, at the CMU + HDM05 library and at 16 copies of
it (every motion written again under another path, samples and all, into
shards of the default size).  Each figure is from a fresh process: RSS
(``/proc/self/status`` VmRSS) before opening, after opening, after the first
query (which compiles the kernels, or loads them from numba's cache, and reads
what the query needs), and its peak (VmHWM) after the first query.
The runtime's own cost is the first query's growth at one copy.
"""
from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np

import smofinder
from smofinder.pipeline.lifecycle import build_from_records

from .common import DATA, ROOT, append_results, scratch, table

TIMES = 16

_CHILD = r"""
import json, sys, numpy as np
def status(key):
    return next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith(key)) / 1024
import smofinder
from smofinder.query import coordinator  # the query path's modules, imported before the first figure
before = status("VmRSS")
index = smofinder.open_index(sys.argv[1])
opened = status("VmRSS")
clip = np.load(sys.argv[2])
index.query_features(clip, k=10)
first = status("VmRSS")
index.query_features(clip[::-1].copy(), k=10)
print(json.dumps({"before": before, "opened": opened, "first": first, "second": status("VmRSS"),
                  "peak": status("VmHWM"), "bytes": index.stats()["bytes"]}))
"""


def _grown(base, times: int, folder):
    """``base``'s motions ``times`` over (copies under other paths), as a new index in ``folder``."""
    records = [r for sh in base.shards for r in sh.records()]
    copies = [replace(r, name=f"{r.name}_{i}" if i else r.name, path=f"{r.path}.copy{i}" if i else r.path)
              for i in range(times) for r in records]
    build_from_records(copies, folder, base.shards[0].spec)


def _measure(folder, clip_file) -> dict:
    out = subprocess.run([sys.executable, "-c", _CHILD, str(folder), str(clip_file)], capture_output=True, text=True,
                         cwd=ROOT, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def run(quick: bool = False) -> None:
    base_dir = scratch("bench-mem-")
    smofinder.ingest([DATA / "cmu", DATA / "hdm05"], base_dir, jobs=2)
    base = smofinder.open_index(base_dir)
    clip_file = base_dir.parent / f"{base_dir.name}-clip.npy"
    np.save(clip_file, smofinder.features(*_clip_motion(), base.feature)[100:400])  # a 2.5 s clip of 02_01
    rows = []
    for times in (1, 4 if quick else TIMES):
        folder = base_dir if times == 1 else scratch(f"bench-mem-x{times}-")
        if times > 1:
            _grown(base, times, folder)
        m = _measure(folder, clip_file)
        rows.append([f"x{times}", f"{m['bytes'] / 1e6:.0f}", f"{m['opened'] - m['before']:.0f}",
                     f"{m['first'] - m['opened']:.0f}", f"{m['peak'] - m['opened']:.0f}",
                     f"{m['second'] - m['first']:.0f}"])
    base.close()
    body = (" ".join(__doc__.split()) + "\n\n" +
            table(["library", "index MB", "open +MB", "first query +MB", "peak over opened +MB", "second query +MB"],
                  rows))
    append_results("Query memory", body, quick)


def _clip_motion():
    from smofinder.motions.load import load_skeleton
    asf = DATA / "cmu" / "02" / "02.asf"
    sk = load_skeleton(asf)
    return sk, smofinder.read_amc(DATA / "cmu" / "02" / "02_01.amc", sk)


if __name__ == "__main__":
    run(quick="--quick" in sys.argv)
