"""Static, bulk-loaded M-tree (Ciaccia, Patella & Zezula, VLDB 1997) under Euclidean L2.

The tree indexes the rows of a float array ``points`` of shape ``(n, d)``.  Callers
pre-scale features by ``sqrt(weights)``, so weighted L2 is plain L2 here.  Objects are
row indices into ``points``; the queries read float32 and float64 rows in place, with no
copy (other float types and non-native byte orders are converted once, when the tree is
made).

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

An empty tree (n = 0) is a single leaf root with no entries.  The queries run on these
arrays plus tables derived from them and the points when a tree is built (``TABLE_NAMES``,
:meth:`MTree.tables`; stored beside the arrays by shards, recomputed by :meth:`from_arrays`
when they are not given): the *projection tables*, i.e. the mean ``mu`` and
``m = min(_N_AXES, d)`` orthonormal principal axes ``U`` (m, d) of a random sample of the
points (seed 0), every entry's object projected, ``U (o - mu)`` (float32, (E, m)), and per
node the box [lo, hi] (float32, rounded outwards, (N, m)) of its subtree's projections;
and the entries' objects' points in entry order (:attr:`MTree.entry_points`, (E, d)), so
that a node's points are contiguous rows (stored by shards too, and memory-mapped).

Bulk loading
------------
The tree is built top-down by recursive clustering, breadth-first, with cluster sizes
bounded so that the tree stays balanced.  With capacity ``c`` and fill factor
``g = _FILL``, a subtree of height ``h`` is given at most ``T(h)`` points, where
``T(1) = c`` and ``T(h) = floor(g * c * T(h - 1))``.  A set of at most ``c`` points becomes a
leaf.  A larger set of ``s`` points gets the smallest height ``h`` with ``s <= T(h)`` and is
split into ``m = min(c, ceil(s / (g * T(h - 1))))`` clusters of at most ``T(h - 1)`` points
each.  The bound leaves the clustering room (``m * T(h - 1) >= s / g``), and every cluster is
strictly smaller than its set because ``s > T(h - 1)``, so the build terminates on any
input.  The tree's height is at most the smallest ``H`` with ``n <= T(H)``, about
``1 + log_{g c}(n / c)``: for ``c = 32``, 3 levels up to 18,432 points and 4 up to 442,368,
i.e. ``ceil(log_c n)`` or one more up to 10**7 points; for ``c = 2``, a base-1.5 logarithm.
Leaves come out about ``g`` full on average.  One split:

1. seed ``m`` centres with k-means++ (D^2 sampling, seeded generator) on a random sample
   of ``_SAMPLE_PER_CENTER * m`` points of the set (centres are repeated if the sample has
   fewer than ``m`` distinct points);
2. assign every point to its nearest centre; then, in each cluster with more than
   ``T(h - 1)`` members, keep the ``T(h - 1)`` members with the largest regret (squared
   distance to the second-nearest centre minus that to the nearest; ties by position) and
   move the others, in order of decreasing regret, each to the nearest centre that still
   has room;
3. refine with ``_REFINE_ROUNDS`` rounds of Lloyd iteration (centres = cluster means, a
   centre without members stays put; the assignment of step 2 each time) and drop empty
   clusters;
4. route each cluster by its member nearest to the cluster mean (routing objects must be
   data points).

Identical points end up split among identical centres by the size bound alone, in row
order.  Covering radii and parent distances are computed exactly, by differences in
float64, from the final assignment.  The projection axes are the first ``m`` principal
axes of a random sample of ``_PCA_SAMPLE`` points (LAPACK's SVD, re-orthonormalized by QR;
the one step whose last bits may differ across LAPACK builds, which changes no answer).  Seeding, nearest-centre search, moves and cluster
sums run compiled (numba), with squared distances by differences and no matrix products,
so the build is deterministic for a given seed, also across BLAS builds and thread counts.

Queries and pruning
-------------------
Both queries are compiled with numba (``nogil``, cached on disk) and run on the flat arrays
with stacks and heaps preallocated per query.  The squared distance of a point to ``q`` is
summed in float64 over the differences ``x - q`` in the order numpy's pairwise summation
uses for rows of fewer than 128 values (eight interleaved partial sums), so for C-ordered
points and ``d < 128`` the distances are bit for bit those of
``np.linalg.norm(points - q, axis=1)``.  For a query ``q`` with search radius ``t`` (the range
radius, or the current k-th distance in kNN) and an entry ``e`` of a node whose routing
object ``p`` has known ``d(q, p)``:

* parent-distance rule: if ``|d(q, p) - d(e, p)| - r(e) > t`` then ``e`` (and its whole
  subtree) is skipped *without* computing ``d(q, e)``;
* projection rule: the query is projected once, ``y = U (q - mu)``; since the axes are
  orthonormal, ``|y - U (x - mu)| <= d(q, x)``, so a routing entry whose child's box
  ``[node_proj_lo, node_proj_hi]`` is farther than ``t`` from ``y`` is skipped, and so is a
  leaf entry whose ``entry_proj`` row is (the first ``_FIRST_AXES`` axes are summed first,
  and often suffice);
* covering-radius rule: the routing object's ``d(q, o)`` of a node is computed (counted in
  ``n_distances``) only when the node is taken from the stack or heap, and the node is
  expanded only if ``d(q, o) - r(o) <= t``; a leaf entry that passed the rules above gets
  its ``d(q, e)`` computed (counted) and is a result only if ``d(q, e) <= t``.

The parent-distance and covering-radius bounds are lowered by ``_REL_TOL`` times the sum of
the distances they are made of before being compared; the projection bounds must exceed
``t (1 + _REL_TOL)(1 + _PROJ_TOL) + _PROJ_TOL |q - mu|``, which covers the float32 storage of
the tables (relative error 2**-24 of ``|x - mu| <= |q - mu| + t`` for any ``x`` within ``t``)
and the float64 projections; so rounding can never prune a true result.  The square root
is taken for a leaf entry only if its squared distance is at most ``t**2 * (1 + _REL_TOL)``,
above which the rounded root is certainly greater than ``t``; the final ``d <= t`` test is
made on the rounded root, so answers equal a brute-force scan that uses the same distance
formula.  ``n_distances`` also counts the ``m`` projections of the query (each costs
what a distance does); a bound test costs ``m`` (or ``_FIRST_AXES``) subtractions and is
not counted.

The range query walks the tree depth-first from an array stack and heap-sorts its hits by
(distance, index).  kNN is best-first: pending nodes wait in an array min-heap keyed by the
lower bound ``max(d(q, o) - r(o), 0)`` of their subtree (ties by node id), the k best
(distance, index) pairs in an array max-heap whose top is the current k-th distance
(``max_radius`` until k points are found); the search stops when the smallest pending bound
exceeds it.  A node is pushed under the larger of its parent-distance and projection
bounds; when it comes up, its routing object's distance is computed, and if the
covering-radius bound ``d(q, o) - r(o)`` then exceeds the next pending bound the node is
pushed back under it (so each node enters the heap at most twice).  Best-first rather than depth-first branch-and-bound because it expands only
nodes whose bound is at most the *final* k-th distance, the fewest any search with these
bounds can expand up to ties (depth-first also expands nodes below an intermediate, larger
k-th distance), while a heap operation costs far less than the up to ``capacity`` distances of
an expanded node.  The stack and heap are sized by the node count (twice it for the heap).  Distance ties are broken by row index, exactly like a sorted
brute-force scan.
"""

