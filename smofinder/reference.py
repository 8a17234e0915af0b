"""The exact reference search (SPEC §7), for measuring the query path.

Subsequence DTW of the clip's every ``step``-th frame against every motion's
every ``step``-th frame (all frames, not landmarks), open begin and open end,
with the frame distance and normalization of the query path (symmetric steps,
diagonal 2, first cell 2, divided by ``n + m``), passage length within
``max_stretch`` of the clip's, and the top ``k`` passages that do not overlap
another of the same motion by more than half.

Because the normalized cost is a ratio, a plain open-begin DP (which
minimizes the sum) would favour short passages; the reference instead runs
one anchored DP per start sample (compiled, no band) and takes, for each
start, the end that minimizes ``cost / (n + m)`` among the allowed lengths:
exact, ``O(starts · n · max_length)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np


@dataclass
class FrameLibrary:
    """All-frame features of a set of motions, sampled every ``step`` frames
    and scaled by ``sqrt(weights)``: ``samples[offsets[i]:offsets[i+1]]`` is
    motion ``i``."""

    names: list[str]
    samples: np.ndarray
    offsets: np.ndarray
    step: int

    @classmethod
    def from_features(cls, names: list[str], features: list[np.ndarray], weights: np.ndarray, step: int = 4):
        sqrt_w = np.sqrt(weights)
        parts = [np.ascontiguousarray(f[::step] * sqrt_w) for f in features]
        offsets = np.concatenate(([0], np.cumsum([len(p) for p in parts])))
        return cls(list(names), np.concatenate(parts), offsets, step)


@dataclass
class ReferenceMatch:
    """A passage of the reference: motion index, 0-based start frame and stop
    frame (exclusive), in frames of the motion, and the normalized cost."""

    motion: int
    start: int
    stop: int
    distance: float


@numba.njit(cache=True, nogil=True)
def _best_per_start(dmat, min_len, max_len, cost, end):
    """For every start column i of ``dmat`` (n, M): the best normalized cost of
    an anchored warping path from (0, i) to (n - 1, j), j - i + 1 in
    [min_len, max_len], and that j."""
    n, m = dmat.shape
    width = max_len
    prev = np.empty(width)
    cur = np.empty(width)
    for i in range(m):
        cost[i] = np.inf
        end[i] = -1
        w = min(width, m - i)
        if w < min_len:
            continue
        # row 0: only horizontal steps after the first cell
        prev[0] = 2.0 * dmat[0, i]
        for c in range(1, w):
            prev[c] = prev[c - 1] + dmat[0, i + c]
        for r in range(1, n):
            cur[0] = prev[0] + dmat[r, i]
            for c in range(1, w):
                d = dmat[r, i + c]
                best = prev[c] + d
                if cur[c - 1] + d < best:
                    best = cur[c - 1] + d
                if prev[c - 1] + 2.0 * d < best:
                    best = prev[c - 1] + 2.0 * d
                cur[c] = best
            prev, cur = cur, prev
        for c in range(min_len - 1, w):
            value = prev[c] / (n + c + 1)
            if value < cost[i]:
                cost[i] = value
                end[i] = i + c


def reference_search(library: FrameLibrary, clip: np.ndarray, weights: np.ndarray, k: int = 10,
                     max_stretch: float = 2.0, exclude: set[int] | None = None) -> list[ReferenceMatch]:
    """The exact top ``k`` passages of ``library`` for a clip's features ``(n_frames, D)``."""
    q = np.ascontiguousarray(clip[::library.step] * np.sqrt(weights))
    n = len(q)
    min_len = max(1, int(np.ceil(n / max_stretch)))
    max_len = max(min_len, int(np.floor(n * max_stretch)))
    found = []
    for i in range(len(library.names)):
        if exclude and i in exclude:
            continue
        x = library.samples[library.offsets[i]:library.offsets[i + 1]]
        if len(x) < min_len:
            continue
        sq = (q * q).sum(1)[:, None] + (x * x).sum(1)[None, :] - 2.0 * q @ x.T
        dmat = np.sqrt(np.maximum(sq, 0.0))
        cost, end = np.empty(len(x)), np.empty(len(x), dtype=np.int64)
        _best_per_start(dmat, min_len, max_len, cost, end)
        ok = np.flatnonzero(np.isfinite(cost))
        found.append((np.full(len(ok), i), ok, end[ok], cost[ok]))
    if not found:
        return []
    motion, start, stop, cost = (np.concatenate(col) for col in zip(*found))
    matches: list[ReferenceMatch] = []
    taken: dict[int, list[tuple[int, int]]] = {}
    step = library.step
    for j in np.argsort(cost, kind="stable"):
        mot, a, b = int(motion[j]), int(start[j]) * step, (int(stop[j]) + 1) * step
        if any(min(b, y) - max(a, x) > min(b - a, y - x) / 2 for x, y in taken.get(mot, [])):
            continue
        taken.setdefault(mot, []).append((a, b))
        matches.append(ReferenceMatch(mot, a, b, float(cost[j])))
        if len(matches) == k:
            break
    return matches
