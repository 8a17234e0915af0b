"""The ``angles28`` feature (SPEC §3): for every bone except the hip joints,
the angle in radians ``[0, π]`` between the bone's world direction ``u_b``
and the unit normal ``r`` of the plane through the root and the two hip
joints: ``θ_b = arccos(r · u_b)``, ``r = (p_lhip − p_root) × (p_rhip − p_root) / |…|``
(a BVH rig whose hips are level with its root: ``r = (p_lhip − p_rhip) × (p_root − p_spine) / |…|``,
:func:`~smofinder.kinematics.bodycheck.body_normal`).

The formula is computed in two forms, kept equal by ``tests/test_ingest_kernels.py``
and ``tests/test_kinematics.py`` (against ``tests/naive.py``):

* :func:`pose_angles`, from bone directions and points computed elsewhere
  (any skeleton: the BVH rigs' canonical pose, tests);
* :func:`plane_angles`, an ASF skeleton's motion straight from its AMC
  channels in one compiled pass (the ingest path: it stores no rotations).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from smofinder.core.compiled import njit
from smofinder.formats.amc import Motion
from smofinder.formats.asf import Skeleton
from smofinder.kinematics.asf import chain as kinematic_chain, root_translation, unit_directions
from smofinder.kinematics.bodycheck import body_normal


def pose_angles(skeleton: Skeleton, u: np.ndarray, p: np.ndarray, normal_sign: float = 1.0,
                spine: int = -1) -> np.ndarray:
    """``(n_frames, len(feature_bones))`` radians from the unit world
    directions ``u`` ``(n_frames, n_bones, 3)`` and the points ``p``
    ``(n_frames, 1 + n_bones, 3)`` (root, bone ends); ``normal_sign`` -1 turns
    the normal round; ``spine`` ≥ 0, the point of ``p`` that gives the normal
    with the hip line for a rig whose hips are level with its root (both: see
    :mod:`smofinder.kinematics.mapping`)."""
    root = p[:, 0]
    lhip = p[:, 1 + skeleton.bone_index["lhipjoint"]]
    rhip = p[:, 1 + skeleton.bone_index["rhipjoint"]]
    r = body_normal(root, lhip, rhip, p[:, spine] if spine >= 0 else None)
    r /= normal_sign * np.linalg.norm(r, axis=1, keepdims=True)
    idx = np.array([skeleton.bone_index[n] for n in skeleton.feature_bones])
    return np.arccos(np.clip(np.einsum("nbi,ni->nb", u[:, idx], r), -1.0, 1.0))


# --- bone directions and the body-plane normal in one pass (the angles28 feature) ---------------
#
# With H_b = G_b · C_b the recursion becomes H_b = H_parent · (C_parentᵀ · C_b) · M_b (H_root =
# C_root · M_root), and the products with M_b = R_C · R_B · R_A are rotations of two columns of H
# at a time.  u_b = G_b · unit_b = H_b · (C_bᵀ · unit_b) and p_b − p_parent = H_b · (C_bᵀ · offset_b),
# so only per-skeleton constants (computed once per skeleton object) and one 3 × 3 product per
# joint remain, and nothing of size frames × joints × 9 is stored.

@dataclass(frozen=True)
class _DirectionTables:
    """``order``, ``parent``, ``axes`` as in :class:`~smofinder.kinematics.asf.Chain`; ``k`` (J, 3, 3)
    ``C_parentᵀ · C`` (the root: ``C_root``); ``unit`` (J, 3) ``Cᵀ · unit
    direction`` (zero for the root and for degenerate bones); ``offset``
    (J, 3) ``Cᵀ · length · direction``; ``degenerate`` the feature bones of
    zero length or direction."""

    order: np.ndarray
    parent: np.ndarray
    axes: np.ndarray
    k: np.ndarray
    unit: np.ndarray
    offset: np.ndarray
    degenerate: tuple[str, ...]


def _direction_tables(skeleton: Skeleton) -> _DirectionTables:
    """The tables of ``skeleton``, computed once per skeleton object (again if
    its bones, hierarchy or root settings have been replaced since)."""
    key = (tuple(skeleton.bones), skeleton.parent, skeleton.root_order, skeleton.root_axis,
           np.asarray(skeleton.root_orientation, dtype=np.float64).tobytes())
    held = skeleton.__dict__.get("_direction_tables")
    cached = None
    if held is not None and len(held[0][0]) == len(key[0]) and all(a is b for a, b in zip(held[0][0], key[0])) \
            and held[0][1] is key[1] and held[0][2:] == key[2:]:
        cached = held[1]
    if cached is None:
        chain = kinematic_chain(skeleton)
        unit, degenerate = unit_directions(skeleton)
        c_t = chain.c.transpose(0, 2, 1)
        k = chain.c.copy()
        for r in range(1, len(k)):
            k[r] = c_t[chain.parent[r]] @ chain.c[r]
        unit = np.concatenate((np.zeros((1, 3)), unit))
        cached = _DirectionTables(
            chain.order, chain.parent, chain.axes, k, np.einsum("rji,rj->ri", chain.c, unit),
            np.einsum("rji,rj->ri", chain.c, chain.offset),
            tuple(b.name for b, d in zip(skeleton.bones, degenerate) if d and b.name in skeleton.feature_bones))
        skeleton.__dict__["_direction_tables"] = (key, cached)
    return cached


@njit(cache=True, inline="always")
def _parent_times_k(h, k, j, q):
    """The frame of joint ``j`` before its own rotations, row by row (9 scalars): its ``K``
    for the root (``q < 0``), else ``H_parent · K``."""
    if q < 0:
        return (k[j, 0, 0], k[j, 0, 1], k[j, 0, 2], k[j, 1, 0], k[j, 1, 1], k[j, 1, 2],
                k[j, 2, 0], k[j, 2, 1], k[j, 2, 2])
    p00, p01, p02, p10, p11, p12, p20, p21, p22 = (h[q, 0], h[q, 1], h[q, 2], h[q, 3], h[q, 4],
                                                   h[q, 5], h[q, 6], h[q, 7], h[q, 8])
    k00, k01, k02 = k[j, 0, 0], k[j, 0, 1], k[j, 0, 2]
    k10, k11, k12 = k[j, 1, 0], k[j, 1, 1], k[j, 1, 2]
    k20, k21, k22 = k[j, 2, 0], k[j, 2, 1], k[j, 2, 2]
    return (p00 * k00 + p01 * k10 + p02 * k20, p00 * k01 + p01 * k11 + p02 * k21, p00 * k02 + p01 * k12 + p02 * k22,
            p10 * k00 + p11 * k10 + p12 * k20, p10 * k01 + p11 * k11 + p12 * k21, p10 * k02 + p11 * k12 + p12 * k22,
            p20 * k00 + p21 * k10 + p22 * k20, p20 * k01 + p21 * k11 + p22 * k21, p20 * k02 + p21 * k12 + p22 * k22)


@njit(cache=True, inline="always")
def _rotated(a, values, t, source, j, axes, scale):
    """``a`` (9 scalars, row by row) times ``R_C · R_B · R_A`` of joint ``j`` in frame ``t``, the
    last dof first: ``a · R_axis(angle)`` turns two of its columns."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = a
    for d in range(2, -1, -1):
        axis = axes[j, d]
        if axis < 0:
            continue
        angle = values[t, source[j, d]] * scale
        co, si = np.cos(angle), np.sin(angle)
        if axis == 0:  # columns 1 and 2
            a01, a02 = a01 * co + a02 * si, a02 * co - a01 * si
            a11, a12 = a11 * co + a12 * si, a12 * co - a11 * si
            a21, a22 = a21 * co + a22 * si, a22 * co - a21 * si
        elif axis == 1:  # columns 2 and 0
            a02, a00 = a02 * co + a00 * si, a00 * co - a02 * si
            a12, a10 = a12 * co + a10 * si, a10 * co - a12 * si
            a22, a20 = a22 * co + a20 * si, a20 * co - a22 * si
        else:  # columns 0 and 1
            a00, a01 = a00 * co + a01 * si, a01 * co - a00 * si
            a10, a11 = a10 * co + a11 * si, a11 * co - a10 * si
            a20, a21 = a20 * co + a21 * si, a21 * co - a20 * si
    return a00, a01, a02, a10, a11, a12, a20, a21, a22


