"""The frame distance (SPEC §4): ``d(x, y) = sqrt(Σ_k w_k (x_k − y_k)²)``,
the chain-weighted L2 of two feature vectors — the one formula of every
distance in SMoFinder, here in its three forms.

Inside the M-tree and DTW, features are multiplied by ``sqrt(w)`` first, so
the distance there is plain L2 (``w = 1``).  Two rounding contracts:

* **exact** — the sum in numpy's pairwise order (for fewer than 128 terms:
  eight interleaved partial sums, combined pairwise, then the rest one by
  one), so compiled and numpy code give the same bits: :func:`distance`
  (numpy) and :func:`sq_distance` (compiled, inlined into the segmentation
  and the M-tree).  Landmarks, M-tree radii and search results depend on
  these bits, so they are stable across code paths.
* **fast** — :func:`frame_distances`, a table of distances for DTW, summed
  with ``fastmath`` (vectorized; the last bit may differ).  DTW costs are
  rankings of sums of many such distances.
* **table** — :func:`distance_table`, the same table through one matrix
  product, ``sqrt(‖x‖² + ‖y‖² − 2 x·y)``: several times faster on the query
  path's large tables, but the expansion cancels where ``x ≈ y``, so a
  distance may be off by about ``1e-8 · ‖x‖`` (never below 0).  For the first
  stage's ranking only; reported distances come from the other two.
"""
from __future__ import annotations

import math

import numpy as np

from smofinder.core.compiled import njit


def distance(x: np.ndarray, y: np.ndarray, weights: np.ndarray | float) -> np.ndarray:
    """Chain-weighted L2 ``sqrt(Σ w (x − y)²)`` over the last axis (broadcasts)."""
    diff = np.asarray(x, dtype=np.float64) - np.asarray(y, dtype=np.float64)
    return np.sqrt(np.sum(weights * diff * diff, axis=-1))


@njit(cache=True, nogil=True, inline="always")
def sq_distance(x, y, w):
    """``Σ_k w_k (x_k − y_k)²`` in float64 for rows ``x``, ``y`` ``(D,)`` (any
    float type) and weights ``w`` ``(D,)``, summed as numpy sums fewer than 128
    values (the exact contract: bit for bit ``distance(x, y, w) ** 2`` before the root)."""
    d = w.shape[0]
    r0 = r1 = r2 = r3 = r4 = r5 = r6 = r7 = 0.0
    for block in range(d // 8):
        j = 8 * block
        x0 = np.float64(x[j]) - y[j]
        x1 = np.float64(x[j + 1]) - y[j + 1]
        x2 = np.float64(x[j + 2]) - y[j + 2]
        x3 = np.float64(x[j + 3]) - y[j + 3]
        x4 = np.float64(x[j + 4]) - y[j + 4]
        x5 = np.float64(x[j + 5]) - y[j + 5]
        x6 = np.float64(x[j + 6]) - y[j + 6]
        x7 = np.float64(x[j + 7]) - y[j + 7]
        r0 += w[j] * x0 * x0
        r1 += w[j + 1] * x1 * x1
        r2 += w[j + 2] * x2 * x2
        r3 += w[j + 3] * x3 * x3
        r4 += w[j + 4] * x4 * x4
        r5 += w[j + 5] * x5 * x5
        r6 += w[j + 6] * x6 * x6
        r7 += w[j + 7] * x7 * x7
    s = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    for j in range(d - d % 8, d):
        e = np.float64(x[j]) - y[j]
        s += w[j] * e * e
    return s


#: Most terms :func:`sq_distance` sums in numpy's order (numpy's pairwise block).
EXACT_TERMS = 128


@njit(cache=True, nogil=True, fastmath=True, inline="always")
def _column(a: np.ndarray, y: np.ndarray, out: np.ndarray, j: int) -> None:
    """``out[:, j]``: the L2 distances of every row of ``a`` ``(n, D)`` to ``y``
    ``(D,)`` float64, four rows of ``a`` summed against it at a time (1.4–2x the
    speed of one at a time on the query path's tables)."""
    n, d = a.shape
    i = 0
    while i + 4 <= n:
        s0 = s1 = s2 = s3 = 0.0
        for k in range(d):
            x = y[k]
            e0 = a[i, k] - x
            e1 = a[i + 1, k] - x
            e2 = a[i + 2, k] - x
            e3 = a[i + 3, k] - x
            s0 += e0 * e0
            s1 += e1 * e1
            s2 += e2 * e2
            s3 += e3 * e3
        out[i, j] = math.sqrt(s0)
        out[i + 1, j] = math.sqrt(s1)
        out[i + 2, j] = math.sqrt(s2)
        out[i + 3, j] = math.sqrt(s3)
        i += 4
    while i < n:
        s = 0.0
        for k in range(d):
            e = a[i, k] - y[k]
            s += e * e
        out[i, j] = math.sqrt(s)
        i += 1


@njit(cache=True, nogil=True, fastmath=True)
def frame_distances(a: np.ndarray, b: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """L2 distances of every row of ``a`` ``(n, D)`` to every ``b[rows]``:
    ``(n, len(rows))`` (the fast contract: each ``b`` row is read once, into
    float64, and summed against the rows of ``a`` by :func:`_column`; the sums
    are vectorized, so they may differ from a left-to-right sum in the last bit)."""
    n, d = a.shape
    out = np.empty((n, rows.shape[0]))
    y = np.empty(d)
    for j in range(rows.shape[0]):
        r = rows[j]
        for k in range(d):
            y[k] = b[r, k]
        _column(a, y, out, j)
    return out


@njit(cache=True, nogil=True, fastmath=True)
def code_distances(a: np.ndarray, codes: np.ndarray, offset: np.ndarray, scale: np.ndarray, owner: np.ndarray,
                   rows: np.ndarray) -> np.ndarray:
    """:func:`frame_distances` of ``a`` ``(n, D)`` to values stored as codes: the
    value of row ``rows[j]`` is ``offset[owner[j]] + scale[owner[j]] · codes[rows[j]]``
    (:meth:`smofinder.index.shard.Samples.take`'s conversion, made here one row
    at a time instead of into a whole array first): ``(n, len(rows))``."""
    n, d = a.shape
    out = np.empty((n, rows.shape[0]))
    y = np.empty(d)
    for j in range(rows.shape[0]):
        r, o = rows[j], owner[j]
        for k in range(d):
            y[k] = offset[o, k] + scale[o, k] * np.float64(codes[r, k])
        _column(a, y, out, j)
    return out


def distance_table(a: np.ndarray, b: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """L2 distances of every row of ``a`` ``(n, D)`` to every ``b[rows]``,
    ``(n, len(rows))`` float64, by one matrix product (the table contract:
    see the module docstring)."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    g = np.asarray(b[rows], dtype=np.float64)
    return _root_of_expansion(a @ g.T, np.einsum("ij,ij->i", a, a), np.einsum("ij,ij->i", g, g))


@njit(cache=True, nogil=True, fastmath=True)
def _root_of_expansion(dot, a_sq, b_sq):
    """``sqrt(max(0, a_sq[i] + b_sq[j] − 2 dot[i, j]))``, in place of ``dot``."""
    for i in range(dot.shape[0]):
        for j in range(dot.shape[1]):
            dot[i, j] = math.sqrt(max(0.0, a_sq[i] + b_sq[j] - 2.0 * dot[i, j]))
    return dot
