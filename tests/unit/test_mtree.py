"""The M-tree against a brute-force scan (tests/naive.py), its flat storage and its pruning."""
from __future__ import annotations

import io
import math
from functools import lru_cache

import numpy as np
import pytest

from tests.oracles.naive import brute_force_knn, brute_force_range
from smofinder.index.mtree import ARRAY_DTYPES, ARRAY_NAMES, MTree

TOL = 1e-9
CAPACITIES = (2, 4, 16, 64, 256)


# ---------------------------------------------------------------------- data

def uniform(n: int, d: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).random((n, d))


def blobs(n: int, d: int, seed: int, n_blobs: int = 12) -> np.ndarray:
    rng = np.random.default_rng(seed)
    centres = rng.normal(scale=4.0, size=(n_blobs, d))
    return centres[rng.integers(n_blobs, size=n)] + rng.normal(scale=0.3, size=(n, d))


def random_walk(n: int, d: int, seed: int, n_sequences: int = 10) -> np.ndarray:
    """Motion-like features: several sequences in which consecutive points are close."""
    rng = np.random.default_rng(seed)
    lengths = np.diff(np.linspace(0, n, n_sequences + 1).astype(int))
    return np.concatenate([rng.normal(size=d) + np.cumsum(rng.normal(scale=0.05, size=(m, d)), axis=0)
                           for m in lengths])


