"""Body checks of a mapped figure: does it stand, which way its body plane's normal points, are its sides mirrored, where CMU's hip points lie on it."""
from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from smofinder.core.errors import MappingError
from smofinder.kinematics import automap
from smofinder.kinematics.bvh import forward, forward_rows, rest_pose
from smofinder.kinematics.rigs import BONES, HIP_ENDS, SkeletonMap

if TYPE_CHECKING:
    from smofinder.formats.bvh import BVHMotion, BVHSkeleton


CMU_HIPS = np.array([[0.108, -0.117, 0.052], [-0.108, -0.117, 0.052]])
"""Where CMU's hip joints end from the root (left, right), in leg lengths along the figure's
left (from the right hip to the left), up (from the ankles to the root) and left × up:
medians over the frames of walks of three CMU subjects (02_01, 05_01, 16_15; each within
0.01).  A rig's body plane is taken through hip points placed so (:func:`_cmu_hips`): rigs put
their hip joints level with the root, below it or behind it, and the plane through the root
and the rig's own hips would tilt every angle of the feature by as much."""


CMU_LIKE = 0.06
"""Hip joints within this many leg lengths of :data:`CMU_HIPS` (every coordinate, both sides)
are CMU's shape: a rig that has them (a CMU or HDM05 take as BVH) keeps its own.  The 16 ASF
skeletons of the shared CMU and HDM05 sets, exported as BVH, lie within 0.047 (HDM_bk)."""


LEVEL_HIPS = 0.05
"""Below this ``|l × r| / (|l| |r|)`` (``l``, ``r`` the hip joints from the root, at rest)
the hips are level with the root: the normal comes from the hip line and the spine."""


def body_normal(root: np.ndarray, lhip: np.ndarray, rhip: np.ndarray, spine: np.ndarray | None = None) -> np.ndarray:
    """The body plane's normal (not unit; rows or one point each): ``(lhip − root) ×
    (rhip − root)``, or, given the ``spine`` point of a rig whose hips are level with
    its root, ``(lhip − rhip) × (root − spine)`` (module docstring)."""
    if spine is None:
        return np.cross(lhip - root, rhip - root)
    return np.cross(lhip - rhip, root - spine)


def bone_end(smap: SkeletonMap, bone: str, pose: np.ndarray) -> np.ndarray:
    """Where ``bone`` ends in ``pose`` (``(n_nodes, 3)``; its start if it has no end)."""
    i = BONES.index(bone)
    return pose[smap.end[i] if smap.end[i] >= 0 else smap.start[i]]


def normal_sign_of(smap: SkeletonMap, pose: np.ndarray) -> float:
    """−1 when the body plane's normal must be turned round (module docstring), decided in ``pose``
    (with the hip points of :func:`_with_hips` where ``smap`` has them)."""
    lhip, rhip, neck = (bone_end(smap, b, pose) - pose[smap.root] for b in ("lhipjoint", "rhipjoint", "upperneck"))
    if smap.hips is not None:
        lhip, rhip = pose[-2] - pose[smap.root], pose[-1] - pose[smap.root]
    spine = bone_end(smap, BONES[smap.spine - 1], pose) - pose[smap.root] if smap.spine >= 0 else None
    normal = body_normal(np.zeros(3), lhip, rhip, spine)
    return -1.0 if normal @ np.cross(lhip - rhip, neck) > 0 else 1.0


def stands(smap: SkeletonMap, pose: np.ndarray) -> bool:
    """Whether ``pose`` shows the mapped figure upright: the neck above the
    root, seen from the ankles (within 45°)."""
    root = pose[smap.root]
    up = root - (bone_end(smap, "ltibia", pose) + bone_end(smap, "rtibia", pose)) / 2
    neck = bone_end(smap, "upperneck", pose) - root
    size = np.linalg.norm(up) * np.linalg.norm(neck)
    return bool(size > 0 and up @ neck > 0.7 * size)


def poses(skeleton: "BVHSkeleton", motion: "BVHMotion | None" = None, frames: int = 5) -> list[np.ndarray]:
    """The rest pose, then up to ``frames`` frames spread over ``motion``: points ``(n_nodes, 3)`` each."""
    out = [rest_pose(skeleton)]
    if motion is not None and motion.n_frames:
        rows = np.unique(np.linspace(0, motion.n_frames - 1, min(frames, motion.n_frames)).astype(int))
        out += list(forward(skeleton, replace(motion, values=motion.values[rows]))[1])
    return out


def upright(skeleton: "BVHSkeleton", smap: SkeletonMap, pose_list: list[np.ndarray],
             motion: "BVHMotion | None" = None) -> SkeletonMap:
    """``smap`` with CMU's hip points (:func:`_cmu_hips`) and its body-plane normal decided
    in the first pose where the figure stands; :class:`MappingError` if it stands in none
    (a quadruped named like a biped), or if its left leg is on the body's right
    (:func:`_mirrored`: names that lie)."""
    standing = [k for k, p in enumerate(pose_list) if stands(smap, p)]
    if not standing:
        raise MappingError(f"the {smap.name} mapping does not give an upright figure: the neck is not above the "
                           "hips in the rest pose or the frames looked at (not a humanoid?)", ())
    if _mirrored(smap, [pose_list[k] for k in standing]):
        raise MappingError(f"the {smap.name} mapping puts the left leg on the body's right (the feet and knees "
                           "say so): its names are mirrored", ())
    pose = pose_list[standing[0]]
    rotation = _pose_rotation(skeleton, motion, standing[0], smap.root)
    hips = _cmu_hips(smap, pose, rotation)
    if hips is not None:
        smap = replace(smap, hips=hips, spine=-1)
    return replace(smap, normal_sign=normal_sign_of(smap, _with_hips(smap, pose[None], rotation[None])[0]))


