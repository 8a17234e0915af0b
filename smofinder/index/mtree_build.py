"""Bulk loading the M-tree and its projection tables (see
:mod:`smofinder.index.mtree`, "Bulk loading")."""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from smofinder.core.compiled import njit
from smofinder.feature.distance import distance
from smofinder.index.mtree_storage import FORMAT_VERSION, N_AXES

# Average fill of a cluster relative to its size bound (see "Bulk loading").
_FILL = 0.75
# k-means++ seeding looks at this many sampled points per requested centre.
_SAMPLE_PER_CENTER = 16
# Lloyd iterations after seeding.
_REFINE_ROUNDS = 2
# The principal axes come from a random sample of at most this many points.
_PCA_SAMPLE = 20_000


# ---------------------------------------------------------------------- projection tables

def projection_arrays(x: np.ndarray, a: dict[str, np.ndarray],
                       rng: np.random.Generator) -> dict[str, np.ndarray]:
    """The projection tables of the tree ``a`` over x (n, d): the mean and the first
    ``N_AXES`` principal axes of a random sample of x, every entry's object projected on
    them (float32, rounded to nearest) and every node's box of its subtree's projections
    (float32, rounded outwards)."""
    n, dim = x.shape
    m = min(N_AXES, dim) if n else 0
    mean = x.mean(axis=0) if n else np.zeros(dim)
    basis = np.zeros((m, dim))
    if m:
        sample = x[np.sort(rng.choice(n, size=min(n, _PCA_SAMPLE), replace=False))] - mean
        basis = np.linalg.svd(sample, full_matrices=False)[2][:m]
        basis = np.linalg.qr(basis.T)[0].T  # re-orthonormalized, whatever LAPACK returned
    proj, lo, hi = _project_tree(x, mean, basis, a["node_first"], a["node_count"],
                                 a["node_is_leaf"], a["entry_object"], a["entry_child"])
    lo32, hi32 = lo.astype(np.float32), hi.astype(np.float32)
    lo32 = np.where(lo32 > lo, np.nextafter(lo32, np.float32(-np.inf)), lo32)
    hi32 = np.where(hi32 < hi, np.nextafter(hi32, np.float32(np.inf)), hi32)
    return {"proj_mean": mean.astype(np.float64), "proj_basis": basis.astype(np.float64).ravel(),
            "entry_proj": proj.astype(np.float32).ravel(),
            "node_proj_lo": lo32.ravel(), "node_proj_hi": hi32.ravel()}


@njit(cache=True, nogil=True)
def _project_tree(x, mean, basis, node_first, node_count, node_is_leaf, entry_object,
                  entry_child):
    """Projections (E, m) of every entry's object, and per node the box (N, m) [lo, hi] of its
    subtree's projections, all float64 (an empty node gets lo = inf, hi = -inf)."""
    m, d = basis.shape
    n_ent, n_nodes = entry_object.shape[0], node_first.shape[0]
    proj = np.zeros((n_ent, m), np.float64)
    for e in range(n_ent):
        o = entry_object[e]
        for j in range(d):
            c = x[o, j] - mean[j]
            for i in range(m):
                proj[e, i] += basis[i, j] * c
    lo = np.full((n_nodes, m), np.inf)
    hi = np.full((n_nodes, m), -np.inf)
    # Children have larger ids than their parents (breadth-first numbering).
    for node in range(n_nodes - 1, -1, -1):
        for e in range(node_first[node], node_first[node] + node_count[node]):
            for i in range(m):
                if node_is_leaf[node]:
                    low = high = proj[e, i]
                else:
                    low, high = lo[entry_child[e], i], hi[entry_child[e], i]
                lo[node, i] = min(lo[node, i], low)
                hi[node, i] = max(hi[node, i], high)
    return proj, lo, hi


# ---------------------------------------------------------------------- bulk loading

