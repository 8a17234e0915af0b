"""The ``posH93`` and ``posH93rel`` features (SPEC §3b): the root and every
bone end in the heading frame — position on the floor and heading removed,
height kept (``posH93rel``: the root's height removed too) — divided by the
leg length ``length_lfemur + length_ltibia``: ``(n_frames, 93)``, x, y, z per point.

The heading frame's x axis is the horizontal direction from the right hip
joint to the left (x when the hips are level with each other), y is up, z
their cross product.
"""
from __future__ import annotations

import numpy as np

from smofinder.formats.asf import Skeleton


def heading_positions(skeleton: Skeleton, p: np.ndarray, relative: bool) -> np.ndarray:
    """``(n_frames, 3 · (1 + n_bones))`` from the points ``p`` ``(n_frames, 1 + n_bones, 3)``, y up."""
    a = p[:, 1 + skeleton.bone_index["lhipjoint"]] - p[:, 1 + skeleton.bone_index["rhipjoint"]]
    a[:, 1] = 0.0
    norm = np.linalg.norm(a, axis=1, keepdims=True)
    a = np.where(norm < 1e-6, np.array([1.0, 0.0, 0.0]), a / np.where(norm < 1e-6, 1.0, norm))
    up = np.array([0.0, 1.0, 0.0])
    side = np.cross(a, up)
    origin = p[:, 0].copy()
    if not relative:
        origin[:, 1] = 0.0
    v = p - origin[:, None, :]
    frame = np.stack([a, np.broadcast_to(up, a.shape), side], axis=2)  # H, columns (n, 3, 3)
    local = np.einsum("nij,npi->npj", frame, v)  # Hᵀ v for every point
    return (local / skeleton.leg_length).reshape(len(p), -1)
