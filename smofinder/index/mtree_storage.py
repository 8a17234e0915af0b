"""The M-tree's flat arrays as a shard stores them: their names and types, and the checks
of arrays read from a file (:meth:`smofinder.index.mtree.MTree.from_arrays`)."""
from __future__ import annotations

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

# Number of principal axes of the projection tables (at most the dimension).
N_AXES = 16


# ---------------------------------------------------------------------- loading helpers

def check_points(points: np.ndarray) -> np.ndarray:
    points = np.asarray(points)
    if points.ndim != 2 or not np.issubdtype(points.dtype, np.floating):
        raise ValueError(f"points must be a 2-D float array, got {points.dtype} {points.shape}")
    if points.dtype not in (np.float32, np.float64) or not points.dtype.isnative:
        points = points.astype(np.float64)  # the compiled queries read native float32/64
    return points


def row_entry_map(entry_object: np.ndarray, entry_child: np.ndarray, n: int) -> np.ndarray:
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


def check_routing_points(entry_points: np.ndarray, a: dict[str, np.ndarray], row_entry: np.ndarray,
                          routing: np.ndarray, chunk: int = 1024) -> None:
    """Stored points in entry order: a routing entry's row (``routing``: :func:`validate_arrays`'s) is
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


def tree_height(node_count: np.ndarray, entry_child: np.ndarray) -> int:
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


def validate_arrays(a: dict[str, np.ndarray], n: int) -> np.ndarray:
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


def validate_tables(tables: dict[str, np.ndarray], a: dict[str, np.ndarray], shape: tuple[int, int],
                     finite: bool = True) -> None:
    """Stored projection tables of the right sizes for the tree ``a`` over points of ``shape``
    (and, with ``finite``, finite: :func:`tables_finite`); raises ValueError."""
    n, d = shape
    m = len(tables["proj_basis"]) // max(d, 1)  # the axes: at most N_AXES, d and n (a small sample has fewer)
    if m > min(N_AXES, d, n):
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