from __future__ import annotations

import math
from collections import deque
from functools import cached_property

import numpy as np

from smofinder.core.compiled import njit
from smofinder.feature.distance import distance, sq_distance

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

# The projection tables: derived from the points and the tree when a tree is built (seed 0);
# stored beside the flat arrays by shards of format 2 (:meth:`MTree.tables`), recomputed when
# a tree is loaded without them (the same values: the same points and seed).
TABLE_NAMES: tuple[str, ...] = ("proj_mean", "proj_basis", "entry_proj", "node_proj_lo",
                                "node_proj_hi")
TABLE_DTYPES: dict[str, np.dtype] = {"proj_mean": np.dtype(np.float64), "proj_basis": np.dtype(np.float64),
                                     "entry_proj": np.dtype(np.float32), "node_proj_lo": np.dtype(np.float32),
                                     "node_proj_hi": np.dtype(np.float32)}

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
# Average fill of a cluster relative to its size bound (see "Bulk loading").
_FILL = 0.75
# k-means++ seeding looks at this many sampled points per requested centre.
_SAMPLE_PER_CENTER = 16
# Lloyd iterations after seeding.
_REFINE_ROUNDS = 2
# Number of principal axes of the projection tables (at most the dimension).
_N_AXES = 16
# The entry bound first sums this many axes and stops if that already prunes.
_FIRST_AXES = 8
# The principal axes come from a random sample of at most this many points.
_PCA_SAMPLE = 20_000
# Relative slack of the projection bounds: covers their float32 storage (2**-24 relative)
# and the rounding of the float64 projections.
_PROJ_TOL = 1e-6


