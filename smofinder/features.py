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
"""
from __future__ import annotations

import warnings

import numpy as np

from .amc import Motion
from .asf import Skeleton
from .errors import SkeletonMismatch
from .kinematics import forward

FEATURE_KINDS = ("angles28", "posH93", "posH93rel")


def _require(skeleton: Skeleton, bones: tuple[str, ...], kind: str) -> None:
    missing = [b for b in bones if b not in skeleton.bone_index]
    if missing:
        raise SkeletonMismatch(f"{skeleton.path}: the {kind} feature needs bone(s) {', '.join(missing)}")


def _check_kind(kind: str) -> None:
    if kind not in FEATURE_KINDS:
        raise ValueError(f"unknown feature kind {kind!r} (choose from {', '.join(FEATURE_KINDS)})")


def features(skeleton: Skeleton, motion: Motion, kind: str = "angles28") -> np.ndarray:
    """Feature vectors of every frame: ``(n_frames, n_columns)`` float64,
    columns as :func:`feature_columns`."""
    _check_kind(kind)
    _require(skeleton, ("lhipjoint", "rhipjoint"), kind)
    g, p = forward(skeleton, motion)
    if kind == "angles28":
        return _angles(skeleton, g, p)
    _require(skeleton, ("lfemur", "ltibia"), kind)
    return _heading_positions(skeleton, p, relative=(kind == "posH93rel"))


def _angles(skeleton: Skeleton, g: np.ndarray, p: np.ndarray) -> np.ndarray:
    root = p[:, 0]
    lhip = p[:, 1 + skeleton.bone_index["lhipjoint"]]
    rhip = p[:, 1 + skeleton.bone_index["rhipjoint"]]
    r = np.cross(lhip - root, rhip - root)
    r /= np.linalg.norm(r, axis=1, keepdims=True)

    names = skeleton.feature_bones
    idx = np.array([skeleton.bone_index[n] for n in names])
    direction = np.array([skeleton.bones[i].direction for i in idx])
    norm = np.linalg.norm(direction, axis=1)
    degenerate = (norm == 0) | (np.array([skeleton.bones[i].length for i in idx]) == 0)
    if degenerate.any():
        bad = ", ".join(n for n, d in zip(names, degenerate) if d)
        warnings.warn(f"{skeleton.path}: bone(s) {bad} have zero length or direction; their angle is set to π/2")
    unit = direction / np.where(norm == 0, 1.0, norm)[:, None]
    u = np.einsum("nbij,bj->nbi", g[:, 1 + idx], unit)
    theta = np.arccos(np.clip(np.einsum("nbi,ni->nb", u, r), -1.0, 1.0))
    theta[:, degenerate] = np.pi / 2
    return theta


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
    scale = skeleton.bone("lfemur").length + skeleton.bone("ltibia").length
    return (local / scale).reshape(len(p), -1)


def feature_columns(skeleton: Skeleton, kind: str = "angles28") -> tuple[str, ...]:
    """Column names: the feature bones for ``angles28``, ``joint.x`` … for the others."""
    _check_kind(kind)
    if kind == "angles28":
        return skeleton.feature_bones
    return tuple(f"{j}.{c}" for j in skeleton.joint_names for c in "xyz")


def feature_weights(skeleton: Skeleton, kind: str = "angles28") -> np.ndarray:
    """Chain-size weights of the feature columns, summing to 1 (SPEC §4, §3b)."""
    _check_kind(kind)
    sizes = skeleton.chain_sizes
    if kind == "angles28":
        c = np.array([sizes[b] for b in skeleton.feature_bones], dtype=np.float64)
    else:
        root = 1 + max(sizes[b] for b in skeleton.children.get("root", []))
        c = np.repeat([root] + [sizes[b] for b in skeleton.bone_names], 3).astype(np.float64)
    return c / c.sum()


def chain_weights(skeleton: Skeleton) -> np.ndarray:
    """Weights of the ``angles28`` columns (:attr:`Skeleton.feature_bones`), summing to 1."""
    return feature_weights(skeleton, "angles28")


def distance(x: np.ndarray, y: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Chain-weighted L2 ``sqrt(Σ w (x − y)²)`` over the last axis (broadcasts)."""
    diff = np.asarray(x, dtype=np.float64) - np.asarray(y, dtype=np.float64)
    return np.sqrt(np.sum(weights * diff * diff, axis=-1))
