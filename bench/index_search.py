"""Index search (issue 10, items 5 and 9): the M-tree against the alternatives.

Points are CMU landmarks scaled by sqrt(w) (weighted L2 = plain L2).  10 % of
the motions are held out: their landmarks are the queries.  Larger sets are
grown from the other 90 % so that they do not flatter the index: every copy
of a motion is time-warped (its landmark sequence resampled by a random
factor in [0.7, 1.4]), gets per-landmark noise (σ = 5 % of each dimension's
spread) and a per-copy style offset (a quarter of each dimension's spread
times a standard normal), so that a query's neighbours are not all
near-copies of one landmark.

kNN (k = 10), the range query of the query path (radius ε + δ = 0.5) and
the query path's own search (the ``n_candidates`` = 600 nearest within ε +
δ): M-tree (exact, distance computations counted), a brute-force numpy
float32 scan, scipy's cKDTree, FAISS ``IndexFlatL2`` (exact) and hnswlib
(approximate, its recall against the exact kNN stated).  At 2.5M landmarks
the range query (which returns about 40 % of the points) is timed on 10
queries, the rest on 50.
"""
from __future__ import annotations

import time

import numpy as np

import smofinder
from smofinder.index.mtree import MTree

from smofinder.core.constants import FEATURE_DELTAS
from smofinder.query.settings import DEFAULTS

from .common import DATA, append_results, scratch, table, warped_copy

RADIUS = DEFAULTS.epsilon + FEATURE_DELTAS["angles28"]  # the query path's
NEAREST = DEFAULTS.n_candidates