class MTree:
    """Static M-tree over the rows of ``points`` (shape (n, d)) with Euclidean distance."""

    n_distances: int

    def __init__(self, entry_points: np.ndarray, arrays: dict[str, np.ndarray],
                 row_entry: np.ndarray | None = None) -> None:
        """Wrap validated flat arrays (see ``ARRAY_NAMES``) and the entries' objects in entry
        order, ``entry_points`` (E, d) (kept as given, not copied); use ``build`` or
        ``from_arrays`` (``row_entry``: :attr:`row_entry`, if known)."""
        self._shape = (int(arrays["meta"][2]), entry_points.shape[1])
        self._capacity = int(arrays["meta"][1])
        self._node_first = arrays["node_first"]
        self._node_count = arrays["node_count"]
        self._node_is_leaf = arrays["node_is_leaf"]
        self._entry_object = arrays["entry_object"]
        self._entry_radius = arrays["entry_radius"]
        self._entry_parent_dist = arrays["entry_parent_dist"]
        self._entry_child = arrays["entry_child"]
        self._proj = {name: arrays[name] for name in TABLE_NAMES}
        d = entry_points.shape[1]
        m = len(self._proj["proj_basis"]) // max(1, d)
        # In memory only: the routing entry above each node, and 2-D views of the
        # projection tables, so that a node's entries are read from contiguous rows.
        node_entry = np.full(len(self._node_first), -1, dtype=np.int64)
        routing = np.flatnonzero(self._entry_child >= 0)
        node_entry[self._entry_child[routing]] = routing
        self._flat = (
            entry_points,
            self._proj["proj_mean"], self._proj["proj_basis"].reshape(m, d),
            self._node_first, self._node_count, self._node_is_leaf, node_entry,
            self._entry_object, self._entry_radius, self._entry_parent_dist, self._entry_child,
            self._proj["entry_proj"].reshape(len(self._entry_object), m),
            self._proj["node_proj_lo"].reshape(len(self._node_first), m),
            self._proj["node_proj_hi"].reshape(len(self._node_first), m),
        )
        self.n_distances = 0
        self.row_entry = _row_entry(self._entry_object, self._entry_child, self.size) if row_entry is None else row_entry

    @property
    def entry_points(self) -> np.ndarray:
        """The points in entry order ``(E, d)``: row ``row_entry[i]`` is point ``i`` (the
        same values, so distances to them are the distances to the points)."""
        return self._flat[0]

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
        arrays.update(_projection_arrays(x, arrays, np.random.default_rng(0)))
        return cls(np.ascontiguousarray(points[arrays["entry_object"]]), arrays)

    @classmethod
    def from_arrays(cls, points: np.ndarray | None, arrays: dict[str, np.ndarray],
                    finite_tables: bool = True) -> "MTree":
        """Restore a tree from ``to_arrays()`` output over the same ``points`` (n, d), with
        the projection tables of :meth:`tables` if ``arrays`` holds them (checked; that
        their values are finite only with ``finite_tables``, else the caller checks it),
        else recomputed (as ``build`` made them).  With ``points`` ``None``, ``arrays`` holds
        the points in entry order as ``entry_points`` (E, d) float32 or float64
        (:attr:`entry_points`, checked and kept as given: a memory map stays one)."""
        missing = [name for name in ARRAY_NAMES if name not in arrays]
        if points is None and "entry_points" not in arrays:
            missing.append("entry_points")
        if missing:
            raise ValueError(f"missing M-tree arrays: {missing}")
        a = {name: np.asarray(arrays[name]).astype(ARRAY_DTYPES[name], copy=False).ravel()
             for name in ARRAY_NAMES}
        if points is None:
            entry = np.asarray(arrays["entry_points"])
            if (entry.ndim != 2 or entry.dtype not in (np.float32, np.float64) or not entry.dtype.isnative
                    or not entry.flags.c_contiguous or len(entry) != len(a["entry_object"])):
                raise ValueError(f"M-tree entry_points are {entry.dtype} {entry.shape}, not C-ordered native "
                                 f"float32 or float64 rows, one per entry ({len(a['entry_object'])})")
            n = int(a["meta"][2]) if len(a["meta"]) == 3 else -1
            routing = _validate(a, n)
            row_entry = _row_entry(a["entry_object"], a["entry_child"], n)
            _check_routing_points(entry, a, row_entry, routing)
        else:
            points = _check_points(points)
            _validate(a, len(points))
            entry, row_entry = np.ascontiguousarray(points[a["entry_object"]]), None
        shape = (int(a["meta"][2]), entry.shape[1])
        if all(name in arrays for name in TABLE_NAMES):
            tables = {name: np.asarray(arrays[name]).astype(TABLE_DTYPES[name], copy=False).ravel()
                      for name in TABLE_NAMES}
            _validate_tables(tables, a, shape, finite_tables)
            a.update(tables)
        elif points is not None:
            a.update(_projection_arrays(points.astype(np.float64, copy=False), a,
                                        np.random.default_rng(0)))
        else:
            raise ValueError(f"missing M-tree arrays: {[name for name in TABLE_NAMES if name not in arrays]}")
        return cls(entry, a, row_entry)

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

    def tables(self) -> dict[str, np.ndarray]:
        """The projection tables (names ``TABLE_NAMES``, dtypes ``TABLE_DTYPES``, flat), which
        :meth:`from_arrays` takes instead of recomputing them."""
        return {name: self._proj[name] for name in TABLE_NAMES}

    # ------------------------------------------------------------------ properties

    @property
    def size(self) -> int:
        """Number of indexed points n."""
        return self._shape[0]

    @property
    def capacity(self) -> int:
        """Maximum number of entries per node."""
        return self._capacity

    @cached_property
    def height(self) -> int:
        """Number of node levels on the longest root-to-leaf path (1 for a lone leaf root)."""
        return _tree_height(self._node_count, self._entry_child)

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
        idx, dist, computed = _range_search(q, radius, *self._flat, _REL_TOL, _PROJ_TOL)
        self.n_distances += computed
        return idx, dist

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
        max_radius = float(max_radius)
        if not max_radius >= 0:
            raise ValueError(f"max_radius must be >= 0, got {max_radius!r}")
        k = min(int(k), self.size)
        idx, dist, computed = _knn_search(q, k, max_radius, *self._flat, _REL_TOL, _PROJ_TOL)
        self.n_distances += computed
        return idx, dist

    # ------------------------------------------------------------------ internals

    def _check_query(self, q: np.ndarray) -> np.ndarray:
        q = np.ascontiguousarray(q, dtype=np.float64)
        if q.shape != (self._shape[1],):
            raise ValueError(f"query must have shape ({self._shape[1]},), got {q.shape}")
        return q


