"""Per-frame features and their chain weights (SPEC §3, §3b, §4).

Feature kinds (chosen by name):

``angles28``
    The paper's feature: for every bone except the hip joints, the angle in
    radians ``[0, π]`` between the bone's world direction and the normal ``r``
    of the plane through the root and the two hip joints.  ``(n_frames, 28)``
    for a CMU/HDM05 skeleton, columns :attr:`Skeleton.feature_bones`.
``posH93``
    The root and every bone end in the heading frame (position on the floor
    and heading removed, height kept), divided by the leg length
    ``length_lfemur + length_ltibia``: ``(n_frames, 93)``, x, y, z per point.
``posH93rel``
    As ``posH93`` with the root's height removed too.

Each kind has weights (:func:`feature_weights`, summing to 1) so that the
frame distance is ``d(x, y) = sqrt(Σ w (x − y)²)``.

A BVH skeleton's features are those of the canonical CMU bones it maps to
(:mod:`smofinder.mapping`): same columns, same weights, so motions of both
formats and of different skeletons compare.  :func:`pose_features` computes
any kind from bone directions and points computed elsewhere.
"""
from __future__ import annotations

import warnings

import numpy as np

from .amc import Motion
from .asf import Skeleton
from .bvh import BVHMotion, BVHSkeleton
from .errors import SkeletonMismatch
from .kinematics import forward, plane_angles, unit_directions
from .mapping import CMU, canonical_pose

FEATURE_KINDS = ("angles28", "posH93", "posH93rel")


def _require(skeleton: Skeleton, bones: tuple[str, ...], kind: str) -> None:
    missing = [b for b in bones if b not in skeleton.bone_index]
    if missing:
        raise SkeletonMismatch(f"{skeleton.path}: the {kind} feature needs bone(s) {', '.join(missing)}")


def _check_kind(kind: str) -> None:
    if kind not in FEATURE_KINDS:
        raise ValueError(f"unknown feature kind {kind!r} (choose from {', '.join(FEATURE_KINDS)})")


def features(skeleton: Skeleton | BVHSkeleton, motion: Motion | BVHMotion, kind: str = "angles28") -> np.ndarray:
    """Feature vectors of every frame: ``(n_frames, n_columns)`` float64,
    columns as :func:`feature_columns`."""
    _check_kind(kind)
    if not isinstance(skeleton, Skeleton):
        description, directions, points, sign = canonical_pose(skeleton, motion)
        return pose_features(description, directions, points, kind, normal_sign=sign)
    _require(skeleton, ("lhipjoint", "rhipjoint"), kind)
    if kind == "angles28":
        angles, degenerate = plane_angles(skeleton, motion)
        _warn_degenerate(skeleton, degenerate)
        return angles
    g, p = forward(skeleton, motion)
    return pose_features(skeleton, None, p, kind)


def pose_features(skeleton: Skeleton, directions: np.ndarray | None, points: np.ndarray,
                  kind: str = "angles28", normal_sign: float = 1.0) -> np.ndarray:
    """Features of a pose computed elsewhere.  ``skeleton`` describes the bones
    (names, hierarchy, lengths); ``directions`` ``(n_frames, n_bones, 3)`` are
    their unit world directions (a zero row gives the angle π/2; only
    ``angles28`` needs them); ``points`` ``(n_frames, 1 + n_bones, 3)`` the
    root and every bone end, y up; ``normal_sign`` -1 turns the body plane's
    normal round (see :mod:`smofinder.mapping`)."""
    _check_kind(kind)
    _require(skeleton, ("lhipjoint", "rhipjoint"), kind)
    if kind == "angles28":
        return _angles(skeleton, directions, points, normal_sign)
    _require(skeleton, ("lfemur", "ltibia"), kind)
    return _heading_positions(skeleton, points, relative=(kind == "posH93rel"))


def bone_directions(skeleton: Skeleton, g: np.ndarray) -> np.ndarray:
    """World directions ``u_b = G_b · direction_b`` (unit) of every bone,
    ``(n_frames, n_bones, 3)``, from the rotations ``g`` of
    :func:`~smofinder.kinematics.forward`; zero for a bone of zero length or
    direction (with a warning naming the feature bones among them)."""
    unit, degenerate = unit_directions(skeleton)
    _warn_degenerate(skeleton, [b.name for b, d in zip(skeleton.bones, degenerate) if d and b.name in skeleton.feature_bones])
    return np.einsum("nbij,bj->nbi", g[:, 1:], unit)


def _warn_degenerate(skeleton: Skeleton, bad) -> None:
    if bad:
        warnings.warn(f"{skeleton.path}: bone(s) {', '.join(bad)} have zero length or direction; their angle is set to π/2")


def _angles(skeleton: Skeleton, u: np.ndarray, p: np.ndarray, normal_sign: float) -> np.ndarray:
    root = p[:, 0]
    lhip = p[:, 1 + skeleton.bone_index["lhipjoint"]]
    rhip = p[:, 1 + skeleton.bone_index["rhipjoint"]]
    r = np.cross(lhip - root, rhip - root)
    r /= normal_sign * np.linalg.norm(r, axis=1, keepdims=True)
    idx = np.array([skeleton.bone_index[n] for n in skeleton.feature_bones])
    return np.arccos(np.clip(np.einsum("nbi,ni->nb", u[:, idx], r), -1.0, 1.0))


def _heading_positions(skeleton: Skeleton, p: np.ndarray, relative: bool) -> np.ndarray:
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


def _topology(skeleton: Skeleton | BVHSkeleton) -> Skeleton:
    """The skeleton whose bones the columns are: an ASF skeleton itself, the canonical CMU one for BVH."""
    return skeleton if isinstance(skeleton, Skeleton) else CMU


def feature_columns(skeleton: Skeleton | BVHSkeleton, kind: str = "angles28") -> tuple[str, ...]:
    """Column names: the feature bones for ``angles28``, ``joint.x`` … for the others."""
    _check_kind(kind)
    skeleton = _topology(skeleton)
    if kind == "angles28":
        return skeleton.feature_bones
    return tuple(f"{j}.{c}" for j in skeleton.joint_names for c in "xyz")


def feature_weights(skeleton: Skeleton | BVHSkeleton, kind: str = "angles28") -> np.ndarray:
    """Chain-size weights of the feature columns, summing to 1 (SPEC §4, §3b)."""
    _check_kind(kind)
    skeleton = _topology(skeleton)
    sizes = skeleton.chain_sizes
    if kind == "angles28":
        c = np.array([sizes[b] for b in skeleton.feature_bones], dtype=np.float64)
    else:
        root = 1 + max(sizes[b] for b in skeleton.children.get("root", []))
        c = np.repeat([root] + [sizes[b] for b in skeleton.bone_names], 3).astype(np.float64)
    return c / c.sum()


def chain_weights(skeleton: Skeleton | BVHSkeleton) -> np.ndarray:
    """Weights of the ``angles28`` columns (:attr:`Skeleton.feature_bones`), summing to 1."""
    return feature_weights(skeleton, "angles28")


def distance(x: np.ndarray, y: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Chain-weighted L2 ``sqrt(Σ w (x − y)²)`` over the last axis (broadcasts)."""
    diff = np.asarray(x, dtype=np.float64) - np.asarray(y, dtype=np.float64)
    return np.sqrt(np.sum(weights * diff * diff, axis=-1))
