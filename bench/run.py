"""Run the benchmarks: ``python -m bench.run [--quick] [NAME ...]``.

Each benchmark prints its figures and appends them, with machine, date and
commit, to ``bench/RESULTS.md``.  Names: ingest, dtw, search, cmu, hdm05,
query (recall and CPU time of the query path, per data set), memory (a first query's RSS), parse, scale, startup, cross_rig (default: all), fuzz (run only when named: ~40 minutes).  ``--quick`` runs smaller versions of each (for a smoke test).
"""
from __future__ import annotations

import sys
import time

from . import (cmu, cross_rig, dtw_kernels, fuzz, index_search, ingest, parse_speed, quality_hdm05, query_memory,
               query_path, scale, startup)
from .common import DATA

BENCHMARKS = {"ingest": ingest.run, "dtw": dtw_kernels.run, "search": index_search.run,
              "cmu": cmu.run, "hdm05": quality_hdm05.run, "query": query_path.run, "memory": query_memory.run,
              "parse": parse_speed.run,
              "scale": scale.run, "startup": startup.run, "cross_rig": cross_rig.run, "fuzz": fuzz.run}


def main(argv: list[str]) -> int:
    quick = "--quick" in argv
    names = [a for a in argv if not a.startswith("-")] or [n for n in BENCHMARKS if n != "fuzz"]
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        print(f"unknown benchmark(s): {', '.join(unknown)} (choose from {', '.join(BENCHMARKS)})", file=sys.stderr)
        return 2
    if not (DATA / "cmu").is_dir() or not (DATA / "hdm05").is_dir():
        print(f"the benchmarks need the shared data sets in {DATA} (run 'make data')", file=sys.stderr)
        return 2
    for name in names:
        t0 = time.perf_counter()
        BENCHMARKS[name](quick=quick)
        print(f"[{name}: {time.perf_counter() - t0:.0f} s]", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