def bulk_load(x: np.ndarray, capacity: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Breadth-first recursive clustering of the rows of x (n, d) into flat arrays."""
    limits = _subtree_limits(len(x), capacity)
    node_count: list[int] = []
    node_is_leaf: list[bool] = []
    node_parent: list[int] = []  # the routing object above each node, -1 for the root
    objects: list[np.ndarray] = []
    radii: list[np.ndarray] = []
    children: list[np.ndarray] = []
    n_nodes = 1
    # Node ids are handed out on enqueue, so queue order = node id order = layout order.
    queue: deque[tuple[np.ndarray, int]] = deque([(np.arange(len(x)), -1)])
    while queue:
        members, parent = queue.popleft()
        is_leaf = len(members) <= capacity
        if is_leaf:
            obj = members
            radius = np.zeros(len(members))
            child = np.full(len(members), -1, dtype=np.int64)
        else:
            # limits[level - 1] < s <= limits[level]: the clusters get at most limits[level - 1]
            level = int(np.searchsorted(limits, len(members)))
            groups, obj, radius = _split(x, members, limits[level - 1], capacity, rng)
            child = np.arange(n_nodes, n_nodes + len(groups), dtype=np.int64)
            n_nodes += len(groups)
            queue.extend(zip(groups, obj.tolist()))
        node_count.append(len(obj))
        node_is_leaf.append(is_leaf)
        node_parent.append(parent)
        objects.append(obj)
        radii.append(radius)
        children.append(child)
    count = np.array(node_count, dtype=np.int64)
    entry_object = np.concatenate(objects).astype(np.int64)
    entry_parent = np.repeat(np.array(node_parent, dtype=np.int64), count)
    below = int(count[0])  # the root's entries come first and have no parent object
    parent_dist = np.zeros(len(entry_object))
    parent_dist[below:] = _dist_to(x[entry_object[below:]], x[entry_parent[below:]])
    return {
        "meta": np.array([FORMAT_VERSION, capacity, len(x)], dtype=np.int64),
        "node_first": np.cumsum(count) - count,
        "node_count": count,
        "node_is_leaf": np.array(node_is_leaf, dtype=np.bool_),
        "entry_object": entry_object,
        "entry_radius": np.concatenate(radii).astype(np.float64),
        "entry_parent_dist": parent_dist,
        "entry_child": np.concatenate(children).astype(np.int64),
    }


def _subtree_limits(n: int, capacity: int) -> list[int]:
    """[T(1), T(2), ...] up to the first T(h) >= n: T(1) = c, T(h) = floor(g c T(h - 1))."""
    limits = [capacity]
    while limits[-1] < n:
        limits.append(int(_FILL * capacity * limits[-1]))
    return limits


def _split(x: np.ndarray, members: np.ndarray, limit: int, capacity: int,
           rng: np.random.Generator) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """Partition ``members`` (s > limit) into 2..capacity groups of at most ``limit`` points.

    Returns (member arrays of the groups, routing object per group (g,),
    exact covering radius per group (g,)).
    """
    pts = x[members]
    m = min(capacity, math.ceil(len(members) / (_FILL * limit)))
    centers = pts[_seed_centers(pts, m, rng)]
    labels = _assign_bounded(pts, centers, limit)
    for _ in range(_REFINE_ROUNDS):
        centers = _update_means(pts, labels, centers)
        labels = _assign_bounded(pts, centers, limit)
    labels = _compact(labels)
    centers = _medoids(pts, labels)
    order = np.argsort(labels, kind="stable")
    starts = np.concatenate(([0], np.cumsum(np.bincount(labels))[:-1]))
    dist = _dist_to(pts, pts[centers[labels]])
    radius = np.maximum.reduceat(dist[order], starts)
    groups = np.split(members[order], starts[1:])
    return groups, members[centers], radius


def _seed_centers(pts: np.ndarray, m: int, rng: np.random.Generator) -> np.ndarray:
    """m positions into pts (s, d) chosen by k-means++ (D^2) on a random sample."""
    if len(pts) > _SAMPLE_PER_CENTER * m:
        sample = np.sort(rng.choice(len(pts), size=_SAMPLE_PER_CENTER * m, replace=False))
    else:
        sample = np.arange(len(pts))
    chosen = _kmeans_pp(pts[sample], int(rng.integers(len(sample))), rng.random(m - 1))
    return sample[chosen]


@njit(cache=True, nogil=True)
def _kmeans_pp(pts, first, uniforms):
    """Positions into pts (s, d) of 1 + len(uniforms) k-means++ centres, starting at ``first``:
    each next one is the first position whose running sum of squared distances to the
    nearest chosen centre exceeds a uniform draw times the total.  If every point coincides
    with a chosen centre, the chosen ones are repeated cyclically."""
    s, d = pts.shape
    chosen = np.empty(1 + uniforms.shape[0], np.int64)
    chosen[0] = first
    d_sq = np.full(s, np.inf)
    for c in range(chosen.shape[0]):
        if c > 0:
            total = d_sq.sum()
            if total <= 0.0:
                for rest in range(c, chosen.shape[0]):
                    chosen[rest] = chosen[rest - c]
                break
            target, running, pick = uniforms[c - 1] * total, 0.0, s - 1
            for i in range(s):
                running += d_sq[i]
                if running > target:
                    pick = i
                    break
            chosen[c] = pick
        centre = chosen[c]
        for i in range(s):
            dist_sq = 0.0
            for j in range(d):
                diff = pts[i, j] - pts[centre, j]
                dist_sq += diff * diff
            d_sq[i] = min(d_sq[i], dist_sq)
    return chosen


def _assign_bounded(pts: np.ndarray, centers: np.ndarray, limit: int) -> np.ndarray:
    """Label (s,) of each row of ``pts`` (s, d): its nearest row of ``centers`` (m, d), except
    that no centre gets more than ``limit`` points (m * limit >= s); see "Bulk loading"."""
    labels, regret = _nearest_two(pts, np.ascontiguousarray(centers.T))
    counts = np.bincount(labels, minlength=len(centers))
    if counts.max() <= limit:
        return labels
    # Rank the members of each cluster by decreasing regret (ties by position).
    by_cluster = np.lexsort((-regret, labels))
    rank = np.empty(len(pts), dtype=np.int64)
    rank[by_cluster] = np.arange(len(pts)) - np.repeat(np.cumsum(counts) - counts, counts)
    moved = np.flatnonzero(rank >= limit)
    moved = moved[np.argsort(-regret[moved], kind="stable")]
    _move_to_nearest_with_room(pts, centers, moved, labels, np.minimum(counts, limit), limit)
    return labels


@njit(cache=True, nogil=True)
def _nearest_two(pts, centers_t):
    """For each row of ``pts`` (s, d), the nearest of the m >= 2 centres given as the columns
    of ``centers_t`` (d, m) (squared distances by differences; ties to the lowest), and its
    regret: squared distance to the second-nearest centre minus that to the nearest."""
    s, d = pts.shape
    m = centers_t.shape[1]
    labels = np.empty(s, np.int64)
    regret = np.empty(s, np.float64)
    dist_sq = np.empty(m, np.float64)
    for i in range(s):
        dist_sq[:] = 0.0
        for j in range(d):  # centres innermost: independent sums, so the loop vectorizes
            p = pts[i, j]
            for c in range(m):
                diff = p - centers_t[j, c]
                dist_sq[c] += diff * diff
        best, second, label = np.inf, np.inf, 0
        for c in range(m):
            if dist_sq[c] < best:
                best, second, label = dist_sq[c], best, c
            elif dist_sq[c] < second:
                second = dist_sq[c]
        labels[i] = label
        regret[i] = second - best
    return labels, regret


@njit(cache=True, nogil=True)
def _move_to_nearest_with_room(pts, centers, moved, labels, counts, limit):
    """Relabel each of ``moved`` (positions into ``pts``, in this order) to the nearest centre
    (squared distance by differences, ties to the lowest) whose count is below ``limit``."""
    m, d = centers.shape
    for i in moved:
        best, best_sq = -1, 0.0
        for c in range(m):
            if counts[c] >= limit:
                continue
            dist_sq = 0.0
            for j in range(d):
                diff = pts[i, j] - centers[c, j]
                dist_sq += diff * diff
            if best < 0 or dist_sq < best_sq:
                best, best_sq = c, dist_sq
        labels[i] = best
        counts[best] += 1


def _update_means(pts: np.ndarray, labels: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Lloyd update: the mean of each centre's points; centres without points stay."""
    counts = np.bincount(labels, minlength=len(centers))
    sums = _cluster_sums(pts, labels, len(centers))
    return np.where(counts[:, None] > 0, sums / np.maximum(counts, 1)[:, None], centers)


def _compact(labels: np.ndarray) -> np.ndarray:
    """Relabel cluster labels (s,) to 0..g-1 without gaps, keeping their order."""
    present = np.bincount(labels) > 0
    return (np.cumsum(present) - 1)[labels]


@njit(cache=True, nogil=True)
def _cluster_sums(pts, labels, g):
    """Sum (g, d) of the rows of ``pts`` (s, d) with each label (s,) in 0..g-1."""
    sums = np.zeros((g, pts.shape[1]))
    for i in range(pts.shape[0]):
        for j in range(pts.shape[1]):
            sums[labels[i], j] += pts[i, j]
    return sums


def _medoids(pts: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """For gap-free labels (s,), the position of the member nearest to each cluster's mean."""
    counts = np.bincount(labels)
    means = _cluster_sums(pts, labels, len(counts)) / counts[:, None]
    dist = _dist_to(pts, means[labels])
    by_cluster_then_dist = np.lexsort((dist, labels))
    starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
    return by_cluster_then_dist[starts]


def _dist_to(rows: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Exact-by-differences L2 distances (m,) from each row of ``rows`` (m, d) to ``y``
    ((d,) or (m, d) row-wise): :func:`smofinder.feature.distance.distance`, unit weights."""
    return distance(rows, y, 1.0)