# ---------------------------------------------------------------------- compiled queries
#
# The searches take the query, the fourteen arrays of ``MTree._flat``, ``_REL_TOL`` as ``tol``
# and ``_PROJ_TOL`` as ``ptol``, and return (indices, distances, number of distances computed).

@njit(cache=True, nogil=True, inline="always")
def _sq_dist(points, row, q, unit):
    """Squared L2 distance in float64 from ``points[row]`` to ``q`` (d,), by the exact
    contract of :func:`smofinder.feature.distance.sq_distance` (``unit``: d weights of 1)."""
    return sq_distance(points[row], q, unit)


@njit(cache=True, nogil=True, inline="always")
def _sq_limit(t, tol):
    """A squared distance above this has a rounded square root certainly > t (>= 0); no
    limit for a tiny positive t, whose square would lose precision to underflow."""
    if 0.0 < t < 1e-150:
        return np.inf
    return t * t * (1.0 + tol)


@njit(cache=True, nogil=True, inline="always")
def _parent_bound(d_parent, parent_dist, radius, tol):
    """Safe lower bound of d(q, x) over an entry's subtree from the parent distances alone."""
    return abs(d_parent - parent_dist) - radius - tol * (d_parent + parent_dist + radius)


@njit(cache=True, nogil=True, inline="always")
def _routing_bound(node, ordered, q, unit, node_entry, entry_radius, tol):
    """``(d(q, o), lower bound of d(q, x) over the subtree)`` of the routing object ``o`` above ``node``."""
    d = math.sqrt(_sq_dist(ordered, node_entry[node], q, unit))
    r = entry_radius[node_entry[node]]
    return d, d - r - tol * (d + r)


@njit(cache=True, nogil=True, inline="always")
def _pair_less(d1, i1, d2, i2):
    return d1 < d2 or (d1 == d2 and i1 < i2)


@njit(cache=True, nogil=True)
def _max_heap_up(dist, idx, pos):
    """Restore the max-heap on (dist, idx) after the pair at ``pos`` grew or was appended."""
    d, i = dist[pos], idx[pos]
    while pos > 0:
        up = (pos - 1) // 2
        if not _pair_less(dist[up], idx[up], d, i):
            break
        dist[pos], idx[pos] = dist[up], idx[up]
        pos = up
    dist[pos], idx[pos] = d, i


