"""Static, bulk-loaded M-tree (Ciaccia, Patella & Zezula, VLDB 1997) under Euclidean L2.

The tree indexes the rows of a float array ``points`` of shape ``(n, d)``.  Callers
pre-scale features by ``sqrt(weights)``, so weighted L2 is plain L2 here.  Objects are
row indices into ``points``; the tree never copies the points themselves.

Structure
---------
Every node holds a contiguous run of *entries*.

* A routing entry (in an internal node) keeps a routing object ``o`` (a row index), the
  covering radius ``r(o)`` = the exact maximum of ``d(o, x)`` over all points ``x`` stored in
  its subtree, the distance ``d(o, p)`` to the routing object ``p`` of the parent node, and
  the id of its child node.
* A leaf entry keeps a data object ``o`` (a row index), ``d(o, p)`` to the parent routing
  object, radius 0 and child -1.  Every row of ``points`` is in exactly one leaf entry.

Entries of the root have no parent object; their ``entry_parent_dist`` is 0 and unused.
The build makes every routing object one of the points of its own subtree, but the
queries do not rely on that.

Flat layout (``to_arrays`` / ``from_arrays``; names in ``ARRAY_NAMES``)
-----------------------------------------------------------------------
``N`` is the number of nodes, ``E`` the number of entries (``n`` leaf entries plus one
routing entry per non-root node).  Nodes are numbered breadth-first, node 0 is the root,
and node ``i`` owns entries ``node_first[i] : node_first[i] + node_count[i]``; the runs are
laid out back to back in node order.

==================  =======  =====  =====================================================
name                dtype    shape  meaning
==================  =======  =====  =====================================================
meta                int64    (3,)   ``[FORMAT_VERSION, capacity, n]``
node_first          int64    (N,)   index of the node's first entry
node_count          int64    (N,)   number of entries of the node (0 only for an empty root)
node_is_leaf        bool     (N,)   True for leaves (entries are data objects)
entry_object        int64    (E,)   row index into ``points`` of the (routing or data) object
entry_radius        float64  (E,)   covering radius of a routing entry; 0.0 for leaf entries
entry_parent_dist   float64  (E,)   distance to the parent node's routing object (0.0 in root)
entry_child         int64    (E,)   child node id of a routing entry; -1 for leaf entries
==================  =======  =====  =====================================================

An empty tree (n = 0) is a single leaf root with no entries.

Bulk loading
------------
The tree is built top-down by recursive clustering, breadth-first.  A set of at most
``capacity`` points becomes a leaf.  A larger set of ``s`` points, which needs height
``h = ceil(log_capacity s)``, is split into ``m = min(capacity, ceil(s / capacity**(h-1)))``
clusters, so that leaves come out nearly full instead of as many tiny nodes:

1. seed ``m`` centres with k-means++ (D^2 sampling, seeded generator) on a random sample
   of ``_SAMPLE_PER_CENTER * m`` points of the set, and assign every point to its nearest
   centre;
2. refine with ``_REFINE_ROUNDS`` rounds of Lloyd iteration (centres = cluster means;
   empty clusters are dropped);
3. if fewer than two clusters remain (all points identical), split the set into ``m``
   equal contiguous chunks (in row order) instead;
4. route each cluster by its member nearest to the cluster mean (routing objects must be
   data points).

Every child set is therefore strictly smaller than its parent set, so the build terminates
on any input.  Covering radii and parent distances are computed exactly, by differences in
float64, from the final assignment.  All per-node work is vectorized with numpy.

Queries and pruning
-------------------
Query distances are computed in float64 by differences, ``sqrt(sum((x - q)**2))``.  For a
query ``q`` with search radius ``t`` (the range radius, or the current k-th distance in
kNN) and an entry ``e`` of a node whose routing object ``p`` has known ``d(q, p)``:

* parent-distance rule: if ``|d(q, p) - d(e, p)| - r(e) > t`` then ``e`` (and its whole
  subtree) is skipped *without* computing ``d(q, e)``;
* covering-radius rule: otherwise ``d(q, e)`` is computed (counted in ``n_distances``), and a
  routing entry's subtree is visited only if ``d(q, e) - r(e) <= t``; a leaf object is a
  result only if ``d(q, e) <= t``.

Both lower bounds are lowered by ``_REL_TOL`` times the sum of the distances they are
made of before being compared, so rounding can never prune a true result; the final
``d <= t`` test on a data object is exact, so answers equal a brute-force scan that uses
the same distance formula.  kNN is best-first (priority queue on the lower bound
``max(d(q, o) - r(o), 0)``), stops when the smallest bound exceeds the current k-th
distance, and breaks distance ties by row index, exactly like a sorted brute-force scan.
"""

