"""Dynamic time warping of feature sequences (SPEC §7 step 4).

Sequences are ``(n, D)`` arrays already multiplied by ``sqrt(weights)``, so
the frame distance is plain L2.  The cost is the symmetric step pattern —
diagonal steps weigh 2, horizontal and vertical steps 1, the first cell 2 —
divided by ``n + m``: every warping path then has total weight ``n + m``, so
the cost is a weighted mean of frame distances and passages of different
lengths compare fairly.

* :func:`dtw_exact` — exact DTW in a slanted Sakoe–Chiba band (compiled with
  numba); ``band`` is the radius as a fraction of the longer sequence.
* :func:`dtw_fast` — FastDTW (package ``fastdtw``), the paper's choice; its
  path is re-scored with the same step weights and normalization.
* :func:`dtw_batch` — exact DTW of one query against many passages given as
  row indices into one array of frames, with the query-to-frame distances
  computed once per distinct frame; releases the GIL, so a thread pool runs
  batches in parallel.
"""
from __future__ import annotations

import math

import numba
import numpy as np

DTW_KINDS = ("exact", "fastdtw")


@numba.njit(cache=True, nogil=True)
def _band_radius(n: int, m: int, band: float) -> float:
    # Never narrower than what keeps the two corners connected.
    if n == 1:
        return float(m)
    slope = (m - 1) / (n - 1) if n > 1 else 0.0
    return max(band * max(n, m), slope / 2.0 + 0.5, 1.0)