@njit(cache=True, nogil=True)
def _max_heap_down(dist, idx, pos, size):
    """Restore the max-heap on (dist, idx)[:size] after the pair at ``pos`` shrank."""
    d, i = dist[pos], idx[pos]
    while True:
        child = 2 * pos + 1
        if child >= size:
            break
        if child + 1 < size and _pair_less(dist[child], idx[child],
                                           dist[child + 1], idx[child + 1]):
            child += 1
        if not _pair_less(d, i, dist[child], idx[child]):
            break
        dist[pos], idx[pos] = dist[child], idx[child]
        pos = child
    dist[pos], idx[pos] = d, i


@njit(cache=True, nogil=True)
def _sort_max_heap(dist, idx, size):
    """Turn the max-heap (dist, idx)[:size] into ascending (dist, idx) order in place."""
    for end in range(size - 1, 0, -1):
        dist[0], dist[end] = dist[end], dist[0]
        idx[0], idx[end] = idx[end], idx[0]
        _max_heap_down(dist, idx, 0, end)


@njit(cache=True, nogil=True)
def _min_heap_push(key, node, value, size, new_key, new_node, new_value):
    """Push a triple on the min-heap on (key, node)[:size]; returns the new size."""
    pos = size
    while pos > 0:
        up = (pos - 1) // 2
        if key[up] < new_key or (key[up] == new_key and node[up] < new_node):
            break
        key[pos], node[pos], value[pos] = key[up], node[up], value[up]
        pos = up
    key[pos], node[pos], value[pos] = new_key, new_node, new_value
    return size + 1


@njit(cache=True, nogil=True)
def _min_heap_pop(key, node, value, size):
    """Remove the top of the min-heap on (key, node)[:size] (read it first); returns the new
    size."""
    size -= 1
    k, nd, v = key[size], node[size], value[size]
    pos = 0
    while True:
        child = 2 * pos + 1
        if child >= size:
            break
        right = child + 1
        if right < size and (key[right] < key[child]
                             or (key[right] == key[child] and node[right] < node[child])):
            child = right
        if k < key[child] or (k == key[child] and nd < node[child]):
            break
        key[pos], node[pos], value[pos] = key[child], node[child], value[child]
        pos = child
    key[pos], node[pos], value[pos] = k, nd, v
    return size


@njit(cache=True, nogil=True, inline="always")
def _entry_bound_sq(table, row, yq, limit_sq, first):
    """Squared distance of the projection ``yq`` to the stored projection ``table[row]``;
    if the first ``first`` axes already sum to more than ``limit_sq``, that partial sum."""
    s = 0.0
    for i in range(first):
        diff = yq[i] - np.float64(table[row, i])
        s += diff * diff
    if s > limit_sq:
        return s
    for i in range(first, yq.shape[0]):
        diff = yq[i] - np.float64(table[row, i])
        s += diff * diff
    return s


@njit(cache=True, nogil=True, inline="always")
def _box_bound_sq(lo, hi, node, yq):
    """Squared distance of the projection ``yq`` to the node's box [lo, hi]."""
    s = 0.0
    for i in range(yq.shape[0]):
        gap = max(np.float64(lo[node, i]) - yq[i], yq[i] - np.float64(hi[node, i]), 0.0)
        s += gap * gap
    return s


@njit(cache=True, nogil=True, inline="always")
def _proj_limit(t, tol, ptol, q_norm):
    """A projection bound (not squared) above this proves the distances it bounds > t."""
    return t * (1.0 + tol) * (1.0 + ptol) + ptol * q_norm


@njit(cache=True, nogil=True, inline="always")
def _proj_lower(bound_sq, tol, ptol, q_norm):
    """A safe lower bound of the distances whose projection bound is ``bound_sq`` (the
    inverse of ``_proj_limit``: above ``t`` exactly when ``sqrt(bound_sq)`` exceeds it)."""
    return max((math.sqrt(bound_sq) - ptol * q_norm) / ((1.0 + ptol) * (1.0 + tol)), 0.0)


@njit(cache=True, nogil=True)
def _project(mean, basis, q):
    """The projection (m,) of q - mean on the axes, and ||q - mean||."""
    m, d = basis.shape
    yq = np.zeros(m, np.float64)
    q_norm = 0.0
    for j in range(d):
        c = q[j] - mean[j]
        q_norm += c * c
        for i in range(m):
            yq[i] += basis[i, j] * c
    return yq, math.sqrt(q_norm)


@njit(cache=True, nogil=True, inline="always")
def _begin(q, t, mean, basis, node_count, node_lo, node_hi, tol, ptol):
    """What both searches start from for a query ``q`` and search radius ``t``: unit
    weights, the query's projection ``yq`` and its norm, the axes summed first, the squared
    projection limit, and whether the whole tree is pruned (empty, or its box too far)."""
    yq, q_norm = _project(mean, basis, q)
    p_lim = _proj_limit(t, tol, ptol, q_norm)
    p_lim_sq = p_lim * p_lim
    empty = node_count[0] == 0 or _box_bound_sq(node_lo, node_hi, 0, yq) > p_lim_sq
    return np.ones(q.shape[0]), yq, q_norm, min(_FIRST_AXES, yq.shape[0]), p_lim_sq, empty


