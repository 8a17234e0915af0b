"""Choosing the results: the ``k`` cheapest passages, no two of one motion
overlapping by more than half of the shorter (the overlap rule, defined once
here: :func:`overlap_excess`; the exact reference and the benchmarks use it too).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import NamedTuple

import numpy as np

from smofinder.core.compiled import njit


@dataclass
class Match:
    """One result passage: ``start``/``end`` are the motion file's frame
    numbers (1-based, inclusive; a BVH file's rows); ``distance`` the
    normalized DTW cost."""

    rank: int
    motion: str
    path: str
    start: int
    end: int
    distance: float
    fps: float
    motion_id: int

    @property
    def n_frames(self) -> int:
        return self.end - self.start + 1

    @property
    def seconds(self) -> tuple[float, float]:
        """Start and end time in seconds from the motion's first frame."""
        return ((self.start - 1) / self.fps, self.end / self.fps)

    def to_dict(self) -> dict:
        return asdict(self)


class Source(NamedTuple):
    """Where the clip itself lies in the index: ``shard`` (position in the
    query's shard list), ``motion`` (row of its motion table) and frames
    ``start`` … ``stop`` (0-based, stop exclusive).  Of the passages of that
    motion, only one may overlap these frames at all: the cheapest, the
    self-match."""

    shard: int
    motion: int
    start: int
    stop: int


def overlap_excess(a: tuple[int, int], b: tuple[int, int]) -> float:
    """How many frames more than half of the shorter two passages share
    (``(start, stop)``, stop exclusive): above 0 they overlap by more than
    half of the shorter, and the dearer of the two is not a result of its own."""
    return min(a[1], b[1]) - max(a[0], b[0]) - min(a[1] - a[0], b[1] - b[0]) / 2


@dataclass
class Passages:
    """Scored passages of one shard, as :func:`greedy` reads them: ``motion``
    row, ``start``/``stop`` frames (0-based, stop exclusive), ``cost``."""

    motion: np.ndarray
    start: np.ndarray
    stop: np.ndarray
    cost: np.ndarray


def select(shards: list, scored: list, k: int, per_motion: int | None = None,
           source: Source | None = None) -> list[Match]:
    """The k best passages of ``scored`` (one :class:`Passages` or anchors
    per shard) by the rules of :func:`greedy`, as :class:`Match` es."""
    matches = []
    for i, r, cost in greedy(scored, k, per_motion=per_motion, source=source):
        sh, a = shards[i], scored[i]
        mot, start, stop = int(a.motion[r]), int(a.start[r]), int(a.stop[r])
        first = int(sh.motions["first_frame"][mot])
        matches.append(Match(
            rank=len(matches) + 1, motion=str(sh.motions["name"][mot]), path=str(sh.motions["path"][mot]),
            start=first + start, end=first + stop - 1, distance=cost,
            fps=float(sh.motions["fps"][mot]), motion_id=int(sh.motions["id"][mot]),
        ))
    return matches


def greedy(anchors: list, k: int, below: float = np.inf, per_motion: int | None = None,
           source: Source | None = None) -> list[tuple[int, int, float]]:
    """``(shard, anchor, cost)`` of the k best scored passages, cheapest first,
    skipping any that overlaps a cheaper one of its motion by more than half
    of the shorter, any beyond the first ``per_motion`` of its motion, and
    any but the first that overlaps the clip's own frames (``source``)
    (of the passages costing less than ``below``: the others cannot be among
    the k best, nor keep one of those out)."""
    scored = [np.flatnonzero(a.cost < below) for a in anchors]
    shard_of = np.concatenate([np.full(len(r), i, np.int64) for i, r in enumerate(scored)])
    row_of = np.concatenate(scored)
    cost = np.concatenate([a.cost[r] for a, r in zip(anchors, scored)])
    motion, start, stop = (np.concatenate([np.asarray(getattr(a, f))[r] for a, r in zip(anchors, scored)]).astype(np.int64)
                           for f in ("motion", "start", "stop"))
    own = (-1, -1, 0, 0) if source is None else (source.shard, source.motion, source.start, source.stop)
    chosen = np.empty(k, np.int64)
    count = _greedy(np.argsort(cost, kind="stable"), shard_of, motion, start, stop, k,
                    0 if per_motion is None else per_motion, *own, chosen)
    return [(int(shard_of[j]), int(row_of[j]), float(cost[j])) for j in chosen[:count]]


@njit(cache=True, nogil=True)
def _greedy(order, shard, motion, start, stop, k, per_motion, own_shard, own_motion, own_start, own_stop, chosen):
    """:func:`greedy`'s loop: passages in ``order``, the chosen ones' indices
    into ``chosen``; returns how many (``per_motion`` 0: no cap; ``own_shard``
    −1: no clip frames).  The overlap rule is :func:`overlap_excess`, written
    out (``tests/unit/test_select_unit.py`` holds the two to one rule)."""
    count, own_taken = 0, False
    for j in order:
        x, y = start[j], stop[j]
        same, overlaps = 0, False
        for c in range(count):
            i = chosen[c]
            if shard[i] == shard[j] and motion[i] == motion[j]:
                same += 1
                a, b = start[i], stop[i]
                if min(y, b) - max(x, a) - min(y - x, b - a) / 2 > 0:
                    overlaps = True
                    break
        if overlaps or (per_motion > 0 and same >= per_motion):
            continue
        if shard[j] == own_shard and motion[j] == own_motion and min(y, own_stop) > max(x, own_start):
            if own_taken:  # on the clip's own frames: only the first
                continue
            own_taken = True
        chosen[count] = j
        count += 1
        if count == k:
            break
    return count
