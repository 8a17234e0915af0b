"""Dynamic time warping of feature sequences (SPEC §7 step 4).

Sequences are ``(n, D)`` arrays already multiplied by ``sqrt(weights)``, so
the frame distance is plain L2.  The cost is the symmetric step pattern —
diagonal steps weigh 2, horizontal and vertical steps 1, the first cell 2 —
divided by ``n + m``: every warping path then has total weight ``n + m``, so
the cost is a weighted mean of frame distances and passages of different
lengths compare fairly.  Every horizontal and vertical step also adds a
``penalty`` (in the units of the frame distance; 0 is the plain pattern),
so that a path pays for each frame it holds while the other sequence moves:
the query path's is the feature's :data:`~smofinder.core.constants.WARP_PENALTIES`.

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

import numpy as np

from smofinder.core.compiled import njit
from smofinder.feature.distance import distance_table, frame_distances



# --- the recurrence, once: every DTW below fills its table with _step -------------------------

@njit(cache=True, nogil=True, inline="always")
def _step(d: float, left: float, up: float, diag: float, penalty: float) -> float:
    """The accumulated cost of a cell of frame distance ``d`` (the symmetric step
    pattern): the cheapest of a horizontal step (``left + d + penalty``), a vertical
    one (``up + d + penalty``) and a diagonal one, which weighs 2 (``diag + 2 d``).
    A path's first cell weighs 2 too (:func:`_first`); a missing neighbour is ``inf``."""
    dp = d + penalty  # summed first, as open_end_passage's hot loop sums it
    return min(min(up + dp, diag + 2.0 * d), left + dp)


@njit(cache=True, nogil=True, inline="always")
def _first(d: float) -> float:
    """The accumulated cost of a path's first cell."""
    return 2.0 * d


@njit(cache=True, nogil=True)
def _band_radius(n: int, m: int, band: float) -> float:
    # Never narrower than what keeps the two corners connected.
    if n == 1:
        return float(m)
    slope = (m - 1) / (n - 1) if n > 1 else 0.0
    return max(band * max(n, m), slope / 2.0 + 0.5, 1.0)


@njit(cache=True, nogil=True, inline="always")
def _band(i: int, n: int, m: int, r: float) -> tuple[int, int]:
    """The columns ``lo … hi`` of row ``i`` inside the slanted band of radius ``r``."""
    centre = i * ((m - 1) / (n - 1) if n > 1 else 0.0)
    return max(0, int(math.ceil(centre - r))), min(m - 1, int(math.floor(centre + r)))


@njit(cache=True, nogil=True)
def _dtw_table(dist: np.ndarray, cols: np.ndarray, band: float, penalty: float) -> float:
    """Banded symmetric DTW of a query against a passage whose frame distances
    are ``dist[i, cols[j]]``, normalized by n + m."""
    n, m = dist.shape[0], cols.shape[0]
    if n == 0 or m == 0:
        return np.inf
    r = _band_radius(n, m, band)
    prev = np.full(m, np.inf)
    cur = np.full(m, np.inf)
    prev_lo, prev_hi = 0, -1
    for i in range(n):
        lo, hi = _band(i, n, m, r)
        for j in range(lo, hi + 1):
            d = dist[i, cols[j]]
            if i == 0 and j == 0:
                cur[j] = _first(d)
                continue
            left = cur[j - 1] if j > lo else np.inf
            up = prev[j] if i > 0 and prev_lo <= j <= prev_hi else np.inf
            diag = prev[j - 1] if i > 0 and j > 0 and prev_lo <= j - 1 <= prev_hi else np.inf
            cur[j] = _step(d, left, up, diag, penalty)
        prev, cur = cur, prev
        prev_lo, prev_hi = lo, hi
    return prev[m - 1] / (n + m)


