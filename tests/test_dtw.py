"""DTW kernels against the plain O(nm) reference of tests/naive.py."""
from __future__ import annotations

import numpy as np
import pytest

from smofinder.dtw import dtw_batch, dtw_exact, dtw_fast
from tests import naive


def _walk(rng, n, d=5):
    return np.cumsum(rng.normal(size=(n, d)), axis=0) * 0.1


@pytest.mark.parametrize("n, m", [(1, 1), (1, 7), (7, 1), (10, 10), (13, 29), (40, 22), (2, 50)])
def test_exact_equals_naive_with_a_wide_band(n, m):
    rng = np.random.default_rng(n * 100 + m)
    a, b = _walk(rng, n), _walk(rng, m)
    assert dtw_exact(a, b, band=10.0) == pytest.approx(naive.dtw(a, b), rel=1e-12)


def test_band_only_ever_raises_the_cost_and_is_finite():
    rng = np.random.default_rng(1)
    for _ in range(20):
        n, m = rng.integers(2, 60, size=2)
        if max(n, m) > 2 * min(n, m):
            continue
        a, b = _walk(rng, n), _walk(rng, m)
        full = naive.dtw(a, b)
        for band in (0.0, 0.05, 0.25):
            cost = dtw_exact(a, b, band)
            assert np.isfinite(cost) and cost >= full - 1e-12


def test_identity_and_time_warp():
    rng = np.random.default_rng(2)
    a = _walk(rng, 30)
    assert dtw_exact(a, a) == 0.0
    slow = np.repeat(a, 2, axis=0)  # the same motion at half speed costs nothing
    assert dtw_exact(a, slow, 0.5) == pytest.approx(0.0, abs=1e-12)
    still = np.zeros((30, 5))
    assert dtw_exact(still, still[:17] + 1.0) == pytest.approx(np.sqrt(5.0))  # the mean frame distance


def test_fastdtw_is_a_valid_path():
    """FastDTW's path is a warping path, so its re-scored cost is never below the optimum."""
    rng = np.random.default_rng(3)
    for _ in range(10):
        a, b = _walk(rng, int(rng.integers(5, 40))), _walk(rng, int(rng.integers(5, 40)))
        assert dtw_fast(a, b) >= naive.dtw(a, b) - 1e-12
    a = _walk(rng, 25)
    assert dtw_fast(a, a) == 0.0


def test_batch_equals_one_by_one():
    rng = np.random.default_rng(4)
    frames = _walk(rng, 300).astype(np.float32)
    q = _walk(rng, 20)
    rows = [np.arange(s, s + ln) for s, ln in [(0, 20), (50, 35), (100, 12), (290, 10)]]
    offsets = np.concatenate(([0], np.cumsum([len(r) for r in rows])))
    got = dtw_batch(q, frames, np.concatenate(rows), offsets, 0.25)
    want = [dtw_exact(q, frames[r].astype(np.float64), 0.25) for r in rows]
    np.testing.assert_allclose(got, want, rtol=1e-12)
