"""The exact reference search against a brute force over every (start, end)."""
from __future__ import annotations

import numpy as np
import pytest

from smofinder.query.reference import FrameLibrary, reference_search
from tests.oracles import naive


@pytest.mark.parametrize("penalty", (0.0, 0.2))
def test_reference_equals_brute_force_over_all_subsequences(penalty):
    rng = np.random.default_rng(5)
    w = np.full(3, 1 / 3)
    motions = [np.cumsum(rng.normal(size=(n, 3)), 0) * 0.2 for n in (40, 55, 23)]
    clip = motions[1][12:28] + rng.normal(scale=0.01, size=(16, 3))
    lib = FrameLibrary.from_features(["a", "b", "c"], motions, w, step=1)
    got = reference_search(lib, clip, w, k=1, warp_penalty=penalty)
    q = clip * np.sqrt(w)
    best = (np.inf, None)
    for i, m in enumerate(motions):
        x = m * np.sqrt(w)
        for s in range(len(x)):
            for e in range(s, len(x)):
                length = e - s + 1
                if 8 <= length <= 32:
                    c = naive.dtw(q, x[s:e + 1], penalty)
                    if c < best[0]:
                        best = (c, (i, s, e + 1))
    assert got[0].distance == pytest.approx(best[0], rel=1e-9)
    assert (got[0].motion, got[0].start, got[0].stop) == best[1]


def test_reference_results_do_not_overlap_and_respect_exclude():
    rng = np.random.default_rng(6)
    w = np.full(2, 0.5)
    motion = np.cumsum(rng.normal(size=(400, 2)), 0) * 0.1
    lib = FrameLibrary.from_features(["m", "n"], [motion, motion[::-1].copy()], w, step=2)
    got = reference_search(lib, motion[100:160], w, k=6, warp_penalty=0.0)
    assert got[0].motion == 0 and abs(got[0].start - 100) <= 2 and got[0].distance < 1e-6
    for i, a in enumerate(got):
        for b in got[i + 1:]:
            if a.motion == b.motion:
                assert min(a.stop, b.stop) - max(a.start, b.start) <= min(a.stop - a.start, b.stop - b.start) / 2
    assert all(m.motion == 1 for m in reference_search(lib, motion[100:160], w, k=3, exclude={0}, warp_penalty=0.0))