@njit(cache=True, inline="always", error_model="numpy")  # 0/0 is NaN, as in _plane_dots
def _unit_normal(h, offset, lhip, rhip):
    """The unit normal of the plane through the root and the ends of ``lhip`` and ``rhip``
    (``H_hip · offset_hip`` each, from the root)."""
    w0, w1, w2 = offset[lhip, 0], offset[lhip, 1], offset[lhip, 2]
    l0 = h[lhip, 0] * w0 + h[lhip, 1] * w1 + h[lhip, 2] * w2
    l1 = h[lhip, 3] * w0 + h[lhip, 4] * w1 + h[lhip, 5] * w2
    l2 = h[lhip, 6] * w0 + h[lhip, 7] * w1 + h[lhip, 8] * w2
    w0, w1, w2 = offset[rhip, 0], offset[rhip, 1], offset[rhip, 2]
    r0 = h[rhip, 0] * w0 + h[rhip, 1] * w1 + h[rhip, 2] * w2
    r1 = h[rhip, 3] * w0 + h[rhip, 4] * w1 + h[rhip, 5] * w2
    r2 = h[rhip, 6] * w0 + h[rhip, 7] * w1 + h[rhip, 8] * w2
    n0 = l1 * r2 - l2 * r1
    n1 = l2 * r0 - l0 * r2
    n2 = l0 * r1 - l1 * r0
    norm = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    n0 /= norm
    n1 /= norm
    n2 /= norm
    return n0, n1, n2


