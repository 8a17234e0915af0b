"""DTW kernels against the plain O(nm) reference of tests/naive.py."""
from __future__ import annotations

import numpy as np
import pytest

from smofinder.feature.distance import code_distances, distance_table
from smofinder.query.dtw import DistanceTable, dtw_batch, dtw_exact, dtw_fast, frame_distances
from tests.oracles import naive


def _walk(rng, n, d=5):
    return np.cumsum(rng.normal(size=(n, d)), axis=0) * 0.1


PENALTIES = (0.0, 0.3)  # the plain step pattern, and one that pays for every warping step


@pytest.mark.parametrize("penalty", PENALTIES)
@pytest.mark.parametrize("n, m", [(1, 1), (1, 7), (7, 1), (10, 10), (13, 29), (40, 22), (2, 50)])
def test_exact_equals_naive_with_a_wide_band(n, m, penalty):
    rng = np.random.default_rng(n * 100 + m)
    a, b = _walk(rng, n), _walk(rng, m)
    assert dtw_exact(a, b, 10.0, penalty) == pytest.approx(naive.dtw(a, b, penalty), rel=1e-12)


def test_the_penalty_charges_each_warping_step():
    """A sequence against itself at half speed: the plain pattern matches it
    for nothing, the penalty charges the m − n steps that hold a frame."""
    rng = np.random.default_rng(12)
    a = _walk(rng, 30)
    slow = np.repeat(a, 2, axis=0)
    assert dtw_exact(a, slow, 0.5, 0.3) == pytest.approx(0.3 * 30 / 90, rel=1e-12)
    assert dtw_exact(a, a, 0.25, 0.3) == 0.0  # the diagonal pays none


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


@pytest.mark.parametrize("penalty", PENALTIES)
def test_fastdtw_is_a_valid_path(penalty):
    """FastDTW's path is a warping path, so its re-scored cost is never below the optimum."""
    rng = np.random.default_rng(3)
    for _ in range(10):
        a, b = _walk(rng, int(rng.integers(5, 40))), _walk(rng, int(rng.integers(5, 40)))
        assert dtw_fast(a, b, 1, penalty) >= naive.dtw(a, b, penalty) - 1e-12
    a = _walk(rng, 25)
    assert dtw_fast(a, a) == 0.0


@pytest.mark.parametrize("penalty", PENALTIES)
def test_batch_equals_one_by_one(penalty):
    rng = np.random.default_rng(4)
    frames = _walk(rng, 300).astype(np.float32)
    q = _walk(rng, 20)
    rows = [np.arange(s, s + ln) for s, ln in [(0, 20), (50, 35), (100, 12), (290, 10)]]
    offsets = np.concatenate(([0], np.cumsum([len(r) for r in rows])))
    got = dtw_batch(q, frames, np.concatenate(rows), offsets, 0.25, penalty)
    want = [dtw_exact(q, frames[r].astype(np.float64), 0.25, penalty) for r in rows]
    np.testing.assert_allclose(got, want, rtol=1e-12)


def _passages(rng, frames: int, count: int, longest: int):
    starts = rng.integers(0, frames - 2, size=count)
    lengths = np.minimum(rng.integers(1, longest + 1, size=count), frames - starts)
    rows = [np.arange(s, s + ln) for s, ln in zip(starts, lengths)]
    return rows, np.concatenate(([0], np.cumsum(lengths)))


@pytest.mark.slow  # make test (not test-fast): seconds of work
@pytest.mark.parametrize("penalty", PENALTIES)
def test_open_end_equals_the_best_of_every_end(penalty):
    rng = np.random.default_rng(5)
    frames, q = _walk(rng, 200), _walk(rng, 12)
    rows, offsets = _passages(rng, 200, 25, 30)
    table = DistanceTable(frame_distances(q, frames, np.arange(200)))
    cost, end = table.open_end(np.concatenate(rows), offsets, 6, penalty=penalty)
    for r, c, e in zip(rows, cost, end):
        want = naive.dtw_open_end(q, frames[r], 6, penalty)
        if len(r) < 6:
            assert c == np.inf and e == -1
        else:
            assert c == pytest.approx(want[0], rel=1e-12) and e == want[1]
    fixed, _ = table.open_end(np.concatenate(rows), offsets, np.diff(offsets), penalty=penalty)  # the whole passage
    np.testing.assert_allclose(fixed, [naive.dtw(q, frames[r], penalty) for r in rows], rtol=1e-12)