def dtw_exact(a: np.ndarray, b: np.ndarray, band: float = 0.25, penalty: float = 0.0) -> float:
    """Exact banded DTW cost of ``a`` ``(n, D)`` and ``b`` ``(m, D)``."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    cols = np.arange(len(b))
    return float(_dtw_table(frame_distances(a, b, cols), cols, float(band), float(penalty)))


@njit(cache=True, nogil=True)
def _dtw_batch(a, frames, unique, cols, offsets, band, penalty, out):
    dist = frame_distances(a, frames, unique)
    for c in range(offsets.shape[0] - 1):
        out[c] = _dtw_table(dist, cols[offsets[c]:offsets[c + 1]], band, penalty)


def dtw_batch(a: np.ndarray, frames: np.ndarray, rows: np.ndarray, offsets: np.ndarray, band: float = 0.25,
              penalty: float = 0.0) -> np.ndarray:
    """Exact DTW of ``a`` ``(n, D)`` against passages ``frames[rows[offsets[c]:offsets[c+1]]]``
    for every candidate ``c``: ``(len(offsets) - 1,)`` costs.

    Passages of one query share most of their frames (landmarks), so the
    distances of the query's frames to each distinct frame are computed once."""
    out = np.empty(len(offsets) - 1)
    unique, cols = np.unique(np.asarray(rows, dtype=np.int64), return_inverse=True)
    _dtw_batch(np.ascontiguousarray(a, dtype=np.float64), np.ascontiguousarray(frames), unique,
               cols.astype(np.int64).reshape(-1), np.ascontiguousarray(offsets, dtype=np.int64), float(band),
               float(penalty), out)
    return out


BLOCK = 16  # table columns per block of DistanceTable.block_min


