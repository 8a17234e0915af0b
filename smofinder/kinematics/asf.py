"""Forward kinematics of an ASF skeleton driven by an AMC motion (SPEC §2).

Rotation matrices act on column vectors.  An Euler triple ``(a, b, c)`` in
order ``ABC`` is ``R = R_C(c) · R_B(b) · R_A(a)`` (first about A, then B, then
C, fixed axes).  For every bone ``b``::

    G_b = G_parent · C_b · M_b · C_bᵀ
    p_b = p_parent + length_b · G_b · direction_b

with ``C_b`` the ASF ``axis`` rotation and ``M_b`` the frame's dof rotation.
The root: ``G_root = C_root · M_root · C_rootᵀ`` and ``p_root`` = the AMC
``tx ty tz``.  The skeleton is flattened into tables once per call and one
compiled loop (numba) runs over frames × joints: about 30 products of 3 × 3
matrices per joint and frame, which numpy's stacked ``matmul`` does about
ten times slower than straight compiled code.

Joints are indexed as in :attr:`Skeleton.joint_names`: 0 is the root, joint
``i + 1`` is the end point of bone ``i`` (ASF ``:bonedata`` order).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from smofinder.core.compiled import njit
from smofinder.formats.amc import Motion
from smofinder.formats.asf import Skeleton
from smofinder.kinematics.rotations import axis_rotation_into, euler_rotations, mul_into


@dataclass(frozen=True)
class Chain:
    """A skeleton as flat tables indexed by joint (0 = root, ``i + 1`` = bone ``i``).

    ``order`` (J,) the joints in topological order (root first), ``parent``
    (J,) the parent joint (-1 for the root), ``c`` (J, 3, 3) the axis
    rotation ``C``, ``axes`` (J, 3) the rotation channels' axes (0, 1, 2 for
    X, Y, Z; -1 pads), ``offset`` (J, 3) length · direction."""

    order: np.ndarray
    parent: np.ndarray
    c: np.ndarray
    axes: np.ndarray
    offset: np.ndarray


def chain(skeleton: Skeleton) -> Chain:
    """The flat tables of ``skeleton`` (see :class:`Chain`)."""
    parent, axes, offset = [-1], [_axes(skeleton.root_order)], [np.zeros(3)]
    c = [euler_rotations(skeleton.root_orientation[None], skeleton.root_axis)[0]]
    for bone in skeleton.bones:
        up = skeleton.parent[bone.name]
        parent.append(0 if up == "root" else 1 + skeleton.bone_index[up])
        c.append(euler_rotations(bone.axis[None], bone.axis_order)[0])
        axes.append(_axes(bone.dof))
        offset.append(bone.length * np.asarray(bone.direction, dtype=np.float64))
    order = np.array([0] + [1 + i for i in skeleton.topological_order], dtype=np.int64)
    return Chain(order, np.array(parent, dtype=np.int64), np.array(c), np.array(axes, dtype=np.int64), np.array(offset))


def _axes(channels: tuple[str, ...]) -> list[int]:
    ax = ["xyz".index(ch[1]) for ch in channels if ch in ("rx", "ry", "rz")]
    return ax + [-1] * (3 - len(ax))


def _angles(skeleton: Skeleton, motion: Motion) -> np.ndarray:
    """Rotation channel values in radians, ``(n_frames, 1 + n_bones, 3)``, in dof order."""
    scale = np.pi / 180.0 if motion.angle_unit == "deg" else 1.0
    out = np.zeros((motion.n_frames, 1 + len(skeleton.bones), 3))
    for j, (name, channels) in enumerate(skeleton.joint_channels):
        cols = [i for i, ch in enumerate(channels) if ch in ("rx", "ry", "rz")]
        if cols:
            out[:, j, :len(cols)] = motion.values[name][:, cols] * scale
    return out


@njit(cache=True, nogil=True)
def _forward(angles, order, parent, c, axes, offset, root_p, g, p):
    """G and p of every joint for every frame (the formulas of the module docstring)."""
    n_frames, n_rows = angles.shape[0], angles.shape[1]
    m, e, tmp, local = np.empty((3, 3)), np.zeros((3, 3)), np.empty((3, 3)), np.empty((3, 3))
    c_t = np.empty_like(c)
    for r in range(n_rows):
        c_t[r] = c[r].T
    for t in range(n_frames):
        for r in order:
            m[:] = 0.0
            m[0, 0] = m[1, 1] = m[2, 2] = 1.0
            for k in range(3):  # M = R_C(c) · R_B(b) · R_A(a): left-multiply in dof order
                if axes[r, k] < 0:
                    break
                axis_rotation_into(axes[r, k], angles[t, r, k], e)
                mul_into(e, m, tmp)
                m[:] = tmp
            mul_into(c[r], m, tmp)
            mul_into(tmp, c_t[r], local)  # C · M · Cᵀ
            if parent[r] < 0:
                g[t, r] = local
                p[t, r] = root_p[t]
            else:
                mul_into(g[t, parent[r]], local, g[t, r])
                for i in range(3):
                    p[t, r, i] = p[t, parent[r], i] + (g[t, r, i, 0] * offset[r, 0] + g[t, r, i, 1] * offset[r, 1]
                                                       + g[t, r, i, 2] * offset[r, 2])


def forward(skeleton: Skeleton, motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """World rotations ``(n_frames, 1 + n_bones, 3, 3)`` and points
    ``(n_frames, 1 + n_bones, 3)`` of the root and every bone end, joint order
    of :attr:`Skeleton.joint_names`, points in ASF length units."""
    tables = chain(skeleton)
    n, joints = motion.n_frames, 1 + len(skeleton.bones)
    g, p = np.empty((n, joints, 3, 3)), np.empty((n, joints, 3))
    _forward(_angles(skeleton, motion), tables.order, tables.parent, tables.c, tables.axes,
             tables.offset, root_translation(skeleton, motion), g, p)
    return g, p


def global_rotations(skeleton: Skeleton, motion: Motion) -> np.ndarray:
    """World rotation ``G`` of the root and every bone: ``(n_frames, 1 + n_bones, 3, 3)``,
    joint order of :attr:`Skeleton.joint_names`."""
    return forward(skeleton, motion)[0]


def root_translation(skeleton: Skeleton, motion: Motion) -> np.ndarray:
    """``p_root`` ``(n_frames, 3)``: the AMC ``tx ty tz`` (0 for absent channels)."""
    p = np.zeros((motion.n_frames, 3))
    for col, ch in enumerate(skeleton.root_order):
        if ch in ("tx", "ty", "tz"):
            p[:, "xyz".index(ch[1])] = motion.values["root"][:, col]
    return p


def positions(skeleton: Skeleton, motion: Motion) -> np.ndarray:
    """World points of the root and every bone's end: ``(n_frames, 1 + n_bones, 3)``,
    in ASF length units, joint order of :attr:`Skeleton.joint_names`."""
    return forward(skeleton, motion)[1]


def unit_directions(skeleton: Skeleton) -> tuple[np.ndarray, np.ndarray]:
    """Unit rest directions ``(n_bones, 3)`` of the bones (zero rows for bones
    of zero length or direction) and the mask of those degenerate bones."""
    direction = np.array([b.direction for b in skeleton.bones], dtype=np.float64).reshape(-1, 3)
    norm = np.linalg.norm(direction, axis=1)
    degenerate = (norm == 0) | (np.array([b.length for b in skeleton.bones]) == 0)
    unit = np.where(degenerate[:, None], 0.0, direction / np.where(norm == 0, 1.0, norm)[:, None])
    return unit, degenerate
