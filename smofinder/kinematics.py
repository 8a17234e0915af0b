"""Forward kinematics of an ASF skeleton driven by an AMC motion (SPEC §2).

Rotation matrices act on column vectors.  An Euler triple ``(a, b, c)`` in
order ``ABC`` is ``R = R_C(c) · R_B(b) · R_A(a)`` (first about A, then B, then
C, fixed axes).  For every bone ``b``::

    G_b = G_parent · C_b · M_b · C_bᵀ
    p_b = p_parent + length_b · G_b · direction_b

with ``C_b`` the ASF ``axis`` rotation and ``M_b`` the frame's dof rotation.
The root: ``G_root = C_root · M_root · C_rootᵀ`` and ``p_root`` = the AMC
``tx ty tz``.  Everything is computed for all frames at once; the only loop
is over the bones.

Joints are indexed as in :attr:`Skeleton.joint_names`: 0 is the root, joint
``i + 1`` is the end point of bone ``i`` (ASF ``:bonedata`` order).
"""
from __future__ import annotations

import numpy as np

from .amc import Motion
from .asf import Skeleton


def axis_rotations(axis: str, angles: np.ndarray) -> np.ndarray:
    """Rotations about one axis (``"X"``, ``"Y"`` or ``"Z"``): ``(n, 3, 3)`` for
    ``angles`` ``(n,)`` in radians."""
    c, s = np.cos(angles), np.sin(angles)
    r = np.zeros(angles.shape + (3, 3))
    i = "XYZ".index(axis.upper())
    j, k = (i + 1) % 3, (i + 2) % 3
    r[..., i, i] = 1.0
    r[..., j, j] = c
    r[..., k, k] = c
    r[..., j, k] = -s
    r[..., k, j] = s
    return r


def euler_rotations(angles: np.ndarray, order: str) -> np.ndarray:
    """``R = R_C(c) · R_B(b) · R_A(a)`` for ``angles`` ``(n, len(order))`` in
    radians, order e.g. ``"XYZ"`` (any subset of axes is allowed): ``(n, 3, 3)``."""
    angles = np.atleast_2d(np.asarray(angles, dtype=np.float64))
    r = np.broadcast_to(np.eye(3), (len(angles), 3, 3)).copy()
    for col, axis in enumerate(order):
        r = axis_rotations(axis, angles[:, col]) @ r
    return r


def _rotation_channels(channels: tuple[str, ...], values: np.ndarray, scale: float) -> tuple[np.ndarray, str]:
    cols = [i for i, ch in enumerate(channels) if ch in ("rx", "ry", "rz")]
    order = "".join(channels[i][1].upper() for i in cols)
    return values[:, cols] * scale, order


def global_rotations(skeleton: Skeleton, motion: Motion) -> np.ndarray:
    """World rotation ``G`` of the root and every bone: ``(n_frames, 1 + n_bones, 3, 3)``,
    joint order of :attr:`Skeleton.joint_names`."""
    n = motion.n_frames
    scale = np.pi / 180.0 if motion.angle_unit == "deg" else 1.0
    out = np.empty((n, 1 + len(skeleton.bones), 3, 3))

    c_root = euler_rotations(skeleton.root_orientation[None], skeleton.root_axis)[0]
    angles, order = _rotation_channels(skeleton.root_order, motion.values["root"], scale)
    out[:, 0] = c_root @ euler_rotations(angles, order) @ c_root.T

    for i in skeleton.topological_order:
        bone = skeleton.bones[i]
        parent = skeleton.parent[bone.name]
        g_parent = out[:, 0 if parent == "root" else 1 + skeleton.bone_index[parent]]
        if bone.rotation_dof:
            c = euler_rotations(bone.axis[None], bone.axis_order)[0]
            angles, order = _rotation_channels(bone.dof, motion.values[bone.name], scale)
            out[:, 1 + i] = g_parent @ (c @ euler_rotations(angles, order) @ c.T)
        else:
            out[:, 1 + i] = g_parent
    return out


def root_translation(skeleton: Skeleton, motion: Motion) -> np.ndarray:
    """``p_root`` ``(n_frames, 3)``: the AMC ``tx ty tz`` (0 for absent channels)."""
    p = np.zeros((motion.n_frames, 3))
    for col, ch in enumerate(skeleton.root_order):
        if ch in ("tx", "ty", "tz"):
            p[:, "xyz".index(ch[1])] = motion.values["root"][:, col]
    return p


def positions(skeleton: Skeleton, motion: Motion, rotations: np.ndarray | None = None) -> np.ndarray:
    """World points of the root and every bone's end: ``(n_frames, 1 + n_bones, 3)``,
    in ASF length units, joint order of :attr:`Skeleton.joint_names`.

    ``rotations`` may pass in :func:`global_rotations` already computed."""
    g = global_rotations(skeleton, motion) if rotations is None else rotations
    p = np.empty(g.shape[:2] + (3,))
    p[:, 0] = root_translation(skeleton, motion)
    for i in skeleton.topological_order:
        bone = skeleton.bones[i]
        parent = skeleton.parent[bone.name]
        p_parent = p[:, 0 if parent == "root" else 1 + skeleton.bone_index[parent]]
        p[:, 1 + i] = p_parent + bone.length * (g[:, 1 + i] @ bone.direction)
    return p