@njit(cache=True, nogil=True)
def _range_search(q, radius, ordered, mean, basis, node_first, node_count, node_is_leaf,
                  node_entry, entry_object, entry_radius, entry_parent_dist, entry_child,
                  entry_proj, node_lo, node_hi, tol, ptol):
    n_nodes = node_first.shape[0]
    n = ordered.shape[0]
    stack_node = np.empty(n_nodes, np.int64)
    found_idx = np.empty(n, np.int64)
    found_dist = np.empty(n, np.float64)
    r_sq = _sq_limit(radius, tol)
    unit, yq, q_norm, first, p_lim_sq, empty = _begin(q, radius, mean, basis, node_count, node_lo, node_hi, tol, ptol)
    found, computed = 0, yq.shape[0]  # one projection costs what one distance does
    stack_node[0], top = 0, 0 if empty else 1
    while top > 0:
        top -= 1
        node = stack_node[top]
        has_parent = node != 0
        d_parent = 0.0
        if has_parent:  # the routing object's distance, computed only now the node is visited
            d_parent, lower = _routing_bound(node, ordered, q, unit, node_entry, entry_radius, tol)
            computed += 1
            if lower > radius:
                continue
        entries = range(node_first[node], node_first[node] + node_count[node])
        if node_is_leaf[node]:
            for e in entries:
                if has_parent and _parent_bound(d_parent, entry_parent_dist[e], 0.0, tol) > radius:
                    continue
                if _entry_bound_sq(entry_proj, e, yq, p_lim_sq, first) > p_lim_sq:
                    continue
                d_sq = _sq_dist(ordered, e, q, unit)
                computed += 1
                if d_sq <= r_sq:
                    d = math.sqrt(d_sq)
                    if d <= radius:
                        found_idx[found], found_dist[found] = entry_object[e], d
                        found += 1
        else:
            for e in entries:
                if has_parent and _parent_bound(d_parent, entry_parent_dist[e], entry_radius[e],
                                                tol) > radius:
                    continue
                child = entry_child[e]
                if _box_bound_sq(node_lo, node_hi, child, yq) > p_lim_sq:
                    continue
                stack_node[top] = child
                top += 1
    for pos in range(1, found):  # heapify, then sort
        _max_heap_up(found_dist, found_idx, pos)
    _sort_max_heap(found_dist, found_idx, found)
    return found_idx[:found].copy(), found_dist[:found].copy(), computed