from __future__ import annotations

import heapq
from collections import deque

import numpy as np

FORMAT_VERSION = 1

ARRAY_NAMES: tuple[str, ...] = (
    "meta",
    "node_first",
    "node_count",
    "node_is_leaf",
    "entry_object",
    "entry_radius",
    "entry_parent_dist",
    "entry_child",
)

ARRAY_DTYPES: dict[str, np.dtype] = {
    "meta": np.dtype(np.int64),
    "node_first": np.dtype(np.int64),
    "node_count": np.dtype(np.int64),
    "node_is_leaf": np.dtype(np.bool_),
    "entry_object": np.dtype(np.int64),
    "entry_radius": np.dtype(np.float64),
    "entry_parent_dist": np.dtype(np.float64),
    "entry_child": np.dtype(np.int64),
}

# Pruning bounds are lowered by this fraction of the distances they are built from.
_REL_TOL = 1e-9
# k-means++ seeding looks at this many sampled points per requested centre.
_SAMPLE_PER_CENTER = 16
# Lloyd iterations after seeding.
_REFINE_ROUNDS = 2
# Upper bound on the number of float64 cells of one point-to-centre distance block.
_BLOCK_CELLS = 1 << 22


class MTree:
    """Static M-tree over the rows of ``points`` (shape (n, d)) with Euclidean distance."""

    n_distances: int

    def __init__(self, points: np.ndarray, arrays: dict[str, np.ndarray]) -> None:
        """Wrap validated flat arrays (see ``ARRAY_NAMES``); use ``build`` or ``from_arrays``."""
        self._points = points
        self._capacity = int(arrays["meta"][1])
        self._node_first = arrays["node_first"]
        self._node_count = arrays["node_count"]
        self._node_is_leaf = arrays["node_is_leaf"]
        self._entry_object = arrays["entry_object"]
        self._entry_radius = arrays["entry_radius"]
        self._entry_parent_dist = arrays["entry_parent_dist"]
        self._entry_child = arrays["entry_child"]
        self._height = _tree_height(self._node_count, self._entry_child)
        # Python-int copies of the per-node arrays: cheaper to index in the query loops.
        self._first: list[int] = self._node_first.tolist()
        self._count: list[int] = self._node_count.tolist()
        self._leaf: list[bool] = self._node_is_leaf.tolist()
        self.n_distances = 0

    # ------------------------------------------------------------------ construction

    @classmethod
    def build(cls, points: np.ndarray, capacity: int = 32, seed: int = 0) -> "MTree":
        """Bulk-load a tree over ``points`` (n, d); nodes hold at most ``capacity`` (>= 2) entries.

        Deterministic for given points, capacity and seed.
        """
        points = _check_points(points)
        if int(capacity) != capacity or capacity < 2:
            raise ValueError(f"capacity must be an integer >= 2, got {capacity!r}")
        if not np.isfinite(points).all():
            raise ValueError("points must be finite")
        capacity = int(capacity)
        x = points.astype(np.float64, copy=False)
        arrays = _bulk_load(x, capacity, np.random.default_rng(seed))
        return cls(points, arrays)

    @classmethod
    def from_arrays(cls, points: np.ndarray, arrays: dict[str, np.ndarray]) -> "MTree":
        """Restore a tree from ``to_arrays()`` output over the same ``points`` (n, d)."""
        points = _check_points(points)
        missing = [name for name in ARRAY_NAMES if name not in arrays]
        if missing:
            raise ValueError(f"missing M-tree arrays: {missing}")
        a = {name: np.asarray(arrays[name]).astype(ARRAY_DTYPES[name]).ravel()
             for name in ARRAY_NAMES}
        _validate(a, len(points))
        return cls(points, a)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Flat arrays describing the tree (names ``ARRAY_NAMES``, dtypes ``ARRAY_DTYPES``)."""
        return {
            "meta": np.array([FORMAT_VERSION, self._capacity, self.size], dtype=np.int64),
            "node_first": self._node_first.copy(),
            "node_count": self._node_count.copy(),
            "node_is_leaf": self._node_is_leaf.copy(),
            "entry_object": self._entry_object.copy(),
            "entry_radius": self._entry_radius.copy(),
            "entry_parent_dist": self._entry_parent_dist.copy(),
            "entry_child": self._entry_child.copy(),
        }

    # ------------------------------------------------------------------ properties

    @property
    def size(self) -> int:
        """Number of indexed points n."""
        return len(self._points)

    @property
    def capacity(self) -> int:
        """Maximum number of entries per node."""
        return self._capacity

    @property
    def height(self) -> int:
        """Number of node levels on the longest root-to-leaf path (1 for a lone leaf root)."""
        return self._height

    def reset_counter(self) -> None:
        """Set ``n_distances`` back to 0."""
        self.n_distances = 0

    # ------------------------------------------------------------------ queries

    def range_query(self, q: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """All points with d(q, p) <= radius for a query q of shape (d,).

        Returns (indices int64 (m,), distances float64 (m,)), sorted by distance, ties by index.
        """
        q = self._check_query(q)
        radius = float(radius)
        if not radius >= 0:
            raise ValueError(f"radius must be >= 0, got {radius!r}")
        found_idx: list[np.ndarray] = []
        found_dist: list[np.ndarray] = []
        stack = [(0, 0.0)]  # (node id, distance from q to the node's routing object)
        while stack:
            node, d_parent = stack.pop()
            entries, dist = self._scan_node(node, q, d_parent, radius)
            if self._leaf[node]:
                hit = dist <= radius
                found_idx.append(self._entry_object[entries][hit])
                found_dist.append(dist[hit])
            else:
                visit = _covering_bound(dist, self._entry_radius[entries]) <= radius
                stack.extend(zip(self._entry_child[entries][visit].tolist(),
                                 dist[visit].tolist()))
        if not found_idx:
            return np.empty(0, np.int64), np.empty(0, np.float64)
        idx = np.concatenate(found_idx)
        dist = np.concatenate(found_dist)
        order = np.lexsort((idx, dist))
        return idx[order], dist[order]

    def knn_query(self, q: np.ndarray, k: int,
                  max_radius: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """The k nearest points to q (shape (d,)) with d(q, p) <= max_radius.

        Returns (indices int64 (m,), distances float64 (m,)) with m = min(k, #points within
        max_radius), sorted by distance, ties by index (the k smallest (distance, index)
        pairs).  Best-first search with a priority queue on max(d(q, o) - r(o), 0).
        """
        q = self._check_query(q)
        if int(k) != k or k < 0:
            raise ValueError(f"k must be a non-negative integer, got {k!r}")
        k = int(k)
        max_radius = float(max_radius)
        if not max_radius >= 0:
            raise ValueError(f"max_radius must be >= 0, got {max_radius!r}")
        # best: max-heap of the current k best as (-distance, -index).
        best: list[tuple[float, int]] = []
        # pending: min-heap of (lower bound, node id, distance from q to its routing object).
        pending: list[tuple[float, int, float]] = [(0.0, 0, 0.0)] if k > 0 else []

        def kth_distance() -> float:
            return -best[0][0] if len(best) == k else max_radius

        while pending:
            bound, node, d_parent = heapq.heappop(pending)
            if bound > kth_distance():
                break
            entries, dist = self._scan_node(node, q, d_parent, kth_distance())
            if self._leaf[node]:
                near = dist <= kth_distance()
                for d, obj in zip(dist[near].tolist(), self._entry_object[entries][near].tolist()):
                    if len(best) < k:
                        heapq.heappush(best, (-d, -obj))
                    elif (d, obj) < (-best[0][0], -best[0][1]):
                        heapq.heapreplace(best, (-d, -obj))
            else:
                lower = np.maximum(_covering_bound(dist, self._entry_radius[entries]), 0.0)
                keep = lower <= kth_distance()
                for item in zip(lower[keep].tolist(), self._entry_child[entries][keep].tolist(),
                                dist[keep].tolist()):
                    heapq.heappush(pending, item)
        result = sorted((-nd, -ni) for nd, ni in best)
        return (np.array([i for _, i in result], dtype=np.int64),
                np.array([d for d, _ in result], dtype=np.float64))

    # ------------------------------------------------------------------ internals

    def _check_query(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (self._points.shape[1],):
            raise ValueError(f"query must have shape ({self._points.shape[1]},), got {q.shape}")
        return q

    def _scan_node(self, node: int, q: np.ndarray, d_parent: float,
                   limit: float) -> tuple[np.ndarray | slice, np.ndarray]:
        """Entries of ``node`` surviving the parent-distance rule for search radius ``limit``
        (an index array or slice into the entry arrays), with their distances to q;
        ``d_parent`` is d(q, routing object of ``node``), unused at the root."""
        first = self._first[node]
        entries: np.ndarray | slice = slice(first, first + self._count[node])
        if node != 0:
            parent_dist = self._entry_parent_dist[entries]
            radius = self._entry_radius[entries]
            lower = (np.abs(d_parent - parent_dist) - radius
                     - _REL_TOL * (d_parent + parent_dist + radius))
            entries = np.flatnonzero(lower <= limit) + first
        rows = self._points[self._entry_object[entries]].astype(np.float64, copy=False)
        self.n_distances += len(rows)
        return entries, _dist_to(rows, q)


# ---------------------------------------------------------------------- distances

def _dist_to(rows: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Exact-by-differences L2 distances (m,) from each row of ``rows`` (m, d) to ``y``
    ((d,) or (m, d) row-wise)."""
    diff = rows - y
    return np.sqrt(np.square(diff).sum(axis=1))


