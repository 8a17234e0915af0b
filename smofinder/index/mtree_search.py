"""The M-tree's compiled searches: range and k-nearest-neighbour queries over the flat
arrays of :class:`smofinder.index.mtree.MTree` (see its module docstring for the bounds)."""
from __future__ import annotations

import math

import numpy as np

from smofinder.core.compiled import njit
from smofinder.feature.distance import sq_distance

# The entry bound first sums this many axes and stops if that already prunes.
_FIRST_AXES = 8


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
def range_search(q, radius, ordered, mean, basis, node_first, node_count, node_is_leaf,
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


@njit(cache=True, nogil=True, inline="always")
def _offer(best_dist, best_idx, found, k, d, obj, t):
    """Point ``obj`` at distance ``d`` offered to the best ``found`` of :func:`knn_search` (a
    max-heap of at most ``k``, within ``t`` until full): ``(found, moved)``, ``moved`` when the
    k-th distance may have changed (the heap is full and took the point, or just filled)."""
    if found < k:
        if d > t:
            return found, False
        best_dist[found], best_idx[found] = d, obj
        _max_heap_up(best_dist, best_idx, found)
        return found + 1, found + 1 == k
    if _pair_less(d, obj, best_dist[0], best_idx[0]):
        best_dist[0], best_idx[0] = d, obj
        _max_heap_down(best_dist, best_idx, 0, k)
        return found, True
    return found, False


@njit(cache=True, nogil=True)
def knn_search(q, k, max_radius, ordered, mean, basis, node_first, node_count, node_is_leaf,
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
                found, moved = _offer(best_dist, best_idx, found, k, math.sqrt(d_sq), entry_object[e], t)
                if not moved:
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