def _pose_rotation(skeleton: "BVHSkeleton", motion: "BVHMotion | None", k: int, node: int) -> np.ndarray:
    """The world rotation ``(3, 3)`` of ``node`` in pose ``k`` of :func:`poses`."""
    if k == 0:
        if skeleton.rest is None:
            return np.eye(3)
        return forward_rows(skeleton, skeleton.rest)[0][0, node]
    rows = np.unique(np.linspace(0, motion.n_frames - 1, min(5, motion.n_frames)).astype(int))
    return forward_rows(skeleton, motion.values[rows[k - 1]])[0][0, node]


def _legs(smap: SkeletonMap, pose: np.ndarray) -> tuple[dict, dict, dict, np.ndarray, float]:
    """``(hips, knees, ankles, up, leg)`` of the figure in ``pose``: where each leg (``"l"``,
    ``"r"``) starts, bends and ends, the unit direction from the ankles to the root, and the
    left leg's length (thigh and shin)."""
    hips = {s: pose[smap.start[BONES.index(s + "femur")]] for s in "lr"}
    knees = {s: bone_end(smap, s + "femur", pose) for s in "lr"}
    ankles = {s: bone_end(smap, s + "tibia", pose) for s in "lr"}
    up = pose[smap.root] - (ankles["l"] + ankles["r"]) / 2
    leg = float(np.linalg.norm(knees["l"] - hips["l"]) + np.linalg.norm(ankles["l"] - knees["l"]))
    return hips, knees, ankles, up / max(np.linalg.norm(up), 1e-300), leg


def _cmu_hips(smap: SkeletonMap, pose: np.ndarray, root_rotation: np.ndarray) -> np.ndarray:
    """:attr:`SkeletonMap.hips`: CMU's hip points (:data:`CMU_HIPS`, from CMU's root, which is placed
    where CMU's is from the middle of the rig's own hip joints: :func:`_file_pose`) on the figure standing
    in ``pose`` (its left from the rig's hip line, its leg length from its thigh and shin), in
    the root's frame (``root_rotation``: the root joint's world rotation in ``pose``); ``None``
    where the rig's own hip joints lie within :data:`CMU_LIKE` of them."""
    root = pose[smap.root]
    hips, _, _, up, leg = _legs(smap, pose)
    left = hips["l"] - hips["r"]
    left -= (left @ up) * up
    left /= max(np.linalg.norm(left), 1e-12)
    frame = np.stack([left, up, np.cross(left, up)])  # rows: the figure's left, up and forward
    own = np.stack([bone_end(smap, b, pose) - root for b in HIP_ENDS]) @ frame.T / leg
    if np.abs(own - CMU_HIPS).max() <= CMU_LIKE:
        return None  # hips of CMU's shape (a CMU skeleton as BVH): its own, as the paper takes them
    return (leg * CMU_HIPS @ frame) @ root_rotation  # world offsets turned into the root's frame


def _with_hips(smap: SkeletonMap, p: np.ndarray, g_root: np.ndarray) -> np.ndarray:
    """Points ``p`` ``(n, nodes, 3)`` with the hip-joint ends of ``smap`` (if it has
    :attr:`~SkeletonMap.hips`) appended as nodes ``-2`` and ``-1``; ``g_root`` ``(n, 3, 3)``."""
    if smap.hips is None:
        return p
    extra = p[:, smap.root, None] + np.einsum("nab,kb->nka", g_root, smap.hips)
    return np.concatenate([p, extra], axis=1)


def _mirrored(smap: SkeletonMap, standing: list[np.ndarray]) -> bool:
    """Whether the body says, in any of the ``standing`` poses, that ``smap``'s left leg is on
    the right, and in none of them that it is on the left: the left is up × forward, forward
    from :func:`~smofinder.kinematics.automap.facing_cues` (2 % of the leg's length); a pose
    where the feet and the knees disagree, or neither says, says nothing."""
    said = set()
    for pose in standing:  # standing: the ankles are below the root
        hips, knees, ankles, up, length = _legs(smap, pose)
        length = length or 1.0
        toes = {s: bone_end(smap, s + "foot", pose) if smap.kind[BONES.index(s + "foot")] == "bone" else None for s in "lr"}
        cues = automap.facing_cues(up, [(hips[s], knees[s], ankles[s], toes[s]) for s in "lr"],
                                   0.02 * length, 0.02 * length)
        if not cues or (len(cues) == 2 and cues[0] @ cues[1] < 0):
            continue
        left = np.cross(up, cues[0])
        gap = (hips["l"] - hips["r"]) @ left
        if abs(gap) > 0.05 * length:
            said.add(gap < 0)
    return said == {True}
