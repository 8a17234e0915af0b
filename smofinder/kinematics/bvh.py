"""Forward kinematics of a BVH skeleton driven by its motion.

Every node ``j`` (joint or End Site) has a local rotation ``R_j``, its
rotation channels composed in the order the file lists them
(``Zrotation Yrotation Xrotation`` is ``R = Rz · Ry · Rx``, degrees), and a
local translation ``t_j``: its ``OFFSET``, each component replaced by the
frame's position channel where it has one (position channels give the
joint's place in its parent's frame, as on a root).  Then::

    G_j = G_parent · R_j          (G_root = R_root)
    p_j = p_parent + G_parent · t_j   (p_root = t_root)

in the file's own units and axes.  The skeleton is flattened into tables
once per call and one compiled loop (numba) runs over frames × nodes, as for
ASF skeletons (:mod:`smofinder.kinematics.asf`).

:func:`has_tpose_row` decides whether row 1 of a file is a T-pose added by
the cgspeed conversions of the CMU database (see :func:`smofinder.motions.load.read_bvh`).
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from smofinder.core.compiled import njit
from smofinder.kinematics.rotations import axis_rotation_into, mul_into

if TYPE_CHECKING:
    from smofinder.formats.bvh import BVHMotion, BVHSkeleton

TPOSE_WINDOW = 120  # rows after row 2 that the T-pose test compares with
TPOSE_RATIO = 3.0  # the jump to row 2 against the 95th percentile of the next changes
TPOSE_SIZE = 0.1  # the jump to row 2 against the body's size


def _tables(skeleton: "BVHSkeleton") -> tuple[np.ndarray, ...]:
    """Per node: ``parent`` (J,), ``offset`` (J, 3), ``rot_col`` / ``rot_axis``
    (J, 3) the rotation channels' columns and axes in file order (-1 pads),
    ``pos_col`` (J, 3) the column of each axis's position channel (-1: none)."""
    n = len(skeleton.joints)
    parent = np.array([j.parent for j in skeleton.joints], dtype=np.int64)
    offset = np.array([j.offset for j in skeleton.joints], dtype=np.float64).reshape(n, 3)
    rot_col, rot_axis, pos_col = (np.full((n, 3), -1, dtype=np.int64) for _ in range(3))
    for i, joint in enumerate(skeleton.joints):
        k = 0
        for c, channel in enumerate(joint.channels):
            axis = "XYZ".index(channel[0])
            if channel.endswith("position"):
                pos_col[i, axis] = joint.column + c
            else:
                rot_col[i, k], rot_axis[i, k] = joint.column + c, axis
                k += 1
    return parent, offset, rot_col, rot_axis, pos_col


@njit(cache=True, nogil=True)
def _forward(values, parent, offset, rot_col, rot_axis, pos_col, g, p):
    """G and p of every node for every frame (the formulas of the module docstring)."""
    r, e, tmp, t = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3)), np.empty(3)
    for f in range(values.shape[0]):
        for j in range(parent.shape[0]):
            r[:] = 0.0
            r[0, 0] = r[1, 1] = r[2, 2] = 1.0
            for k in range(3):  # R = R_first · R_second · R_third: right-multiply in file order
                c = rot_col[j, k]
                if c < 0:
                    break
                axis_rotation_into(rot_axis[j, k], values[f, c] * (np.pi / 180.0), e)
                mul_into(r, e, tmp)
                r[:] = tmp
            for i in range(3):
                t[i] = values[f, pos_col[j, i]] if pos_col[j, i] >= 0 else offset[j, i]
            q = parent[j]
            if q < 0:
                g[f, j] = r
                p[f, j] = t
                continue
            for a_ in range(3):
                p[f, j, a_] = p[f, q, a_] + g[f, q, a_, 0] * t[0] + g[f, q, a_, 1] * t[1] + g[f, q, a_, 2] * t[2]
                for b_ in range(3):
                    g[f, j, a_, b_] = g[f, q, a_, 0] * r[0, b_] + g[f, q, a_, 1] * r[1, b_] + g[f, q, a_, 2] * r[2, b_]


def forward(skeleton: "BVHSkeleton", motion: "BVHMotion") -> tuple[np.ndarray, np.ndarray]:
    """World rotations ``(n_frames, n_nodes, 3, 3)`` and points
    ``(n_frames, n_nodes, 3)`` of every node, in :attr:`BVHSkeleton.joints` order."""
    n, nodes = motion.n_frames, len(skeleton.joints)
    g, p = np.empty((n, nodes, 3, 3)), np.empty((n, nodes, 3))
    _forward(np.ascontiguousarray(motion.values, dtype=np.float64), *_tables(skeleton), g, p)
    return g, p


def positions(skeleton: "BVHSkeleton", motion: "BVHMotion") -> np.ndarray:
    """World points of every node ``(n_frames, n_nodes, 3)``, file units and
    axes, in the order of :attr:`BVHSkeleton.joint_names`."""
    return forward(skeleton, motion)[1]