@njit(cache=True, nogil=True)
def _floors(dist):
    """Each column's minimum of a distance table ``(n, U)``, and each row's
    minimum per block of :data:`BLOCK` columns."""
    n, u = dist.shape
    col_min = np.full(u, np.inf)
    block_min = np.full((n, (u + BLOCK - 1) // BLOCK), np.inf)
    for i in range(n):  # along the rows, as the table lies in memory
        for start in range(0, u, BLOCK):
            m = np.inf
            for j in range(start, min(start + BLOCK, u)):
                d = dist[i, j]
                m = min(m, d)
                col_min[j] = min(col_min[j], d)
            block_min[i, start // BLOCK] = m
    return col_min, block_min


@njit(cache=True, nogil=True)
def open_end_passage(dist, cols, min_len: int, row_floor, col_floor, limit: float, prev, cur, penalty: float):
    """Anchored DTW of a query (the rows of ``dist``) against a passage whose
    frame distances are ``dist[i, cols[j]]``, starting at the passage's first
    frame and ending at any ``j ≥ min_len − 1``: the best ``cost / (n + j + 1)``
    and that ``j`` (``(inf, -1)`` if none, or if it cannot be below ``limit``).

    Early abandoning: a path's cost splits into one term per row and one per
    column (the step entering it: a diagonal step's weight 2 is 1 for its row
    and 1 for its column), so once rows ``0 … r − 1`` are done no end ``j``
    can cost less than ``(min_{j' ≤ j} (cum[j'] + G(j', j)) + row_floor[r]) /
    (n + j + 1)``, where ``row_floor[r]`` bounds from below what rows ``r …
    n − 1`` add and ``G(j', j)`` is the sum of ``col_floor`` (each column's
    smallest distance) over columns ``j' + 1 … j``; before row 0 the bound is
    ``(row_floor[0] + G(−1, j)) / (n + j + 1)`` (the ``penalty`` of
    :func:`_step` only adds to a path, so the bounds hold with it).
    ``prev``/``cur``: scratch rows of at least the passage's length."""
    n, w = dist.shape[0], cols.shape[0]
    if w < min_len or n == 0:
        return np.inf, -1
    for r in range(n + 1):
        if limit < np.inf and (r % 4 == 0 or r == n):  # can any end still beat the limit?
            best, hopeless = 0.0 if r == 0 else np.inf, True
            for j in range(w):
                best += col_floor[cols[j]]
                if r > 0 and prev[j] < best:
                    best = prev[j]
                if j >= min_len - 1 and best + row_floor[r] < limit * (n + j + 1):
                    hopeless = False
                    break
            if hopeless:
                return np.inf, -1
        if r == n:
            break
        # The recurrence of _step, written out: this is the query path's hot loop, and
        # the call costs it 5-8 % (measured; tests/test_dtw.py checks it against the oracle).
        # Only the horizontal step waits for this row's previous cell, so it comes last and
        # adds one sum (d + penalty) to the running cell: 1.9x the speed of three branches.
        if r == 0:
            left = _first(dist[0, cols[0]])
            cur[0] = left
            for j in range(1, w):
                left = left + (dist[0, cols[j]] + penalty)
                cur[j] = left
        else:
            left = prev[0] + (dist[r, cols[0]] + penalty)
            cur[0] = left
            for j in range(1, w):
                d = dist[r, cols[j]]
                dp = d + penalty
                left = min(min(prev[j] + dp, prev[j - 1] + 2.0 * d), left + dp)
                cur[j] = left
        prev, cur = cur, prev
    cost, end = np.inf, -1
    for j in range(min_len - 1, w):
        value = prev[j] / (n + j + 1)
        if value < cost:
            cost, end = value, j
    if cost >= limit:
        return np.inf, -1
    return cost, end


@njit(cache=True, nogil=True, inline="always")
def row_floors(block_min, lo, hi, floor):
    """``floor[r]``: the sum over rows ``r …`` of each row's smallest distance
    in the blocks of columns ``lo … hi`` (``floor[n]`` stays 0): what the rows
    from ``r`` on add to any passage within those columns, at least."""
    for r in range(block_min.shape[0] - 1, -1, -1):
        m = np.inf
        for b in range(lo // BLOCK, hi // BLOCK + 1):
            m = min(m, block_min[r, b])
        floor[r] = floor[r + 1] + m


@njit(cache=True, nogil=True)
def _open_end_batch(dist, block_min, cols, offsets, min_len, col_floor, limit, penalty, cost, end):
    n = dist.shape[0]
    longest = 0
    for c in range(offsets.shape[0] - 1):
        longest = max(longest, offsets[c + 1] - offsets[c])
    prev, cur, floor = np.empty(longest), np.empty(longest), np.zeros(n + 1)
    for c in range(offsets.shape[0] - 1):
        passage = cols[offsets[c]:offsets[c + 1]]
        if limit < np.inf and passage.shape[0] > 0:
            row_floors(block_min, passage.min(), passage.max(), floor)
        cost[c], end[c] = open_end_passage(dist, passage, min_len[c], floor, col_floor, limit, prev, cur, penalty)


@njit(cache=True, nogil=True)
def _each_start(dist, block_min, col_floor, starts, stops, width, min_len, limit, run, penalty, backward, cost, end):
    """Open-end DTW (:func:`open_end_passage`) of the passages starting at table
    columns ``starts[i]`` over the next columns, at most ``width`` of them and
    none from ``stops[i]`` on (``backward``: over the columns before, down to
    ``stops[i]``): ``cost[i]``, ``end[i]`` (``inf``, −1 where it cannot
    cost less than its limit).  Start ``i``'s limit is ``limit[i]`` and, where
    ``run[i] ≥ 0``, the cheapest so far of the starts before it of its run (the
    consecutive starts of one ``run`` value), so that of a run only its
    cheapest, the first of equal costs, is finite for sure."""
    n, u = dist.shape
    cols = np.arange(u)
    prev, cur, floor = np.empty(width), np.empty(width), np.zeros(n + 1)
    best = np.inf
    for i in range(starts.shape[0]):
        if i == 0 or run[i] != run[i - 1]:
            best = np.inf
        s = starts[i]
        bound = min(limit[i], best) if run[i] >= 0 else limit[i]
        if backward:
            lo = max(stops[i], s - width + 1)
            passage = cols[lo:s + 1][::-1]
        else:
            lo = s
            passage = cols[s:min(stops[i], s + width)]
        if bound < np.inf and passage.shape[0] > 0:
            row_floors(block_min, lo, lo + passage.shape[0] - 1, floor)
        cost[i], end[i] = open_end_passage(dist, passage, min_len, floor, col_floor, bound, prev, cur, penalty)
        if run[i] >= 0 and cost[i] < best:
            best = cost[i]


class DistanceTable:
    """Distances of a query's frames to a set of frames, ``dist`` ``(n, U)``,
    with what early abandoning needs: ``col_floor``, each column's smallest
    distance ``(U,)``, and ``block_min``, each row's smallest distance in each
    block of :data:`BLOCK` columns ``(n, ⌈U / BLOCK⌉)``."""

    def __init__(self, dist: np.ndarray, floors: tuple[np.ndarray, np.ndarray] | None = None):
        self.dist = np.ascontiguousarray(dist, dtype=np.float64)
        self.col_floor, self.block_min = _floors(self.dist) if floors is None else floors

    @classmethod
    def between(cls, a: np.ndarray, b: np.ndarray, rows: np.ndarray, ranking: bool = False) -> "DistanceTable":
        """The table of every row of ``a`` against every ``b[rows]``; ``ranking``:
        by :func:`~smofinder.feature.distance.distance_table` (faster, up to
        about 1e-8 off where rows nearly coincide)."""
        rows = np.asarray(rows, dtype=np.int64)
        if ranking:
            return cls(distance_table(a, b, rows))
        return cls(frame_distances(np.ascontiguousarray(a, dtype=np.float64), b, rows))

    def reversed(self) -> "DistanceTable":
        """The table of the query's frames in reverse order (for DTW run backwards)."""
        return DistanceTable(self.dist[::-1], (self.col_floor, np.ascontiguousarray(self.block_min[::-1])))

    def open_end(self, cols: np.ndarray, offsets: np.ndarray, min_len: int | np.ndarray,
                 limit: float = np.inf, penalty: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Open-end DTW of passages whose frame ``j`` is column ``cols[offsets[c] + j]``
        of the table, each anchored at its first frame and ending anywhere from
        its ``min_len``-th frame on (``min_len``: one, or one per passage):
        ``(cost, end)``, both ``(len(offsets) − 1,)``, ``end`` the index of the
        passage's last matched frame.  Passages that cannot cost less than
        ``limit`` are abandoned early (cost ``inf``, end −1); this changes no
        cost below ``limit``.  No band: the passage's length bounds the warping;
        ``penalty``: :func:`_step`'s."""
        cost = np.empty(len(offsets) - 1)
        end = np.empty(len(offsets) - 1, dtype=np.int64)
        min_len = np.ascontiguousarray(np.broadcast_to(np.asarray(min_len, dtype=np.int64), cost.shape))
        _open_end_batch(self.dist, self.block_min, np.ascontiguousarray(cols, dtype=np.int64),
                        np.ascontiguousarray(offsets, dtype=np.int64), min_len, self.col_floor,
                        float(limit), float(penalty), cost, end)
        return cost, end

    def best_start(self, starts: np.ndarray, width: int, min_len: int, limit: float = np.inf,
                   stop: int | None = None, penalty: float = 0.0) -> tuple[float, int, int]:
        """Of open-end DTW passages starting at columns ``starts`` (tried in
        order) over the next ``width`` columns at most, none from column
        ``stop`` on (default: the table's end), the cheapest as ``(cost, i, end)``: ``starts[i]`` its first
        column, ``end`` the index of its last matched one; the first in order
        of equal costs; ``(inf, -1, -1)`` if none costs less than ``limit``.
        The same costs as :meth:`open_end` of each, abandoning early against
        the cheapest so far."""
        starts = np.ascontiguousarray(starts, dtype=np.int64)
        cost, end = self.each_start(starts, np.full(len(starts), self.dist.shape[1] if stop is None else int(stop)),
                                    width, min_len, np.full(len(starts), float(limit)), np.zeros(len(starts), np.int64),
                                    penalty)
        i = int(np.argmin(cost)) if len(cost) else -1
        if i < 0 or not np.isfinite(cost[i]):
            return np.inf, -1, -1
        return float(cost[i]), i, int(end[i])

    def each_start(self, starts: np.ndarray, stops: np.ndarray, width: int, min_len: int, limit: np.ndarray,
                   run: np.ndarray, penalty: float = 0.0, backward: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Open-end DTW of the passages starting at columns ``starts[i]``, over the
        next ``width`` columns at most and none from ``stops[i]`` on (``backward``:
        over column ``starts[i]`` and those before it, down to ``stops[i]``), each abandoned
        against ``limit[i]`` and, where ``run[i] ≥ 0``, the cheapest before it in its
        run of equal ``run`` values: ``(cost, end)`` (one compiled call: :func:`_each_start`)."""
        cost, end = np.empty(len(starts)), np.empty(len(starts), np.int64)
        _each_start(self.dist, self.block_min, self.col_floor, np.ascontiguousarray(starts, dtype=np.int64),
                    np.ascontiguousarray(stops, dtype=np.int64), int(width), int(min_len),
                    np.ascontiguousarray(limit, dtype=np.float64), np.ascontiguousarray(run, dtype=np.int64),
                    float(penalty), bool(backward), cost, end)
        return cost, end


def dtw_fast(a: np.ndarray, b: np.ndarray, radius: int = 1, penalty: float = 0.0) -> float:
    """FastDTW cost of ``a`` and ``b``, its path re-scored with the symmetric
    step weights (and ``penalty`` per horizontal or vertical step) and divided by ``n + m``."""
    from fastdtw import fastdtw

    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if len(a) == 0 or len(b) == 0:
        return math.inf
    _, path = fastdtw(a, b, radius=radius, dist=lambda x, y: float(np.sqrt(np.dot(x - y, x - y))))
    path = np.asarray(path)
    d = np.sqrt(((a[path[:, 0]] - b[path[:, 1]]) ** 2).sum(axis=1))
    steps = np.diff(path, axis=0)
    diagonal = np.concatenate(([True], (steps == 1).all(axis=1)))  # the first cell weighs 2, as a diagonal step
    return float(np.where(diagonal, 2.0 * d, d + penalty).sum() / (len(a) + len(b)))


@njit(cache=True, nogil=True)
def _dtw_path(a, b, band, penalty):
    n, m = a.shape[0], b.shape[0]
    r = _band_radius(n, m, band)
    d = frame_distances(a, b, np.arange(m))
    acc = np.full((n, m), np.inf)
    for i in range(n):
        lo, hi = _band(i, n, m, r)
        for j in range(lo, hi + 1):
            if i == 0 and j == 0:
                acc[0, 0] = _first(d[0, 0])
                continue
            acc[i, j] = _step(d[i, j], acc[i, j - 1] if j > 0 else np.inf, acc[i - 1, j] if i > 0 else np.inf,
                              acc[i - 1, j - 1] if i > 0 and j > 0 else np.inf, penalty)
    path = np.empty((n + m, 2), np.int64)
    i, j, count = n - 1, m - 1, 0
    while True:
        path[count, 0], path[count, 1] = i, j
        count += 1
        if i == 0 and j == 0:
            break
        diag = acc[i - 1, j - 1] + 2.0 * d[i, j] if i > 0 and j > 0 else np.inf
        up = acc[i - 1, j] + d[i, j] + penalty if i > 0 else np.inf
        left = acc[i, j - 1] + d[i, j] + penalty if j > 0 else np.inf
        if diag <= up and diag <= left:
            i, j = i - 1, j - 1
        elif up <= left:
            i -= 1
        else:
            j -= 1
    return path[:count][::-1].copy(), acc[n - 1, m - 1] / (n + m)


def dtw_path(a: np.ndarray, b: np.ndarray, band: float = 0.25, penalty: float = 0.0) -> tuple[np.ndarray, float]:
    """The warping path of :func:`dtw_exact` and its cost: ``path`` ``(L, 2)``
    holds the matched ``(i, j)`` rows of ``a`` and ``b``, from ``(0, 0)`` to
    ``(n - 1, m - 1)``."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    if len(a) == 0 or len(b) == 0:
        raise ValueError("dtw_path needs two non-empty sequences")
    path, cost = _dtw_path(a, b, float(band), float(penalty))
    return path, float(cost)
