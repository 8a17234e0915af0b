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

from functools import cached_property

import numpy as np

from smofinder.index.mtree_build import bulk_load, projection_arrays
from smofinder.index.mtree_search import knn_search, range_search
from smofinder.index.mtree_storage import (ARRAY_DTYPES, ARRAY_NAMES, FORMAT_VERSION, TABLE_DTYPES, TABLE_NAMES,
                                           check_points, check_routing_points, row_entry_map, tables_finite,
                                           tree_height, validate_arrays, validate_tables)

__all__ = ["ARRAY_DTYPES", "ARRAY_NAMES", "FORMAT_VERSION", "TABLE_DTYPES", "TABLE_NAMES", "MTree", "tables_finite"]

# Pruning bounds are lowered by this fraction of the distances they are built from.
_REL_TOL = 1e-9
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
        self.row_entry = row_entry_map(self._entry_object, self._entry_child, self.size) if row_entry is None else row_entry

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
        points = check_points(points)
        if int(capacity) != capacity or capacity < 2:
            raise ValueError(f"capacity must be an integer >= 2, got {capacity!r}")
        if not np.isfinite(points).all():
            raise ValueError("points must be finite")
        capacity = int(capacity)
        x = points.astype(np.float64, copy=False)
        arrays = bulk_load(x, capacity, np.random.default_rng(seed))
        arrays.update(projection_arrays(x, arrays, np.random.default_rng(0)))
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
            routing = validate_arrays(a, n)
            row_entry = row_entry_map(a["entry_object"], a["entry_child"], n)
            check_routing_points(entry, a, row_entry, routing)
        else:
            points = check_points(points)
            validate_arrays(a, len(points))
            entry, row_entry = np.ascontiguousarray(points[a["entry_object"]]), None
        shape = (int(a["meta"][2]), entry.shape[1])
        if all(name in arrays for name in TABLE_NAMES):
            tables = {name: np.asarray(arrays[name]).astype(TABLE_DTYPES[name], copy=False).ravel()
                      for name in TABLE_NAMES}
            validate_tables(tables, a, shape, finite_tables)
            a.update(tables)
        elif points is not None:
            a.update(projection_arrays(points.astype(np.float64, copy=False), a,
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
        return tree_height(self._node_count, self._entry_child)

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
        idx, dist, computed = range_search(q, radius, *self._flat, _REL_TOL, _PROJ_TOL)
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
        idx, dist, computed = knn_search(q, k, max_radius, *self._flat, _REL_TOL, _PROJ_TOL)
        self.n_distances += computed
        return idx, dist

    # ------------------------------------------------------------------ internals

    def _check_query(self, q: np.ndarray) -> np.ndarray:
        q = np.ascontiguousarray(q, dtype=np.float64)
        if q.shape != (self._shape[1],):
            raise ValueError(f"query must have shape ({self._shape[1]},), got {q.shape}")
        return q
