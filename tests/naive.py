"""Slow, obvious reference implementations used to check the fast code.

Plain scans, no code shared with the package.
"""
from __future__ import annotations

import numpy as np


def brute_force_range(points: np.ndarray, q: np.ndarray,
                      radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(indices int64, distances float64) of all rows p of ``points`` (n, d) with
    ||q - p|| <= radius, sorted by distance, ties by index.  Scans every row."""
    dist = np.linalg.norm(np.asarray(points, dtype=np.float64) - np.asarray(q, dtype=np.float64),
                          axis=1)
    inside = np.flatnonzero(dist <= radius)
    order = sorted(inside.tolist(), key=lambda i: (dist[i], i))
    return np.array(order, dtype=np.int64), dist[order].astype(np.float64)


def brute_force_knn(points: np.ndarray, q: np.ndarray, k: int,
                    max_radius: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """The k rows of ``points`` (n, d) nearest to q with distance <= max_radius (fewer if
    fewer exist), as (indices int64, distances float64) sorted by distance, ties by index."""
    idx, dist = brute_force_range(points, q, max_radius)
    return idx[:k], dist[:k]