@njit(cache=True, nogil=True, error_model="numpy")  # 0/0 is NaN (as numpy gives), not an exception
def _plane_dots(values, source, scale, order, parent, k, axes, unit, offset, lhip, rhip, columns, out,
                root_p, points):
    """For every frame, ``r · u_b`` of the joints ``columns`` (into ``out``
    ``(n_frames, len(columns))``), ``r`` the unit normal of the plane through
    the root and the joints ``lhip`` and ``rhip``.  The angle of dof ``d`` of
    joint ``j`` is ``values[t, source[j, d]] * scale``.  ``H`` is kept in
    scalars while a joint is worked on: ``H · R_axis(angle)`` turns two of its columns.
    Unless ``points`` is empty, also every joint's end, ``points[t, j] =
    points[t, parent] + H_j · offset_j`` from the root at ``root_p[t]``
    (``(n_frames, n_joints, 3)``, what :func:`~smofinder.kinematics.asf.positions` gives)."""
    want_points = points.shape[0] > 0
    n_rows = order.shape[0]
    h = np.empty((n_rows, 9))
    u = np.empty((n_rows, 3))
    for t in range(values.shape[0]):
        for j in order:
            q = parent[j]
            a00, a01, a02, a10, a11, a12, a20, a21, a22 = _rotated(_parent_times_k(h, k, j, q), values, t, source, j,
                                                                   axes, scale)
            h[j, 0], h[j, 1], h[j, 2], h[j, 3], h[j, 4], h[j, 5], h[j, 6], h[j, 7], h[j, 8] = (
                a00, a01, a02, a10, a11, a12, a20, a21, a22)
            if want_points:
                w0, w1, w2 = offset[j, 0], offset[j, 1], offset[j, 2]
                if q < 0:
                    b0, b1, b2 = root_p[t, 0], root_p[t, 1], root_p[t, 2]
                else:
                    b0, b1, b2 = points[t, q, 0], points[t, q, 1], points[t, q, 2]
                points[t, j, 0] = b0 + a00 * w0 + a01 * w1 + a02 * w2
                points[t, j, 1] = b1 + a10 * w0 + a11 * w1 + a12 * w2
                points[t, j, 2] = b2 + a20 * w0 + a21 * w1 + a22 * w2
            v0, v1, v2 = unit[j, 0], unit[j, 1], unit[j, 2]
            u[j, 0] = a00 * v0 + a01 * v1 + a02 * v2
            u[j, 1] = a10 * v0 + a11 * v1 + a12 * v2
            u[j, 2] = a20 * v0 + a21 * v1 + a22 * v2
        n0, n1, n2 = _unit_normal(h, offset, lhip, rhip)
        for c in range(columns.shape[0]):
            j = columns[c]
            out[t, c] = u[j, 0] * n0 + u[j, 1] * n1 + u[j, 2] * n2


