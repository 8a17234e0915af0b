"""DTW kernels (issue 10, item 8): time per pair and how far FastDTW is from exact.

Pairs are a real CMU clip's features (scaled by sqrt(w)) against another
passage of the same length, at 120, 480 and 1,920 frames.  Kernels: FastDTW
(package ``fastdtw``, radius 1 and 10, its path re-scored as ours), our exact
banded DTW (numba, 25 % band), our exact DTW with an unlimited band, our
open-end DTW of the query path (one start, every end from n/2 to 2n frames
of a passage twice as long, distance table included), and dtaidistance's C
DTW (unnormalized sum of squared steps: timed only).
"""
from __future__ import annotations

import time

import numpy as np

import smofinder
from smofinder.query.dtw import DistanceTable, dtw_exact, dtw_fast

from .common import DATA, append_results, table


def _time(fn, reps: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - t0) / reps


def run(quick: bool = False) -> None:
    from dtaidistance import dtw_ndim

    sk = smofinder.read_asf(DATA / "cmu" / "14" / "14.asf")
    f = smofinder.features(sk, smofinder.read_amc(DATA / "cmu" / "14" / "14_02.amc", sk), "angles28")
    f = f * np.sqrt(smofinder.chain_weights(sk))
    rows = []
    for n in (120, 480) if quick else (120, 480, 1920):
        a, b = np.ascontiguousarray(f[:n]), np.ascontiguousarray(f[2000:2000 + n])
        reps = max(1, 2000 // n)
        exact = dtw_exact(a, b, 0.25)
        full = dtw_exact(a, b, 10.0)
        row = [n]
        for radius in (1, 10):
            cost = dtw_fast(a, b, radius)
            row += [f"{1000 * _time(lambda: dtw_fast(a, b, radius), max(1, reps // 20)):.2f}", f"{cost / full - 1:+.1%}"]
        long = np.ascontiguousarray(f[2000:2000 + 2 * n])

        def open_end():
            table = DistanceTable.between(a, long, np.arange(len(long)))
            return table.open_end(np.arange(len(long)), np.array([0, len(long)]), n // 2)

        row += [f"{1000 * _time(lambda: dtw_exact(a, b, 0.25), reps):.3f}", f"{exact / full - 1:+.1%}",
                f"{1000 * _time(lambda: dtw_exact(a, b, 10.0), reps):.3f}",
                f"{1000 * _time(open_end, reps):.3f}",
                f"{1000 * _time(lambda: dtw_ndim.distance_fast(a, b), reps):.3f}"]
        rows.append(row)
    body = table(["frames", "fastdtw r=1 ms", "vs exact", "fastdtw r=10 ms", "vs exact", "ours, 25 % band ms",
                  "band vs unbanded", "ours, no band ms", "ours, open end n/2–2n ms", "dtaidistance C ms"], rows)
    body += "\n\n'vs exact' is the relative excess of the cost over exact unbanded DTW with the same normalization."
    append_results("DTW kernels", body, quick)


if __name__ == "__main__":
    import sys
    run(quick="--quick" in sys.argv)