@numba.njit(cache=True, nogil=True)
def _distances(a: np.ndarray, b: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """L2 distances of every row of ``a`` to every ``b[rows]``: ``(n, len(rows))``."""
    out = np.empty((a.shape[0], rows.shape[0]))
    for i in range(a.shape[0]):
        for j in range(rows.shape[0]):
            s = 0.0
            for k in range(a.shape[1]):
                diff = a[i, k] - b[rows[j], k]
                s += diff * diff
            out[i, j] = math.sqrt(s)
    return out


@numba.njit(cache=True, nogil=True)
def _dtw_table(dist: np.ndarray, cols: np.ndarray, band: float) -> float:
    """Banded symmetric DTW of a query against a passage whose frame distances
    are ``dist[i, cols[j]]``, normalized by n + m."""
    n, m = dist.shape[0], cols.shape[0]
    if n == 0 or m == 0:
        return np.inf
    r = _band_radius(n, m, band)
    slope = (m - 1) / (n - 1) if n > 1 else 0.0
    prev = np.full(m, np.inf)
    cur = np.full(m, np.inf)
    prev_lo, prev_hi = 0, -1
    for i in range(n):
        centre = i * slope
        lo = max(0, int(math.ceil(centre - r)))
        hi = min(m - 1, int(math.floor(centre + r)))
        for j in range(lo, hi + 1):
            d = dist[i, cols[j]]
            if i == 0 and j == 0:
                cur[j] = 2.0 * d
                continue
            best = np.inf
            if j > lo and cur[j - 1] + d < best:  # horizontal
                best = cur[j - 1] + d
            if i > 0:
                if prev_lo <= j <= prev_hi and prev[j] + d < best:  # vertical
                    best = prev[j] + d
                if j > 0 and prev_lo <= j - 1 <= prev_hi and prev[j - 1] + 2.0 * d < best:  # diagonal
                    best = prev[j - 1] + 2.0 * d
            cur[j] = best
        prev, cur = cur, prev
        prev_lo, prev_hi = lo, hi
    return prev[m - 1] / (n + m)


def dtw_exact(a: np.ndarray, b: np.ndarray, band: float = 0.25) -> float:
    """Exact banded DTW cost of ``a`` ``(n, D)`` and ``b`` ``(m, D)``."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    cols = np.arange(len(b))
    return float(_dtw_table(_distances(a, b, cols), cols, float(band)))


@numba.njit(cache=True, nogil=True)
def _dtw_batch(a, frames, unique, cols, offsets, band, out):
    dist = _distances(a, frames, unique)
    for c in range(offsets.shape[0] - 1):
        out[c] = _dtw_table(dist, cols[offsets[c]:offsets[c + 1]], band)


def dtw_batch(a: np.ndarray, frames: np.ndarray, rows: np.ndarray, offsets: np.ndarray, band: float = 0.25) -> np.ndarray:
    """Exact DTW of ``a`` ``(n, D)`` against passages ``frames[rows[offsets[c]:offsets[c+1]]]``
    for every candidate ``c``: ``(len(offsets) - 1,)`` costs.

    Passages of one query share most of their frames (landmarks), so the
    distances of the query's frames to each distinct frame are computed once."""
    out = np.empty(len(offsets) - 1)
    unique, cols = np.unique(np.asarray(rows, dtype=np.int64), return_inverse=True)
    _dtw_batch(np.ascontiguousarray(a, dtype=np.float64), np.ascontiguousarray(frames), unique,
               cols.astype(np.int64).reshape(-1), np.ascontiguousarray(offsets, dtype=np.int64), float(band), out)
    return out


def dtw_fast(a: np.ndarray, b: np.ndarray, radius: int = 1) -> float:
    """FastDTW cost of ``a`` and ``b``, its path re-scored with the symmetric
    step weights and divided by ``n + m``."""
    from fastdtw import fastdtw

    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if len(a) == 0 or len(b) == 0:
        return math.inf
    _, path = fastdtw(a, b, radius=radius, dist=lambda x, y: float(np.sqrt(np.dot(x - y, x - y))))
    path = np.asarray(path)
    d = np.sqrt(((a[path[:, 0]] - b[path[:, 1]]) ** 2).sum(axis=1))
    steps = np.diff(path, axis=0)
    weight = np.concatenate(([2.0], np.where((steps == 1).all(axis=1), 2.0, 1.0)))
    return float((weight * d).sum() / (len(a) + len(b)))


@numba.njit(cache=True, nogil=True)
def _dtw_path(a, b, band):
    n, m = a.shape[0], b.shape[0]
    r = _band_radius(n, m, band)
    slope = (m - 1) / (n - 1) if n > 1 else 0.0
    d = _distances(a, b, np.arange(m))
    acc = np.full((n, m), np.inf)
    for i in range(n):
        lo = max(0, int(math.ceil(i * slope - r)))
        hi = min(m - 1, int(math.floor(i * slope + r)))
        for j in range(lo, hi + 1):
            if i == 0 and j == 0:
                acc[0, 0] = 2.0 * d[0, 0]
                continue
            best = np.inf
            if j > 0:
                best = min(best, acc[i, j - 1] + d[i, j])
            if i > 0:
                best = min(best, acc[i - 1, j] + d[i, j])
                if j > 0:
                    best = min(best, acc[i - 1, j - 1] + 2.0 * d[i, j])
            acc[i, j] = best
    path = np.empty((n + m, 2), np.int64)
    i, j, count = n - 1, m - 1, 0
    while True:
        path[count, 0], path[count, 1] = i, j
        count += 1
        if i == 0 and j == 0:
            break
        diag = acc[i - 1, j - 1] + 2.0 * d[i, j] if i > 0 and j > 0 else np.inf
        up = acc[i - 1, j] + d[i, j] if i > 0 else np.inf
        left = acc[i, j - 1] + d[i, j] if j > 0 else np.inf
        if diag <= up and diag <= left:
            i, j = i - 1, j - 1
        elif up <= left:
            i -= 1
        else:
            j -= 1
    return path[:count][::-1].copy(), acc[n - 1, m - 1] / (n + m)


def dtw_path(a: np.ndarray, b: np.ndarray, band: float = 0.25) -> tuple[np.ndarray, float]:
    """The warping path of :func:`dtw_exact` and its cost: ``path`` ``(L, 2)``
    holds the matched ``(i, j)`` rows of ``a`` and ``b``, from ``(0, 0)`` to
    ``(n - 1, m - 1)``."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    if len(a) == 0 or len(b) == 0:
        raise ValueError("dtw_path needs two non-empty sequences")
    path, cost = _dtw_path(a, b, float(band))
    return path, float(cost)