@pytest.mark.parametrize("penalty", PENALTIES)
def test_best_start_is_the_cheapest_open_end_passage_first_in_order(penalty):
    rng = np.random.default_rng(8)
    frames, q = _walk(rng, 300), _walk(rng, 15)
    table = DistanceTable(frame_distances(q, frames, np.arange(300)))
    for _ in range(40):
        stop = int(rng.integers(60, 301))
        starts = rng.permutation(stop - 5)[:int(rng.integers(1, 30))]
        width = int(rng.integers(8, 40))
        ends = np.minimum(stop, starts + width)
        cols = np.concatenate([np.arange(s, e) for s, e in zip(starts, ends)])
        cost, end = table.open_end(cols, np.concatenate(([0], np.cumsum(ends - starts))), 8, penalty=penalty)
        for limit in (np.inf, float(np.quantile(cost[np.isfinite(cost)], 0.5)) if np.isfinite(cost).any() else np.inf):
            got = table.best_start(starts, width, 8, limit, stop, penalty)
            ok = cost < limit
            if not ok.any():
                assert got == (np.inf, -1, -1)
                continue
            i = int(np.flatnonzero(cost == cost[ok].min())[0])  # the first of equal costs
            assert got == (cost[i], i, end[i])


def test_distance_table_is_l2_to_rounding():
    """The matrix-product table: the same distances as frame_distances to about
    1e-8 of the rows' norm, 0 where rows coincide at most that far off."""
    rng = np.random.default_rng(9)
    a = rng.normal(size=(20, 46)) * 3
    b = np.concatenate((rng.normal(size=(60, 46)) * 3, a[:5])).astype(np.float32)
    rows = rng.integers(0, len(b), size=70)
    rows[:5] = np.arange(60, 65)
    got, want = distance_table(a, b, rows), frame_distances(a, b, rows)
    assert got.shape == want.shape and np.all(got >= 0)
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-8 * np.abs(a).sum(axis=1).max())


@pytest.mark.parametrize("penalty", PENALTIES)
def test_abandoning_changes_no_cost_below_the_limit(penalty):
    """Early abandoning (row and column lower bounds) drops only passages that
    cannot cost less than the limit, and every other cost is unchanged."""
    rng = np.random.default_rng(6)
    frames, q = _walk(rng, 2000), _walk(rng, 40)
    rows, offsets = _passages(rng, 2000, 300, 80)
    cols = np.concatenate(rows)
    table = DistanceTable(frame_distances(q, frames, np.arange(2000)))
    full, full_end = table.open_end(cols, offsets, 20, penalty=penalty)
    for limit in np.quantile(full[np.isfinite(full)], [0.05, 0.3, 0.9]):
        cost, end = table.open_end(cols, offsets, 20, limit, penalty)
        below = full < limit
        np.testing.assert_array_equal(cost[below], full[below])
        np.testing.assert_array_equal(end[below], full_end[below])
        assert np.all(np.isinf(cost[~below])) and np.all(end[~below] == -1)
        assert (~below).sum() > 0


def test_frame_distances_are_l2():
    rng = np.random.default_rng(7)
    a, b = rng.normal(size=(9, 28)), rng.normal(size=(50, 28))
    rows = rng.integers(0, 50, size=30)
    want = np.linalg.norm(a[:, None, :] - b[rows][None, :, :], axis=2)
    np.testing.assert_allclose(frame_distances(a, b, rows), want, rtol=1e-12)


