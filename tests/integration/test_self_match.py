"""A clip cut from an indexed CMU motion comes back first, as itself: its own
motion at rank 1, its boundaries within 4 frames of the clip's, at a distance
below 0.002 (issue 15; the figures over 50 clips are in bench/RESULTS.md,
``make bench BENCH=cmu``).  Seeded clips of 1–4 s from the shared set."""
from __future__ import annotations

import numpy as np
import pytest

TOLERANCE = 4  # frames


@pytest.mark.parametrize("seed", range(6))
def test_the_clip_s_own_passage_comes_first_with_its_own_boundaries(cmu_index, seed):
    motions = [m for m in cmu_index.motions() if m["n_frames"] > 4 * 120 + 2]
    rng = np.random.default_rng(seed)
    m = motions[int(rng.integers(len(motions)))]
    length = int(rng.integers(120, 4 * 120 + 1))
    start = m["first_frame"] + int(rng.integers(0, m["n_frames"] - length + 1))
    end = start + length - 1
    matches = cmu_index.query(m["path"], start, end, k=10)
    top = matches[0]
    assert top.motion_id == m["id"], (m["name"], start, end, matches[:3])
    assert abs(top.start - start) <= TOLERANCE and abs(top.end - end) <= TOLERANCE, (top, start, end)
    assert top.distance < 0.002, top
    # no other result lies on the clip's own frames
    assert not [x for x in matches[1:] if x.motion_id == m["id"] and x.start <= end and x.end >= start]
