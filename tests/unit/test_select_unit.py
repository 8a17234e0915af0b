"""The overlap rule: :func:`overlap_excess` is the one definition; the greedy
selection of the query path writes it out for speed and must agree with it."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from smofinder.query.select import Source, greedy, overlap_excess


def test_overlap_excess_is_more_than_half_of_the_shorter():
    assert overlap_excess((0, 10), (5, 15)) == 0  # half of 10 shared: not more than half
    assert overlap_excess((0, 10), (4, 15)) == 1
    assert overlap_excess((0, 10), (20, 30)) < 0
    assert overlap_excess((0, 100), (10, 12)) == 1  # the short one lies inside the long one
    assert overlap_excess((3, 9), (0, 20)) == overlap_excess((0, 20), (3, 9))


def _naive_greedy(passages: list[tuple[int, int, int, float]], k: int, per_motion: int | None = None,
                  source: Source | None = None) -> list[int]:
    """Indices of the k cheapest passages (motion, start, stop, cost), skipping
    any whose motion has a cheaper chosen one it overlaps by more than half,
    any whose motion has ``per_motion`` chosen already, and any on the clip's
    own frames once one is chosen there."""
    chosen: list[int] = []

    def on_clip(c: int) -> bool:
        m, x, y, _ = passages[c]
        return source is not None and m == source.motion and min(y, source.stop) > max(x, source.start)

    for j in sorted(range(len(passages)), key=lambda j: (passages[j][3], j)):
        m, x, y, _ = passages[j]
        if any(passages[c][0] == m and overlap_excess((x, y), passages[c][1:3]) > 0 for c in chosen):
            continue
        if per_motion is not None and sum(passages[c][0] == m for c in chosen) >= per_motion:
            continue
        if on_clip(j) and any(on_clip(c) for c in chosen):
            continue
        chosen.append(j)
        if len(chosen) == k:
            break
    return chosen


def test_greedy_selection_follows_the_overlap_rule():
    rng = np.random.default_rng(5)
    for _ in range(200):
        n = int(rng.integers(1, 40))
        motion = rng.integers(0, 3, n)
        start = rng.integers(0, 100, n)
        stop = start + rng.integers(1, 60, n)
        cost = np.round(rng.random(n), 2)  # ties too
        anchors = [SimpleNamespace(cost=cost, motion=motion, start=start, stop=stop)]
        k = int(rng.integers(1, 8))
        got = [row for _, row, _ in greedy(anchors, k)]
        assert got == _naive_greedy(list(zip(motion, start, stop, cost)), k)


def test_greedy_caps_passages_per_motion_and_keeps_one_on_the_clip():
    rng = np.random.default_rng(7)
    for _ in range(300):
        n = int(rng.integers(1, 40))
        motion = rng.integers(0, 3, n)
        start = rng.integers(0, 100, n)
        stop = start + rng.integers(1, 60, n)
        cost = np.round(rng.random(n), 2)
        anchors = [SimpleNamespace(cost=cost, motion=motion, start=start, stop=stop)]
        k = int(rng.integers(1, 8))
        per_motion = int(rng.integers(1, 4)) if rng.random() < 0.5 else None
        a = int(rng.integers(0, 100))
        source = Source(0, int(rng.integers(0, 3)), a, a + int(rng.integers(1, 50))) if rng.random() < 0.7 else None
        got = [row for _, row, _ in greedy(anchors, k, per_motion=per_motion, source=source)]
        assert got == _naive_greedy(list(zip(motion, start, stop, cost)), k, per_motion, source)