def landmarks() -> tuple[list[np.ndarray], np.ndarray]:
    """Scaled landmarks of each CMU motion (train) and of the held-out ones (queries)."""
    shards = scratch("bench-search-")
    index = smofinder.Index.build(DATA / "cmu", shards, jobs=2)
    per_motion = []
    for sh in index.shards:
        for m in range(sh.n_motions):
            a, n = sh.motions["lm_start"][m], sh.motions["lm_count"][m]
            per_motion.append(sh.scaled[a:a + n].astype(np.float32))
    index.close()
    rng = np.random.default_rng(0)
    held = set(rng.choice(len(per_motion), len(per_motion) // 10, replace=False).tolist())
    train = [m for i, m in enumerate(per_motion) if i not in held]
    queries = np.concatenate([m for i, m in enumerate(per_motion) if i in held])
    return train, queries


def grow(train: list[np.ndarray], size: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = np.concatenate(train)
    spread = base.std(axis=0)
    out, total = [base], len(base)
    while total < size:
        copy, _, _ = warped_copy(rng, train[rng.integers(len(train))], spread)
        out.append(copy.astype(np.float32))
        total += len(copy)
    return np.concatenate(out)[:size]


def _per_query(fn, queries) -> float:
    t0 = time.perf_counter()
    for q in queries:
        fn(q)
    return (time.perf_counter() - t0) / len(queries) * 1000


def _indexes(x: np.ndarray):
    """The M-tree, cKDTree, FAISS flat and hnswlib indexes of ``x``, and the seconds each build took."""
    import faiss
    import hnswlib
    from scipy.spatial import cKDTree

    t0 = time.perf_counter()
    tree = MTree.build(x, capacity=32)
    build = {"M-tree": time.perf_counter() - t0}
    t0 = time.perf_counter()
    kd = cKDTree(x)
    build["cKDTree"] = time.perf_counter() - t0
    flat = faiss.IndexFlatL2(x.shape[1])
    flat.add(x)
    t0 = time.perf_counter()
    hnsw = hnswlib.Index(space="l2", dim=x.shape[1])
    hnsw.init_index(max_elements=len(x), M=16, ef_construction=100)
    hnsw.add_items(x, num_threads=2)
    hnsw.set_ef(64)
    build["hnswlib"] = time.perf_counter() - t0
    return tree, kd, flat, hnsw, build


def run(quick: bool = False) -> None:
    import faiss

    faiss.omp_set_num_threads(1)
    train, all_queries = landmarks()
    sizes = [len(np.concatenate(train)), 250_000] + ([] if quick else [2_500_000])
    rows = []
    for size in sizes:
        x = grow(train, size)
        queries = all_queries[:: max(1, len(all_queries) // (50 if size > 1e6 else 200))].astype(np.float64)
        tree, kd, flat, hnsw, build = _indexes(x)

        def brute_knn(q):
            d = ((x - q.astype(np.float32)) ** 2).sum(1)
            return np.argpartition(d, 10)[:10]

        def brute_range(q):
            d = ((x - q.astype(np.float32)) ** 2).sum(1)
            return np.flatnonzero(d <= RADIUS ** 2)

        def brute_nearest(q):
            d = ((x - q.astype(np.float32)) ** 2).sum(1)
            near = np.argpartition(d, NEAREST)[:NEAREST]
            return near[d[near] <= RADIUS ** 2]

        def faiss_nearest(q):
            d, i = flat.search(q[None], NEAREST)
            return i[0][d[0] <= RADIUS ** 2]

        few = queries[:10] if size > 1e6 else queries  # range queries return ~40 % of the points

        tree.reset_counter()
        t_knn = _per_query(lambda q: tree.knn_query(q, 10), queries)
        knn_dist = tree.n_distances / len(queries)
        tree.reset_counter()
        hits = []
        t_range = _per_query(lambda q: hits.append(len(tree.range_query(q, RADIUS)[0])), few)
        range_dist = tree.n_distances / len(few)
        tree.reset_counter()
        t_near = _per_query(lambda q: tree.knn_query(q, NEAREST, max_radius=RADIUS), queries)
        near_dist = tree.n_distances / len(queries)
        truth = [set(tree.knn_query(q, 10)[0].tolist()) for q in queries]
        labels, _ = hnsw.knn_query(queries.astype(np.float32), k=10)
        recall = np.mean([len(truth[i] & set(labels[i].tolist())) / 10 for i in range(len(queries))])
        q32 = queries.astype(np.float32)
        rows += [
            [f"{size:,}", "M-tree", f"{t_knn:.3f}", f"{knn_dist:,.0f} ({knn_dist / size:.2%})", f"{t_range:.3f}",
             f"{range_dist:,.0f} ({range_dist / max(1, np.mean(hits)):.2f}x results)", f"{t_near:.3f}",
             f"{near_dist:,.0f} ({near_dist / size:.2%})", f"{build['M-tree']:.1f}", "1 (exact)"],
            [f"{size:,}", "numpy float32 scan", f"{_per_query(brute_knn, queries):.3f}", f"{size:,}",
             f"{_per_query(brute_range, few):.3f}", f"{size:,}", f"{_per_query(brute_nearest, queries):.3f}",
             f"{size:,}", "-", "1 (exact)"],
            [f"{size:,}", "scipy cKDTree", f"{_per_query(lambda q: kd.query(q, 10), queries):.3f}", "-",
             f"{_per_query(lambda q: kd.query_ball_point(q, RADIUS), few):.3f}", "-",
             f"{_per_query(lambda q: kd.query(q, NEAREST, distance_upper_bound=RADIUS), queries):.3f}", "-",
             f"{build['cKDTree']:.1f}", "1 (exact)"],
            [f"{size:,}", "FAISS IndexFlatL2", f"{_per_query(lambda q: flat.search(q[None], 10), q32):.3f}", f"{size:,}",
             f"{_per_query(lambda q: flat.range_search(q[None], RADIUS ** 2), few.astype(np.float32)):.3f}", f"{size:,}",
             f"{_per_query(faiss_nearest, q32):.3f}", f"{size:,}", "-", "1 (exact)"],
            [f"{size:,}", "hnswlib (M 16, ef 64)", f"{_per_query(lambda q: hnsw.knn_query(q, k=10), q32):.3f}", "-",
             "-", "-", "-", "-", f"{build['hnswlib']:.1f}", f"{recall:.3f}"],
        ]
        rows.append([f"{size:,}", f"(range results per query: {np.mean(hits):,.0f})", "", "", "", "", "", "", "", ""])
    body = (__doc__.split("\n\n", 1)[1].strip() + "\n\n" +
            table(["landmarks", "index", "kNN ms", "kNN distances", "range ms", "range distances",
                   f"{NEAREST}-NN ≤ r ms", f"{NEAREST}-NN ≤ r distances", "build s", "kNN recall"], rows))
    append_results("Index search: M-tree against the alternatives", body, quick)


if __name__ == "__main__":
    import sys
    run(quick="--quick" in sys.argv)
