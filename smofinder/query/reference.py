"""The exact reference search (SPEC §7), for measuring the query path.

Subsequence DTW of the clip's every ``step``-th frame against every motion's
every ``step``-th frame (all frames, not landmarks), open begin and open end,
with the frame distance and normalization of the query path (symmetric steps,
diagonal 2, first cell 2, a penalty per horizontal or vertical step, divided
by ``n + m``: :mod:`smofinder.query.dtw`), passage length within
``max_stretch`` of the clip's, and the top ``k`` passages that do not overlap
another of the same motion by more than half.

Because the normalized cost is a ratio, a plain open-begin DP (which
minimizes the sum) would favour short passages; the reference instead runs
one anchored open-end DP per start sample (no band) and takes, for each
start, the end that minimizes ``cost / (n + m)`` among the allowed lengths:
exact, ``O(starts · n · max_length)`` at worst.  It is made as fast as it
can be without changing an answer, in the manner of the UCR suite: the
distances and the DP are compiled
(:class:`smofinder.query.dtw.DistanceTable`, the query path's kernel), and once
``k`` passages are known every start is abandoned as soon as lower bounds
show it cannot beat the ``k``-th.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from smofinder.query.dtw import DistanceTable
from smofinder.query.select import overlap_excess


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


def reference_search(library: FrameLibrary, clip: np.ndarray, weights: np.ndarray, k: int = 10,
                     max_stretch: float = 2.0, exclude: set[int] | None = None, *,
                     warp_penalty: float) -> list[ReferenceMatch]:
    """The exact top ``k`` passages of ``library`` for a clip's features ``(n_frames, D)``
    (``warp_penalty``: DTW's per horizontal or vertical step, asked for so that no caller
    measures the query path against another cost by leaving it out; the query
    path's is the feature's :data:`~smofinder.core.constants.WARP_PENALTIES`)."""
    q = np.ascontiguousarray(clip[::library.step] * np.sqrt(weights))
    n = len(q)
    min_len = max(1, math.ceil(n / max_stretch))
    max_len = max(min_len, math.floor(n * max_stretch))
    motions = [i for i in range(len(library.names)) if not (exclude and i in exclude)
               and library.offsets[i + 1] - library.offsets[i] >= min_len]
    tables = {i: DistanceTable.between(q, library.samples, np.arange(library.offsets[i], library.offsets[i + 1]))
              for i in motions}
    chosen: dict[int, list[ReferenceMatch]] = {}  # each motion's own best, non-overlapping
    matches: list[ReferenceMatch] = []
    # A first pass over each motion's most promising starts (nearest to the
    # clip's first frame) finds a k-th cost to abandon against; the second
    # pass scores every start.
    for seeds in (_SEEDS, None):
        for i in motions:
            table = tables[i]
            starts = np.arange(table.dist.shape[1] - min_len + 1)
            if seeds is not None:
                starts = starts[np.argsort(table.dist[0, starts], kind="stable")[:seeds]]
            width = np.minimum(max_len, table.dist.shape[1] - starts)
            offsets = np.concatenate(([0], np.cumsum(width)))
            cols = np.arange(offsets[-1]) - np.repeat(offsets[:-1] - starts, width)
            limit = matches[-1].distance if len(matches) == k else np.inf
            cost, end = table.open_end(cols, offsets, min_len, limit, warp_penalty)
            ok = np.flatnonzero(np.isfinite(cost))
            found = [ReferenceMatch(i, int(s) * library.step, (int(e) + 1) * library.step, float(c))
                     for s, e, c in zip(starts[ok], starts[ok] + end[ok], cost[ok])]
            chosen[i] = _non_overlapping(chosen.get(i, []) + found, k)
            matches = sorted((m for ms in chosen.values() for m in ms), key=lambda m: m.distance)[:k]
    return matches


def _non_overlapping(found: list[ReferenceMatch], k: int) -> list[ReferenceMatch]:
    """Of one motion's passages, the best up to ``k`` (by cost, the earlier on
    ties) that overlap no better one by more than half of the shorter.  The
    overlap rule is within a motion, so the ``k`` best over all motions are
    the ``k`` best of these lists merged."""
    taken: list[ReferenceMatch] = []
    for m in sorted(found, key=lambda m: (m.distance, m.start)):
        if not any(overlap_excess((m.start, m.stop), (t.start, t.stop)) > 0 for t in taken):
            taken.append(m)
            if len(taken) == k:
                break
    return taken


_SEEDS = 4  # starts per motion in the first pass