def unusable_positions(skeleton: "BVHSkeleton", motion: "BVHMotion") -> dict[int, str]:
    """The joints below the top whose position channels break the body, each with why:
    channels near zero where the ``OFFSET`` is not (offsets the channels were meant to add
    to), or channels that hold world positions (over twice the ``OFFSET``, and nearer the
    parent's world place than their own length: a thorax written where the pelvis is in the
    world).  Their offsets are the bones.  Medians over the frames."""
    found = [(k, cols) for k, joint in enumerate(skeleton.joints[1:], 1)
             if (cols := _position_columns(joint)) is not None]
    if not found or not motion.n_frames:
        return {}
    p = None
    out = {}
    for k, cols in found:
        joint = skeleton.joints[k]
        t = motion.values[:, cols]
        length = float(np.median(np.linalg.norm(t, axis=1)))
        offset = float(np.linalg.norm(joint.offset))
        if offset > 0 and length < 0.05 * offset:
            out[k] = "near zero"
        elif length > 2 * offset:
            if p is None:
                p = forward(skeleton, motion)[1]
            if float(np.median(np.linalg.norm(t - p[:, joint.parent], axis=1))) < 0.5 * length:
                out[k] = "world positions"
    return out


def _position_columns(joint) -> list[int] | None:
    """The columns of a joint's X, Y and Z position channels, ``None`` unless it has all three."""
    cols = {c[0]: joint.column + i for i, c in enumerate(joint.channels) if c.endswith("position")}
    return [cols[a] for a in "XYZ"] if len(cols) == 3 else None


def rest_pose(skeleton: "BVHSkeleton") -> np.ndarray:
    """Points of every node ``(n_nodes, 3)`` in the skeleton's rest pose, as a body is judged
    from it: the file's rest row where it has one (:attr:`BVHSkeleton.rest`, glTF and FBX),
    else every rotation 0 with each joint at its ``OFFSET``, except a joint below the top
    with position channels that carries a third of the skeleton or more and whose ``OFFSET``
    is longer than the whole of the skeleton below it: the channels override that offset in
    every frame, and such a joint (the hips under a root on the ground, exported with the
    first frame's place) is put at its parent."""
    if skeleton.rest is not None:
        return forward_row(skeleton, skeleton.rest)
    p = rest_positions(skeleton)
    n = len(skeleton.joints)
    low, high = p.copy(), p.copy()
    for k in range(n - 1, 0, -1):  # the extent of each subtree, children after parents
        q = skeleton.joints[k].parent
        low[q], high[q] = np.minimum(low[q], low[k]), np.maximum(high[q], high[k])
    offsets = np.array([j.offset for j in skeleton.joints], dtype=np.float64).reshape(n, 3)
    size = np.ones(n, dtype=int)
    for k in range(n - 1, 0, -1):
        size[skeleton.joints[k].parent] += size[k]
    for k, joint in enumerate(skeleton.joints[1:], 1):
        if (_position_columns(joint) is not None and 3 * size[k] >= n
                and np.linalg.norm(joint.offset) > np.ptp(np.stack([low[k], high[k]]), axis=0).max()):
            offsets[k] = 0.0
    out = np.zeros((n, 3))
    for k, joint in enumerate(skeleton.joints):
        out[k] = offsets[k] + (out[joint.parent] if joint.parent >= 0 else 0.0)
    return out


def forward_rows(skeleton: "BVHSkeleton", values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`forward` of rows of channel values ``(n, n_channels)``."""
    values = np.ascontiguousarray(np.asarray(values, dtype=np.float64).reshape(-1, skeleton.n_channels))
    g, p = np.empty((len(values), len(skeleton.joints), 3, 3)), np.empty((len(values), len(skeleton.joints), 3))
    _forward(values, *_tables(skeleton), g, p)
    return g, p


def forward_row(skeleton: "BVHSkeleton", row: np.ndarray) -> np.ndarray:
    """Points of every node ``(n_nodes, 3)`` for one row of channel values ``(n_channels,)``."""
    return forward_rows(skeleton, row)[1][0]


def rest_positions(skeleton: "BVHSkeleton") -> np.ndarray:
    """Points of every node ``(n_nodes, 3)`` with all rotations 0 and every
    joint at its ``OFFSET``."""
    p = np.zeros((len(skeleton.joints), 3))
    for j, joint in enumerate(skeleton.joints):
        p[j] = joint.offset + (p[joint.parent] if joint.parent >= 0 else 0.0)
    return p


def has_tpose_row(skeleton: "BVHSkeleton", motion: "BVHMotion") -> bool:
    """Whether row 1 is an added T-pose: root rotation exactly 0 and a pose
    jump to row 2 of more than :data:`TPOSE_SIZE` of the body's size and
    :data:`TPOSE_RATIO` times the 95th percentile of the changes between the
    next :data:`TPOSE_WINDOW` rows."""
    if motion.n_frames < 3:
        return False
    root = skeleton.joints[0]
    rot = [root.column + k for k, ch in enumerate(root.channels) if ch.endswith("rotation")]
    if np.any(motion.values[0, rot] != 0):
        return False
    g, p = forward(skeleton, motion.slice(0, 2 + TPOSE_WINDOW))
    local = np.einsum("nji,npj->npi", g[:, 0], p - p[:, :1])  # points in the root's frame
    step = np.linalg.norm(np.diff(local, axis=0), axis=2).max(axis=1)
    size = np.ptp(local[1], axis=0).max()
    return bool(step[0] > TPOSE_SIZE * size and step[0] > TPOSE_RATIO * np.percentile(step[1:], 95))