def _channel_table(skeleton: Skeleton, motion: Motion) -> tuple[np.ndarray, np.ndarray]:
    """The motion's channels as one ``(n_frames, n_channels)`` table and, per
    joint, the table columns of its rotation channels in dof order ``(J, 3)``
    (-1 pads).  The AMC reader's motions hold views of one table: that table
    is used as it is; other motions' channels are copied into one."""
    channels = skeleton.joint_channels
    arrays = [motion.values[name] for name, ch in channels if ch]
    table, first = _shared_table(arrays, motion.n_frames)
    if table is None:
        parts = [np.asarray(a, dtype=np.float64).reshape(motion.n_frames, -1) for a in arrays]
        table = np.concatenate(parts, axis=1)
        first = np.cumsum([0] + [a.shape[1] for a in parts])[:-1]
    source = np.full((len(channels), 3), -1, dtype=np.int64)
    at = 0
    for j, (name, ch) in enumerate(channels):
        if not ch:
            continue
        cols = [first[at] + i for i, c in enumerate(ch) if c in ("rx", "ry", "rz")]
        source[j, :len(cols)] = cols
        at += 1
    return table, source


def _shared_table(arrays: list[np.ndarray], n: int) -> tuple[np.ndarray | None, list[int]]:
    """``(table, first column of each array)`` if every array is a column
    block of the same rows of one C-contiguous float64 table, else ``(None, [])``."""
    base = arrays[0].base if isinstance(arrays[0], np.ndarray) else None
    if not (isinstance(base, np.ndarray) and base.ndim == 2 and base.dtype == np.float64 and base.flags.c_contiguous):
        return None, []
    row = base.strides[0]
    start = base.__array_interface__["data"][0]
    first, rows = [], set()
    for a in arrays:
        if not (isinstance(a, np.ndarray) and a.base is base and a.dtype == np.float64 and a.ndim == 2
                and a.shape[0] == n and a.strides == (row, 8)):
            return None, []
        offset = a.__array_interface__["data"][0] - start
        rows.add(offset // row)
        first.append((offset % row) // 8)
    (r0,) = rows if len(rows) == 1 else (None,)
    if r0 is None or r0 + n > base.shape[0]:
        return None, []
    return base[r0:r0 + n], first


def plane_angles(skeleton: Skeleton, motion: Motion, with_points: bool = False):
    """The ``angles28`` feature (SPEC §3) of an ASF skeleton's motion straight
    from the motion's channels: ``(n_frames, len(feature_bones))`` radians,
    and the feature bones of zero length or direction (their angle is π/2;
    the caller warns); ``with_points``: and, in the same pass, the points of
    :func:`~smofinder.kinematics.asf.positions` ``(n_frames, 1 + n_bones, 3)``."""
    tab = _direction_tables(skeleton)
    columns = np.array([1 + skeleton.bone_index[b] for b in skeleton.feature_bones], dtype=np.int64)
    dots = np.empty((motion.n_frames, len(columns)))
    table, source = _channel_table(skeleton, motion)
    scale = np.pi / 180.0 if motion.angle_unit == "deg" else 1.0
    points = np.empty((motion.n_frames if with_points else 0, len(tab.order), 3))
    _plane_dots(table, source, scale, tab.order, tab.parent, tab.k, tab.axes, tab.unit, tab.offset,
                1 + skeleton.bone_index["lhipjoint"], 1 + skeleton.bone_index["rhipjoint"], columns, dots,
                root_translation(skeleton, motion), points)
    angles = np.arccos(np.clip(dots, -1.0, 1.0, out=dots), out=dots)
    return (angles, tab.degenerate, points) if with_points else (angles, tab.degenerate)