@njit(cache=True, nogil=True)
def _knn_search(q, k, max_radius, ordered, mean, basis, node_first, node_count, node_is_leaf,
                node_entry, entry_object, entry_radius, entry_parent_dist, entry_child,
                entry_proj, node_lo, node_hi, tol, ptol):
    n_nodes = node_first.shape[0]
    best_idx = np.empty(k, np.int64)  # max-heap on (distance, index) of the best so far
    best_dist = np.empty(k, np.float64)
    if k == 0:
        return best_idx[:0].copy(), best_dist[:0].copy(), 0
    # min-heap on (lower bound, node id); a node may be pushed twice (see below)
    pend_bound = np.empty(2 * n_nodes, np.float64)
    pend_node = np.empty(2 * n_nodes, np.int64)
    pend_dist = np.empty(2 * n_nodes, np.float64)  # d(q, routing object of the node), -1 unknown
    t = max_radius  # the current k-th distance, max_radius until k points are found
    t_sq = _sq_limit(t, tol)
    unit, yq, q_norm, first, p_lim_sq, empty = _begin(q, t, mean, basis, node_count, node_lo, node_hi, tol, ptol)
    found, computed = 0, yq.shape[0]  # one projection costs what one distance does
    pending = _min_heap_push(pend_bound, pend_node, pend_dist, 0, 0.0, 0, 0.0)
    if empty:
        pending = 0
    while pending > 0:
        if pend_bound[0] > t:
            break
        node, d_parent, bound = pend_node[0], pend_dist[0], pend_bound[0]
        pending = _min_heap_pop(pend_bound, pend_node, pend_dist, pending)
        has_parent = node != 0
        if has_parent and d_parent < 0.0:
            # The routing object's distance, computed only when the node comes up.  If the
            # covering-radius bound it gives exceeds the next pending bound, the node goes
            # back into the heap under it, so nodes are still expanded in bound order.
            d_parent, lower = _routing_bound(node, ordered, q, unit, node_entry, entry_radius, tol)
            computed += 1
            if lower > t:
                continue
            if lower > bound and pending > 0 and (
                    lower > pend_bound[0] or (lower == pend_bound[0] and node > pend_node[0])):
                pending = _min_heap_push(pend_bound, pend_node, pend_dist, pending, lower, node,
                                         d_parent)
                continue
        start, stop = node_first[node], node_first[node] + node_count[node]
        if node_is_leaf[node]:
            for e in range(start, stop):
                if ((has_parent and _parent_bound(d_parent, entry_parent_dist[e], 0.0, tol) > t)
                        or _entry_bound_sq(entry_proj, e, yq, p_lim_sq, first) > p_lim_sq):
                    continue  # pruned by the parent distance or the projection, without computing it
                d_sq = _sq_dist(ordered, e, q, unit)
                computed += 1
                if d_sq > t_sq:
                    continue
                obj = entry_object[e]
                d = math.sqrt(d_sq)
                if found < k:
                    if d > t:
                        continue
                    best_dist[found], best_idx[found] = d, obj
                    _max_heap_up(best_dist, best_idx, found)
                    found += 1
                    if found < k:
                        continue
                elif _pair_less(d, obj, best_dist[0], best_idx[0]):
                    best_dist[0], best_idx[0] = d, obj
                    _max_heap_down(best_dist, best_idx, 0, k)
                else:
                    continue
                t = best_dist[0]
                t_sq = _sq_limit(t, tol)
                p_lim = _proj_limit(t, tol, ptol, q_norm)
                p_lim_sq = p_lim * p_lim
        else:
            for e in range(start, stop):
                lower = 0.0
                if has_parent:
                    lower = _parent_bound(d_parent, entry_parent_dist[e], entry_radius[e], tol)
                    if lower > t:
                        continue
                child = entry_child[e]
                box = _box_bound_sq(node_lo, node_hi, child, yq)
                if box > p_lim_sq:
                    continue
                lower = max(lower, _proj_lower(box, tol, ptol, q_norm))
                pending = _min_heap_push(pend_bound, pend_node, pend_dist, pending,
                                         lower, child, -1.0)
    _sort_max_heap(best_dist, best_idx, found)
    return best_idx[:found].copy(), best_dist[:found].copy(), computed


# ---------------------------------------------------------------------- projection tables

def _projection_arrays(x: np.ndarray, a: dict[str, np.ndarray],
                       rng: np.random.Generator) -> dict[str, np.ndarray]:
    """The projection tables of the tree ``a`` over x (n, d): the mean and the first
    ``_N_AXES`` principal axes of a random sample of x, every entry's object projected on
    them (float32, rounded to nearest) and every node's box of its subtree's projections
    (float32, rounded outwards)."""
    n, dim = x.shape
    m = min(_N_AXES, dim) if n else 0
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