def with_duplicates(n: int, d: int, seed: int) -> np.ndarray:
    """n points drawn from only n // 20 distinct ones (many exact duplicates)."""
    rng = np.random.default_rng(seed)
    distinct = rng.normal(size=(max(1, n // 20), d))
    return distinct[rng.integers(len(distinct), size=n)]


# Small capacities make deep trees with many nodes; test them on smaller sets.
DATASETS = {
    "uniform": lambda cap: uniform(400 if cap <= 4 else 1500, 5, seed=1),
    "blobs": lambda cap: blobs(400 if cap <= 4 else 2000, 10, seed=2),
    "walk": lambda cap: random_walk(600 if cap <= 4 else 5000, 28, seed=3),
    "duplicates": lambda cap: with_duplicates(400 if cap <= 4 else 1500, 6, seed=4),
}


@lru_cache(maxsize=None)
def dataset(name: str, capacity: int) -> np.ndarray:
    return DATASETS[name](capacity)


@lru_cache(maxsize=None)
def tree(name: str, capacity: int) -> MTree:
    return MTree.build(dataset(name, capacity), capacity=capacity, seed=7)


def queries(points: np.ndarray, seed: int, count: int = 3) -> np.ndarray:
    """Data points themselves, perturbed data points, and points off the data."""
    rng = np.random.default_rng(seed)
    third, d = count // 3, points.shape[1]
    rows = points[rng.choice(len(points), size=2 * third, replace=False)]
    scale = points.std() + 1e-3
    return np.concatenate([rows[:third],
                           rows[third:] + rng.normal(scale=0.02 * scale, size=(third, d)),
                           points.mean(axis=0) + rng.normal(scale=3 * scale, size=(count - 2 * third, d))])


# ---------------------------------------------------------------------- comparison

def assert_sorted_answer(answer: tuple[np.ndarray, np.ndarray], points: np.ndarray,
                         q: np.ndarray) -> None:
    idx, dist = answer
    assert idx.dtype == np.int64 and dist.dtype == np.float64
    assert idx.shape == dist.shape and idx.ndim == 1
    assert len(np.unique(idx)) == len(idx), "an index is reported twice"
    if len(idx):
        true = np.linalg.norm(points[idx].astype(np.float64) - q, axis=1)
        np.testing.assert_allclose(dist, true, rtol=0, atol=TOL)
        order = np.lexsort((idx, dist))
        np.testing.assert_array_equal(order, np.arange(len(idx)), "not sorted by (distance, index)")


def assert_same_range(answer, points, q, radius) -> None:
    assert_sorted_answer(answer, points, q)
    ref_idx, _ = brute_force_range(points, q, radius)
    for i in set(answer[0].tolist()) ^ set(ref_idx.tolist()):
        d = np.linalg.norm(points[i].astype(np.float64) - q)
        assert abs(d - radius) <= TOL, f"point {i} at distance {d} wrongly {'in' if i in answer[0] else 'out'}"


def assert_same_knn(answer, points, q, k, max_radius=np.inf) -> None:
    assert_sorted_answer(answer, points, q)
    idx, dist = answer
    ref_idx, ref_dist = brute_force_knn(points, q, k, max_radius)
    assert len(idx) == len(ref_idx)
    np.testing.assert_allclose(dist, ref_dist, rtol=0, atol=TOL)
    if len(idx):  # the same points, except for ties at the k-th distance
        below = ref_dist[-1] - TOL
        assert set(idx[dist < below].tolist()) == set(ref_idx[ref_dist < below].tolist())


# ---------------------------------------------------------------------- against brute force

@pytest.mark.slow  # make test (not test-fast): seconds of work
@pytest.mark.parametrize("capacity", CAPACITIES)
@pytest.mark.parametrize("name", sorted(DATASETS))
def test_range_query_matches_brute_force(name, capacity):
    points, t = dataset(name, capacity), tree(name, capacity)
    for j, q in enumerate(queries(points, seed=capacity)):
        dists = np.sort(np.linalg.norm(points - q, axis=1))
        radii = [0.0, dists[min(3, len(dists) - 1)], float(np.quantile(dists, 0.05))]
        if j == 0:
            radii += [np.inf, 1e9]
        for radius in radii:
            assert_same_range(t.range_query(q, radius), points, q, radius)


@pytest.mark.parametrize("capacity", CAPACITIES)
@pytest.mark.parametrize("name", sorted(DATASETS))
def test_knn_query_matches_brute_force(name, capacity):
    points, t = dataset(name, capacity), tree(name, capacity)
    n = len(points)
    for j, q in enumerate(queries(points, seed=100 + capacity)):
        for k in ((1, 5, 50, n, n + 10) if j == 0 else (1, 5, 50)):
            assert_same_knn(t.knn_query(q, k), points, q, k)
        medium = float(np.quantile(np.linalg.norm(points - q, axis=1), 0.02))
        for k in (5, n):
            assert_same_knn(t.knn_query(q, k, max_radius=medium), points, q, k, medium)
        assert_same_knn(t.knn_query(q, 5, max_radius=0.0), points, q, 5, 0.0)


@pytest.mark.slow  # make test (not test-fast): seconds of work
def test_compiled_queries_equal_brute_force_on_float32_walk():
    """Motion-like float32 features, float64 queries off the indexed rows: the compiled
    searches return exactly the brute-force indices and, since they sum squares in numpy's
    order, bit-identical distances."""
    walk = random_walk(6000, 28, seed=17, n_sequences=30).astype(np.float32)
    held_out = np.zeros(len(walk), dtype=bool)
    held_out[np.random.default_rng(18).choice(len(walk), size=12, replace=False)] = True
    points = walk[~held_out]  # a float32 copy, C-ordered, as a shard holds it
    t = MTree.build(points, capacity=32)
    noise = np.random.default_rng(19).normal(scale=0.01, size=(12, 28))
    qs = walk[held_out].astype(np.float64) + noise
    t.reset_counter()
    for q in qs:
        for k, max_radius in ((1, 1.0), (10, 1.0), (200, 1.0), (200, np.inf)):
            got, want = t.knn_query(q, k, max_radius), brute_force_knn(points, q, k, max_radius)
            np.testing.assert_array_equal(got[0], want[0])
            np.testing.assert_array_equal(got[1], want[1])
        got, want = t.range_query(q, 1.0), brute_force_range(points, q, 1.0)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
    assert t.n_distances < 0.5 * 5 * len(qs) * len(points)


def test_radius_zero_finds_exactly_the_copies_of_a_data_point():
    points = with_duplicates(1000, 3, seed=5)
    t = MTree.build(points, capacity=4)
    for i in (0, 17, 999):
        copies = np.flatnonzero((points == points[i]).all(axis=1))
        idx, dist = t.range_query(points[i], 0.0)
        np.testing.assert_array_equal(idx, copies)
        assert (dist == 0).all()
        idx, _ = t.knn_query(points[i], 3)
        np.testing.assert_array_equal(idx, copies[:3])  # ties broken by index
    assert len(t.range_query(points[0] + 1e-3, 0.0)[0]) == 0


@pytest.mark.parametrize("capacity", (2, 3, 32))
def test_all_points_identical(capacity):
    points = np.full((300, 4), 2.5)
    t = MTree.build(points, capacity=capacity)
    assert t.size == 300 and t.height > 1
    assert (t.to_arrays()["node_count"] <= capacity).all()
    idx, dist = t.range_query(points[0], 0.0)
    np.testing.assert_array_equal(idx, np.arange(300))
    idx, dist = t.knn_query(points[0] + 1.0, 10)
    np.testing.assert_array_equal(idx, np.arange(10))
    np.testing.assert_allclose(dist, 2.0)
    assert len(t.range_query(points[0] + 1.0, 1.9)[0]) == 0


def test_empty_tree():
    t = MTree.build(np.zeros((0, 3)))
    assert t.size == 0 and t.height == 1
    for answer in (t.range_query(np.zeros(3), np.inf), t.knn_query(np.zeros(3), 5)):
        assert answer[0].dtype == np.int64 and answer[1].dtype == np.float64
        assert len(answer[0]) == len(answer[1]) == 0
    restored = MTree.from_arrays(np.zeros((0, 3), np.float32), t.to_arrays())
    assert len(restored.knn_query(np.ones(3), 1)[0]) == 0


def test_single_point():
    points = np.array([[1.0, 2.0]])
    t = MTree.build(points)
    assert t.size == 1 and t.height == 1
    idx, dist = t.knn_query(np.array([1.0, 3.0]), 4)
    assert idx.tolist() == [0] and dist.tolist() == [1.0]
    assert t.range_query(np.array([1.0, 3.0]), 0.999)[0].tolist() == []
    assert t.range_query(np.array([1.0, 2.0]), 0.0)[0].tolist() == [0]
    assert t.knn_query(np.array([1.0, 3.0]), 1, max_radius=0.5)[0].tolist() == []
    assert t.knn_query(np.array([1.0, 3.0]), 0)[0].tolist() == []


@pytest.mark.parametrize("capacity", (2, 8))
def test_one_dimension(capacity):
    rng = np.random.default_rng(6)
    points = np.round(rng.normal(size=(300, 1)), 1)  # many ties
    t = MTree.build(points, capacity=capacity)
    for q in (np.array([0.0]), np.array([0.05]), np.array([10.0])):
        for radius in (0.0, 0.1, 0.5, np.inf):
            assert_same_range(t.range_query(q, radius), points, q, radius)
        for k in (1, 7, 310):
            assert_same_knn(t.knn_query(q, k), points, q, k)


# ---------------------------------------------------------------------- structure

@pytest.mark.parametrize("capacity", (2, 5, 32))
def test_structure_invariants(capacity):
    points = blobs(600, 4, seed=8)
    t = MTree.build(points, capacity=capacity)
    a = t.to_arrays()
    assert set(a) == set(ARRAY_NAMES)
    for name in ARRAY_NAMES:
        assert a[name].dtype == ARRAY_DTYPES[name] and a[name].ndim == 1, name
    assert (a["node_count"] <= capacity).all() and (a["node_count"] >= 1).all()
    leaf_objects = []
    height = 0

    def subtree_points(node, parent_obj, depth):
        """Check the node's entries and return all points stored below it."""
        nonlocal height
        height = max(height, depth)
        lo, hi = a["node_first"][node], a["node_first"][node] + a["node_count"][node]
        below = []
        for e in range(lo, hi):
            obj = a["entry_object"][e]
            if parent_obj >= 0:
                assert a["entry_parent_dist"][e] == pytest.approx(
                    np.linalg.norm(points[obj] - points[parent_obj]), abs=1e-12)
            if a["node_is_leaf"][node]:
                assert a["entry_child"][e] == -1 and a["entry_radius"][e] == 0
                leaf_objects.append(obj)
                below.append(obj)
            else:
                child_points = subtree_points(a["entry_child"][e], obj, depth + 1)
                true_radius = np.linalg.norm(points[child_points] - points[obj], axis=1).max()
                assert a["entry_radius"][e] == pytest.approx(true_radius, abs=1e-12)
                below.extend(child_points)
        return below

    subtree_points(0, -1, 1)
    assert sorted(leaf_objects) == list(range(len(points)))
    assert t.height == height


@pytest.mark.parametrize("capacity", (8, 32))
@pytest.mark.parametrize("make", (random_walk, blobs, with_duplicates))
def test_trees_are_balanced(make, capacity):
    """Cluster sizes are bounded, so the height stays near log_capacity(n) on any data and
    leaves are well filled."""
    n = 8000
    t = MTree.build(make(n, 12, seed=19), capacity=capacity)
    a = t.to_arrays()
    assert t.height <= math.ceil(math.log(n) / math.log(capacity)) + 1
    assert (a["node_count"] <= capacity).all()
    assert a["node_count"][a["node_is_leaf"]].mean() >= 0.6 * capacity


def test_build_is_deterministic_and_seed_independent_in_answers():
    points = blobs(1000, 5, seed=9)
    a1 = MTree.build(points, capacity=8, seed=1).to_arrays()
    a2 = MTree.build(points, capacity=8, seed=1).to_arrays()
    for name in ARRAY_NAMES:
        np.testing.assert_array_equal(a1[name], a2[name])
    other = MTree.build(points, capacity=8, seed=2)
    assert not np.array_equal(other.to_arrays()["entry_object"], a1["entry_object"])
    for q in queries(points, seed=3):
        assert_same_knn(other.knn_query(q, 10), points, q, 10)


# ---------------------------------------------------------------------- storage

def test_to_arrays_from_arrays_round_trip_through_float32_storage():
    points = random_walk(3000, 28, seed=10).astype(np.float32)  # as a shard stores features
    t = MTree.build(points, capacity=16)
    buffer = io.BytesIO()
    np.savez(buffer, **t.to_arrays())  # flat numeric arrays only, no pickle
    buffer.seek(0)
    with np.load(buffer, allow_pickle=False) as stored:
        restored = MTree.from_arrays(points, dict(stored))
    original, again = t.to_arrays(), restored.to_arrays()
    for name in ARRAY_NAMES:
        assert again[name].dtype == original[name].dtype
        np.testing.assert_array_equal(again[name], original[name])
    assert (restored.size, restored.capacity, restored.height) == (t.size, t.capacity, t.height)
    for q in queries(points.astype(np.float64), seed=11):
        for answers in ((t.knn_query(q, 20), restored.knn_query(q, 20)),
                        (t.range_query(q, 0.3), restored.range_query(q, 0.3))):
            np.testing.assert_array_equal(answers[0][0], answers[1][0])
            np.testing.assert_array_equal(answers[0][1], answers[1][1])
        assert_same_knn(restored.knn_query(q, 20), points, q, 20)
        assert_same_range(restored.range_query(q, 0.3), points, q, 0.3)


def test_from_arrays_rejects_mismatched_input():
    points = uniform(200, 3, seed=12)
    arrays = MTree.build(points, capacity=4).to_arrays()
    with pytest.raises(ValueError):
        MTree.from_arrays(points[:-1], arrays)
    with pytest.raises(ValueError):
        MTree.from_arrays(points, {k: v for k, v in arrays.items() if k != "entry_child"})
    broken = dict(arrays, entry_child=np.where(arrays["entry_child"] > 0, 1, -1))
    with pytest.raises(ValueError):
        MTree.from_arrays(points, broken)


def test_invalid_arguments():
    points = uniform(50, 3, seed=13)
    with pytest.raises(ValueError):
        MTree.build(points, capacity=1)
    with pytest.raises(ValueError):
        MTree.build(np.array([[0.0, np.nan]]))
    t = MTree.build(points)
    with pytest.raises(ValueError):
        t.range_query(np.zeros(2), 1.0)
    with pytest.raises(ValueError):
        t.range_query(np.zeros(3), -1.0)
    with pytest.raises(ValueError):
        t.knn_query(np.zeros(3), -1)


# ---------------------------------------------------------------------- pruning

def test_counts_distances_and_prunes_on_clustered_data():
    points = random_walk(5000, 28, seed=14)
    t = MTree.build(points)
    n = len(points)
    rng = np.random.default_rng(15)
    qs = points[rng.choice(n, size=20, replace=False)] + rng.normal(scale=0.01, size=(20, 28))

    t.reset_counter()
    assert t.n_distances == 0
    t.range_query(qs[0], np.inf)
    assert t.n_distances >= n  # every point must be looked at

    for query_kind in ("range", "knn"):
        t.reset_counter()
        for q in qs:
            if query_kind == "range":
                radius = np.sort(np.linalg.norm(points - q, axis=1))[10]  # about 10 results
                assert_same_range(t.range_query(q, radius), points, q, radius)
            else:
                assert_same_knn(t.knn_query(q, 5), points, q, 5)
        fraction = t.n_distances / len(qs) / n
        assert 0 < fraction < 0.2, f"{query_kind}: {fraction:.3f} of n distances per query"


def test_parent_distances_skip_distance_computations():
    """The covering-radius rule alone would compute one distance per entry of every visited
    node; the parent-distance rule must skip a good part of those without changing answers."""
    points = random_walk(4000, 28, seed=16)
    t = MTree.build(points, capacity=32)
    a = t.to_arrays()
    entries_of_visited = 0
    t.reset_counter()
    for q in points[::400] + 0.01:
        radius = np.sort(np.linalg.norm(points - q, axis=1))[20]
        stack = [0]
        while stack:  # the nodes a range query must visit, found without parent distances
            node = stack.pop()
            lo = a["node_first"][node]
            entries = np.arange(lo, lo + a["node_count"][node])
            entries_of_visited += len(entries)
            if not a["node_is_leaf"][node]:
                d = np.linalg.norm(points[a["entry_object"][entries]] - q, axis=1)
                stack.extend(a["entry_child"][entries][d - a["entry_radius"][entries] <= radius * (1 + TOL)])
        assert_same_range(t.range_query(q, radius), points, q, radius)
    assert t.n_distances < 0.8 * entries_of_visited


# ---------------------------------------------------------------------- projection tables

def test_stored_arrays_are_the_core_eight_and_restore_the_same_tree():
    """The projection tables are derived in memory, never stored: a shard holds the same
    eight arrays as before, and a loaded tree answers (and counts) like the built one."""
    points = random_walk(2000, 28, seed=20).astype(np.float32)
    t = MTree.build(points, capacity=16)
    assert set(t.to_arrays()) == set(ARRAY_NAMES) and len(ARRAY_NAMES) == 8
    restored = MTree.from_arrays(points, t.to_arrays())
    for q in queries(points.astype(np.float64), seed=21):
        t.reset_counter()
        restored.reset_counter()
        for tree_ in (t, restored):
            tree_.knn_query(q, 15)
        assert t.n_distances == restored.n_distances
        assert_same_knn(restored.knn_query(q, 15), points, q, 15)
        assert_same_range(restored.range_query(q, 0.4), points, q, 0.4)


@pytest.mark.parametrize("dtype", (np.float32, np.float64))
def test_projection_bounds_are_safe_far_from_the_origin(dtype):
    """Points far from the origin with small spreads (float32 rounding of the stored
    projections is then largest relative to the distances) and queries on, near and
    between data points: still exactly the brute-force answers, ties included."""
    rng = np.random.default_rng(23)
    base = 300.0 + rng.normal(scale=0.05, size=(3000, 12))
    base[1000:1100] = base[0]  # exact duplicates: ties at every distance
    points = base.astype(dtype)
    t = MTree.build(points, capacity=8)
    p64 = points.astype(np.float64)
    for q in np.concatenate([p64[:3], p64[3:6] + 1e-4, (p64[6:9] + p64[9:12]) / 2]):
        for k in (1, 7, 120):
            assert_same_knn(t.knn_query(q, k), points, q, k)
        kth = np.sort(np.linalg.norm(p64 - q, axis=1))[50]
        assert_same_range(t.range_query(q, kth), points, q, kth)
        assert_same_knn(t.knn_query(q, 500, max_radius=kth), points, q, 500, kth)


def test_projection_tables_prune_most_distances():
    """On motion-like data the projection boxes leave few distances to compute: kNN computes
    a small fraction of n, the range query little more than its results."""
    points = random_walk(20000, 28, seed=24)
    t = MTree.build(points)
    rng = np.random.default_rng(25)
    qs = points[rng.choice(len(points), size=10, replace=False)] + rng.normal(scale=0.02, size=(10, 28))
    t.reset_counter()
    for q in qs:
        assert_same_knn(t.knn_query(q, 10), points, q, 10)
    assert t.n_distances / len(qs) < 0.02 * len(points)
    t.reset_counter()
    hits = 0
    for q in qs:
        radius = np.sort(np.linalg.norm(points - q, axis=1))[200]
        answer = t.range_query(q, radius)
        assert_same_range(answer, points, q, radius)
        hits += len(answer[0])
    assert t.n_distances < 3 * hits
