"""The canonical pose of a mapped skeleton (the CMU bones' directions and points, turned so that y is up) and the up axis of a file."""
from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from smofinder.core.errors import MappingError
from smofinder.formats.asf import Skeleton
from smofinder.kinematics.bodycheck import bone_end, stands
from smofinder.kinematics.bvh import forward, rest_pose, rest_positions
from smofinder.kinematics.rigs import BONES, HIP_ENDS, PARENT

if TYPE_CHECKING:
    from smofinder.formats.bvh import BVHMotion, BVHSkeleton


UP_AXES = ("+x", "-x", "+y", "-y", "+z", "-z")


def leg_length(skeleton: "BVHSkeleton") -> float:
    """Rest length of the left thigh and shin (the ``posH93`` unit); without
    a mapping, half the rest pose's extent along the skeleton's up axis."""
    if skeleton.mapping is None:
        rest = rest_positions(skeleton) @ up_rotation(skeleton.up).T
        return float(np.ptp(rest[:, 1])) / 2
    return skeleton.mapping.description.leg_length


def parse_up(up: str) -> str:
    """``"z"``, ``"+Z"``, ``"-y"`` … as one of :data:`UP_AXES`."""
    s = up.strip().lower()
    s = s if s[:1] in "+-" else "+" + s
    if s not in UP_AXES:
        raise ValueError(f"up axis must be auto or one of x, y, z, -x, -y, -z, got {up!r}")
    return s


def up_rotation(up: str) -> np.ndarray:
    """The rotation ``(3, 3)`` that turns axis ``up`` (one of :data:`UP_AXES`) into +y."""
    x, y, z = np.eye(3)
    images = {"+x": (y, -x, z), "-x": (-y, x, z), "+y": (x, y, z), "-y": (x, -y, -z),
              "+z": (x, -z, y), "-z": (x, z, -y)}[up]
    return np.array(images).T  # columns: where x, y and z go


def _file_pose(skeleton: "BVHSkeleton", motion: "BVHMotion") -> tuple[np.ndarray, np.ndarray]:
    """Canonical bone directions ``(n, 30, 3)`` and points ``(n, 31, 3)`` in the file's axes."""
    m = skeleton.mapping
    g, p = forward(skeleton, motion)
    n = len(p)
    points = np.empty((n, 1 + len(BONES), 3))
    u = np.zeros((n, len(BONES), 3))
    points[:, 0] = p[:, m.root]
    if m.hips is not None:  # CMU's root: where CMU's is from the middle of the rig's own hip joints
        mid = (p[:, m.start[BONES.index("lfemur")]] + p[:, m.start[BONES.index("rfemur")]]) / 2
        points[:, 0] = mid - g[:, m.root] @ m.hips.mean(axis=0)
    for i, b in enumerate(BONES):
        parent = 0 if PARENT[b] == "root" else 1 + BONES.index(PARENT[b])
        if m.kind[i] == "missing":
            points[:, 1 + i] = points[:, parent]
            u[:, i] = u[:, parent - 1] if parent else 0.0
            continue
        s, e = m.start[i], m.end[i]
        points[:, 1 + i] = p[:, e] if e >= 0 else p[:, s]
        if m.hips is not None and b in HIP_ENDS:  # the body plane through CMU's hip points
            points[:, 1 + i] = points[:, 0] + g[:, m.root] @ m.hips[HIP_ENDS.index(b)]
        if m.kind[i] == "bone":
            d = p[:, e] - p[:, s]
            norm = np.linalg.norm(d, axis=1, keepdims=True)
            u[:, i] = d / np.where(norm > 0, norm, 1.0)
        else:
            u[:, i] = g[:, s] @ m.substitute[i]
    return u, points


def canonical_pose(skeleton: "BVHSkeleton", motion: "BVHMotion") -> tuple[Skeleton, np.ndarray, np.ndarray, float]:
    """``(description, directions (n, 30, 3), points (n, 31, 3), normal_sign)``
    of the canonical CMU bones, turned so that y is up; raises
    :class:`MappingError` for a skeleton no mapping fits."""
    if skeleton.mapping is None:
        raise MappingError(skeleton.mapping_problem or f"{skeleton.path}: no skeleton mapping")
    u, points = _file_pose(skeleton, motion)
    turn = up_rotation(skeleton.up)
    return skeleton.mapping.description, u @ turn.T, points @ turn.T, skeleton.mapping.normal_sign


def detect_up(skeleton: "BVHSkeleton", motion: "BVHMotion", samples: int = 200) -> str:
    """The axis from the ankles to the top of the neck: in the file's rest pose where it has
    one (glTF, FBX: in the file's axes) and the figure stands in it, so that every take of a
    rig gets one axis, a take lying down included; else averaged over up to ``samples``
    frames spread over the motion (a BVH file's offsets need not face the way its frames
    do): ``"+y"``, ``"+z"`` …"""
    rest = rest_pose(skeleton)
    if skeleton.rest is not None and stands(skeleton.mapping, rest):  # one axis for every take of a rig
        neck, left, right = (bone_end(skeleton.mapping, b, rest) for b in ("upperneck", "ltibia", "rtibia"))
        v = neck - (left + right) / 2
        axis = int(np.argmax(np.abs(v)))
        return ("+" if v[axis] > 0 else "-") + "xyz"[axis]
    rows = np.unique(np.linspace(0, motion.n_frames - 1, min(samples, motion.n_frames)).astype(int))
    sampled = replace(motion, values=motion.values[rows])
    _, points = _file_pose(skeleton, sampled)
    col = {b: 1 + BONES.index(b) for b in ("upperneck", "ltibia", "rtibia")}
    v = (points[:, col["upperneck"]] - (points[:, col["ltibia"]] + points[:, col["rtibia"]]) / 2).mean(axis=0)
    axis = int(np.argmax(np.abs(v)))
    return ("+" if v[axis] > 0 else "-") + "xyz"[axis]