def _covering_bound(dist: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Safe lower bound of d(q, x) over a subtree: d(q, o) - r(o), lowered by the tolerance."""
    return dist - radius - _REL_TOL * (dist + radius)


def _nearest_center(x: np.ndarray, centers: np.ndarray) -> np.ndarray:
    """Index (s,) of the nearest row of ``centers`` (m, d) for each row of ``x`` (s, d).

    Uses the ||x||^2 - 2 x.c + ||c||^2 expansion: fast, and rounding only affects which of
    two nearly equidistant centres is chosen, never correctness.
    """
    c_sq = np.einsum("ij,ij->i", centers, centers)
    labels = np.empty(len(x), dtype=np.int64)
    block = max(1, _BLOCK_CELLS // len(centers))
    for start in range(0, len(x), block):
        part = x[start:start + block]
        labels[start:start + block] = np.argmin(c_sq - 2.0 * (part @ centers.T), axis=1)
    return labels


# ---------------------------------------------------------------------- bulk loading

def _bulk_load(x: np.ndarray, capacity: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Breadth-first recursive clustering of the rows of x (n, d) into flat arrays."""
    node_first: list[int] = []
    node_count: list[int] = []
    node_is_leaf: list[bool] = []
    objects: list[np.ndarray] = []
    radii: list[np.ndarray] = []
    parent_dists: list[np.ndarray] = []
    children: list[np.ndarray] = []
    n_entries = 0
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
            groups, obj, radius = _split(x, members, capacity, rng)
            child = np.arange(n_nodes, n_nodes + len(groups), dtype=np.int64)
            n_nodes += len(groups)
            queue.extend(zip(groups, obj.tolist()))
        if parent >= 0:
            parent_dist = _dist_to(x[obj], x[parent])
        else:
            parent_dist = np.zeros(len(obj))
        node_first.append(n_entries)
        node_count.append(len(obj))
        node_is_leaf.append(is_leaf)
        objects.append(obj)
        radii.append(radius)
        parent_dists.append(parent_dist)
        children.append(child)
        n_entries += len(obj)
    return {
        "meta": np.array([FORMAT_VERSION, capacity, len(x)], dtype=np.int64),
        "node_first": np.array(node_first, dtype=np.int64),
        "node_count": np.array(node_count, dtype=np.int64),
        "node_is_leaf": np.array(node_is_leaf, dtype=np.bool_),
        "entry_object": np.concatenate(objects).astype(np.int64),
        "entry_radius": np.concatenate(radii).astype(np.float64),
        "entry_parent_dist": np.concatenate(parent_dists).astype(np.float64),
        "entry_child": np.concatenate(children).astype(np.int64),
    }


def _n_clusters(size: int, capacity: int) -> int:
    """Fan-out for a set of ``size`` > capacity points so that leaves come out nearly full."""
    subtree = capacity  # largest set a subtree one level lower can hold
    while subtree * capacity < size:
        subtree *= capacity
    return min(capacity, -(-size // subtree))


def _split(x: np.ndarray, members: np.ndarray, capacity: int,
           rng: np.random.Generator) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """Partition ``members`` (s,) into 2..capacity strictly smaller groups.

    Returns (member arrays of the groups, routing object per group (g,),
    exact covering radius per group (g,)).
    """
    pts = x[members]
    m = _n_clusters(len(members), capacity)
    means = pts[_seed_centers(pts, m, rng)]
    labels = _compact(_nearest_center(pts, means))
    for _ in range(_REFINE_ROUNDS):
        labels = _compact(_nearest_center(pts, _cluster_means(pts, labels)))
    if labels.max() == 0:
        labels = np.arange(len(pts)) * m // len(pts)
    centers = _medoids(pts, labels)
    order = np.argsort(labels, kind="stable")
    starts = np.concatenate(([0], np.cumsum(np.bincount(labels))[:-1]))
    dist = _dist_to(pts, pts[centers[labels]])
    radius = np.maximum.reduceat(dist[order], starts)
    groups = np.split(members[order], starts[1:])
    return groups, members[centers], radius


def _seed_centers(pts: np.ndarray, m: int, rng: np.random.Generator) -> np.ndarray:
    """Up to m distinct positions into pts chosen by k-means++ (D^2) on a random sample."""
    if len(pts) > _SAMPLE_PER_CENTER * m:
        sample = np.sort(rng.choice(len(pts), size=_SAMPLE_PER_CENTER * m, replace=False))
    else:
        sample = np.arange(len(pts))
    spts = pts[sample]
    chosen = [int(rng.integers(len(sample)))]
    d_sq = _dist_to(spts, spts[chosen[0]]) ** 2
    while len(chosen) < m:
        cumulative = np.cumsum(d_sq)
        if cumulative[-1] <= 0:  # every sampled point coincides with a centre
            break
        pick = int(np.searchsorted(cumulative, rng.random() * cumulative[-1], side="right"))
        pick = min(pick, len(sample) - 1)
        chosen.append(pick)
        d_sq = np.minimum(d_sq, _dist_to(spts, spts[pick]) ** 2)
    return sample[np.unique(chosen)]


def _compact(labels: np.ndarray) -> np.ndarray:
    """Relabel cluster labels (s,) to 0..g-1 without gaps, keeping their order."""
    present = np.bincount(labels) > 0
    return (np.cumsum(present) - 1)[labels]


def _cluster_means(pts: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Mean (g, d) of each cluster for gap-free labels (s,)."""
    g, d = labels.max() + 1, pts.shape[1]
    cell = (labels[:, None] * d + np.arange(d)).ravel()  # (cluster, coordinate) of each value
    sums = np.bincount(cell, weights=pts.ravel(), minlength=g * d).reshape(g, d)
    return sums / np.bincount(labels)[:, None]


def _medoids(pts: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """For gap-free labels (s,), the position of the member nearest to each cluster's mean."""
    dist = _dist_to(pts, _cluster_means(pts, labels)[labels])
    by_cluster_then_dist = np.lexsort((dist, labels))
    starts = np.concatenate(([0], np.cumsum(np.bincount(labels))[:-1]))
    return by_cluster_then_dist[starts]


# ---------------------------------------------------------------------- loading helpers

def _check_points(points: np.ndarray) -> np.ndarray:
    points = np.asarray(points)
    if points.ndim != 2 or not np.issubdtype(points.dtype, np.floating):
        raise ValueError(f"points must be a 2-D float array, got {points.dtype} {points.shape}")
    return points


def _tree_height(node_count: np.ndarray, entry_child: np.ndarray) -> int:
    """Number of levels, walking breadth-first from the root (contiguous entry layout).

    Assumes every node except the root is the child of exactly one routing entry.
    """
    owner = np.repeat(np.arange(len(node_count)), node_count)
    routing = entry_child >= 0
    height, level, seen = 0, np.array([0]), 0
    while level.size:
        height += 1
        seen += level.size
        level = entry_child[routing & np.isin(owner, level)]
    if seen != len(node_count):
        raise ValueError("M-tree arrays do not describe a single tree")
    return height


def _validate(a: dict[str, np.ndarray], n: int) -> None:
    """Cheap consistency checks of flat arrays against n points; raises ValueError."""
    meta = a["meta"].tolist()
    if len(meta) != 3 or meta[0] != FORMAT_VERSION or meta[1] < 2 or meta[2] != n:
        raise ValueError(f"M-tree meta {a['meta'].tolist()} does not match format "
                         f"{FORMAT_VERSION} with {n} points")
    n_nodes, n_ent = len(a["node_first"]), len(a["entry_object"])
    if n_nodes == 0 or len(a["node_count"]) != n_nodes or len(a["node_is_leaf"]) != n_nodes:
        raise ValueError("node arrays are empty or of different lengths")
    if any(len(a[name]) != n_ent for name in ("entry_radius", "entry_parent_dist", "entry_child")):
        raise ValueError("entry arrays have different lengths")
    counts = a["node_count"]
    if (counts < 0).any() or (counts > meta[1]).any() or counts.sum() != n_ent:
        raise ValueError("node_count is inconsistent with capacity or the entry arrays")
    if not np.array_equal(a["node_first"], np.cumsum(counts) - counts):
        raise ValueError("node entry runs are not laid out back to back")
    child, obj = a["entry_child"], a["entry_object"]
    leaf_entry = np.repeat(a["node_is_leaf"], counts)
    if (child[leaf_entry] != -1).any() \
            or not np.array_equal(np.sort(child[~leaf_entry]), np.arange(1, n_nodes)):
        raise ValueError("entry_child does not match node_is_leaf or does not reference "
                         "every non-root node exactly once")
    if ((obj < 0) | (obj >= n)).any() or leaf_entry.sum() != n:
        raise ValueError("entry_object is out of range or leaves do not hold n objects")