def _bulk_load(x: np.ndarray, capacity: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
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


# ---------------------------------------------------------------------- loading helpers

def _check_points(points: np.ndarray) -> np.ndarray:
    points = np.asarray(points)
    if points.ndim != 2 or not np.issubdtype(points.dtype, np.floating):
        raise ValueError(f"points must be a 2-D float array, got {points.dtype} {points.shape}")
    if points.dtype not in (np.float32, np.float64) or not points.dtype.isnative:
        points = points.astype(np.float64)  # the compiled queries read native float32/64
    return points


def _row_entry(entry_object: np.ndarray, entry_child: np.ndarray, n: int) -> np.ndarray:
    """The leaf entry of every point ``(n,)``; ValueError unless the leaves hold
    every point (then, as they hold ``n`` entries, each once).  Written run of leaf
    entries by run of leaf entries (a few runs, breadth-first), from views: no
    temporary arrays of the entries' size, whose fresh memory costs more than the work."""
    leaf = (entry_child < 0).view(np.int8)
    edges = np.flatnonzero(np.diff(leaf, prepend=np.int8(0), append=np.int8(0)))  # where runs start and end
    row_entry = np.full(n, -1, dtype=np.int64)
    entries = _iota(len(entry_object))
    for a, b in zip(edges[::2].tolist(), edges[1::2].tolist()):
        row_entry[entry_object[a:b]] = entries[a:b]
    if n and row_entry.min() < 0:
        raise ValueError(f"M-tree leaves do not hold every point once (point {int(np.argmin(row_entry))} is in none)")
    return row_entry


_IOTA = np.arange(0, dtype=np.int64)


def _iota(n: int) -> np.ndarray:
    """``np.arange(n)`` (int64, read-only), a view of one array kept for the process."""
    global _IOTA
    if len(_IOTA) < n:
        _IOTA = np.arange(max(n, 2 * len(_IOTA)), dtype=np.int64)
        _IOTA.flags.writeable = False
    return _IOTA[:n]


def _check_routing_points(entry_points: np.ndarray, a: dict[str, np.ndarray], row_entry: np.ndarray,
                          routing: np.ndarray, chunk: int = 1024) -> None:
    """Stored points in entry order: a routing entry's row (``routing``: :func:`_validate`'s) is
    its object's (the leaf entry's) row; raises ValueError.  (Rows gathered ``chunk`` at a time
    into two small buffers: gathering them all at once costs more in fresh memory than in reading.)"""
    leaf_of = np.take(row_entry, np.take(a["entry_object"], routing))
    mine, theirs = (np.empty((min(chunk, len(routing)), entry_points.shape[1]), entry_points.dtype) for _ in range(2))
    for i in range(0, len(routing), chunk):
        m = min(chunk, len(routing) - i)
        np.take(entry_points, routing[i:i + m], axis=0, out=mine[:m])
        np.take(entry_points, leaf_of[i:i + m], axis=0, out=theirs[:m])
        if not np.array_equal(mine[:m], theirs[:m]):
            raise ValueError("M-tree entry_points: a routing entry's point is not its object's")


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


def _validate(a: dict[str, np.ndarray], n: int) -> np.ndarray:
    """Cheap consistency checks of flat arrays against n points; raises ValueError.  Returns
    the routing entries (those of the inner nodes), in order.
    (Passes over the entry arrays, which hold about n values, are few and make no masks of
    them: this runs at every open of a shard.)"""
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
    inner = np.flatnonzero(~a["node_is_leaf"])
    routing = _entries_of(a["node_first"], counts, inner)  # the routing entries (of inner nodes)
    inner_child = np.take(child, routing)
    # the routing entries reference every non-root node once, so none is -1 and every other entry must be
    if not np.array_equal(np.sort(inner_child), np.arange(1, n_nodes)) \
            or np.count_nonzero(child == -1) != n_ent - len(routing):
        raise ValueError("entry_child does not match node_is_leaf or does not reference "
                         "every non-root node exactly once")
    # children numbered after their node (breadth-first), so that the nodes make one tree:
    # each has one parent, of a smaller number, down from the root
    if (inner_child <= np.repeat(inner, counts[inner])).any():
        raise ValueError("M-tree arrays do not describe a single tree (a child numbered before its node)")
    if (n_ent and (obj.min() < 0 or obj.max() >= n)) or n_ent - len(routing) != n:
        raise ValueError("entry_object is out of range or leaves do not hold n objects")
    return routing


def _entries_of(node_first: np.ndarray, node_count: np.ndarray, nodes: np.ndarray) -> np.ndarray:
    """The entries of ``nodes`` (node numbers, in order), node after node ``(sum of their counts,)``."""
    count = node_count[nodes]
    run_start = np.cumsum(count) - count  # where each node's entries start in the output
    return np.arange(int(count.sum()), dtype=np.int64) + np.repeat(node_first[nodes] - run_start, count)


def _validate_tables(tables: dict[str, np.ndarray], a: dict[str, np.ndarray], shape: tuple[int, int],
                     finite: bool = True) -> None:
    """Stored projection tables of the right sizes for the tree ``a`` over points of ``shape``
    (and, with ``finite``, finite: :func:`tables_finite`); raises ValueError."""
    n, d = shape
    m = len(tables["proj_basis"]) // max(d, 1)  # the axes: at most _N_AXES, d and n (a small sample has fewer)
    if m > min(_N_AXES, d, n):
        raise ValueError(f"M-tree table proj_basis holds {m} axes of {d} values, more than the tree can have")
    want = {"proj_mean": d, "proj_basis": m * d, "entry_proj": len(a["entry_object"]) * m,
            "node_proj_lo": len(a["node_first"]) * m, "node_proj_hi": len(a["node_first"]) * m}
    for name, size in want.items():
        if len(tables[name]) != size:
            raise ValueError(f"M-tree table {name} has {len(tables[name])} values, the tree needs {size}")
    if finite and not tables_finite(tables):
        raise ValueError("M-tree projection tables are not finite")


def tables_finite(tables: dict[str, np.ndarray]) -> bool:
    """Whether the projection tables' values are finite (their boxes may be infinite: an empty node's)."""
    return all(np.isfinite(tables[name]).all() for name in ("proj_mean", "proj_basis", "entry_proj"))