def test_code_distances_are_the_l2_of_the_converted_codes():
    """code_distances converts each stored row as it goes (offset + scale · code of the
    row's owner): the same distances as frame_distances of the rows converted first."""
    rng = np.random.default_rng(5)
    codes = rng.integers(0, 2 ** 16, size=(60, 49)).astype(np.uint16)
    offset, scale = rng.normal(size=(3, 49)), rng.random((3, 49)) * 1e-4
    owner = rng.integers(0, 3, size=40)
    rows = rng.integers(0, 60, size=40)
    a = rng.normal(size=(11, 49))
    values = offset[owner] + scale[owner] * codes[rows]
    want = np.linalg.norm(a[:, None, :] - values[None, :, :], axis=2)
    np.testing.assert_allclose(code_distances(a, codes, offset, scale, owner, rows), want, rtol=1e-12)


@pytest.mark.parametrize("penalty", PENALTIES)
def test_each_start_backward_is_the_oracle_s_open_end_passage_of_the_reversed_columns(penalty):
    """each_start(backward=True) on the query's reversed table: open-end DTW of the
    reversed query against the columns from each start back, down to its stop."""
    rng = np.random.default_rng(12)
    frames, q = _walk(rng, 120), _walk(rng, 10)
    table = DistanceTable(frame_distances(q, frames, np.arange(120))).reversed()
    starts = rng.integers(0, 120, 20)
    stops = np.maximum(0, starts - rng.integers(0, 40, 20))
    width, min_len = 25, 5
    cost, end = table.each_start(starts, stops, width, min_len, np.full(20, np.inf), np.full(20, -1), penalty,
                                 backward=True)
    for i, (s, e) in enumerate(zip(starts, stops)):
        c, j = naive.dtw_open_end(q[::-1], frames[max(e, s - width + 1):s + 1][::-1], min_len, penalty)
        if np.isfinite(c):
            assert cost[i] == pytest.approx(c, rel=1e-9) and end[i] == j
        else:
            assert cost[i] == np.inf and end[i] == -1
    assert np.isfinite(cost).sum() > 10


@pytest.mark.parametrize("penalty", PENALTIES)
def test_each_start_is_the_oracle_s_open_end_passage_of_every_start(penalty):
    """The second stage's kernel (DistanceTable.each_start, one compiled call for
    many starts) equals the slow oracle's open-end DTW of each start's passage,
    where that beats the start's limit (its own, and in a run the cheapest before
    it in the run); where not, it is abandoned (inf, -1)."""
    rng = np.random.default_rng(11)
    frames, q = _walk(rng, 200), _walk(rng, 12)
    table = DistanceTable(frame_distances(q, frames, np.arange(200)))
    for trial in range(12):
        n = int(rng.integers(5, 25))
        starts = rng.integers(0, 180, n)
        stops = np.minimum(200, starts + rng.integers(6, 40, n))
        width, min_len = int(rng.integers(8, 30)), 6
        run = np.sort(rng.integers(-1, 3, n)) if trial % 2 else np.full(n, -1)
        want = [naive.dtw_open_end(q, frames[s:min(e, s + width)], min_len, penalty) for s, e in zip(starts, stops)]
        finite = [c for c, _ in want if np.isfinite(c)]
        limit = np.where(rng.random(n) < 0.5, np.inf, float(np.median(finite)) if finite else np.inf)
        cost, end = table.each_start(starts, stops, width, min_len, limit, run, penalty)
        best = np.inf
        for i, (c, j) in enumerate(want):
            if i == 0 or run[i] != run[i - 1]:
                best = np.inf
            bound = min(limit[i], best) if run[i] >= 0 else limit[i]
            if abs(c - bound) <= 1e-9 * c:  # a tie with the limit: either way, by the last bit
                pass
            elif c < bound:
                assert cost[i] == pytest.approx(c, rel=1e-9) and end[i] == j
            else:
                assert cost[i] == np.inf and end[i] == -1
            if run[i] >= 0 and c < bound:  # (one abandoned against its own limit does not count)
                best = c
