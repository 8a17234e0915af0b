"""Per-frame features, chosen by name (SPEC §3, §3b).

``angles28``
    The paper's feature (:mod:`smofinder.feature.angles`): for every bone
    except the hip joints, the angle in radians ``[0, π]`` between the bone's
    world direction and the normal of the body plane.  ``(n_frames, 28)`` for
    a CMU/HDM05 skeleton, columns :attr:`Skeleton.feature_bones`.
``posH93``, ``posH93rel``
    The root and every bone end in the heading frame, in leg lengths
    (:mod:`smofinder.feature.positions`): ``(n_frames, 93)``.

Columns and weights: :mod:`smofinder.feature.weights`; the distance:
:mod:`smofinder.feature.distance`.  A BVH skeleton's features are those of
the canonical CMU bones it maps to (:mod:`smofinder.kinematics.mapping`):
same columns, same weights, so motions of both formats and of different
skeletons compare.
"""
from __future__ import annotations

import warnings

import numpy as np

from smofinder.constants import FEATURE_DELTAS
from smofinder.errors import SkeletonMismatch
from smofinder.feature.angles import plane_angles, pose_angles
from smofinder.feature.positions import heading_positions
from smofinder.feature.weights import check_kind
from smofinder.formats.asf import Skeleton
from smofinder.kinematics.asf import forward, unit_directions
from smofinder.kinematics.mapping import canonical_pose
from smofinder.load import AnyMotion, AnySkeleton, is_bvh



def default_delta(feature: str) -> float:
    """The δ a new index of ``feature`` gets unless told otherwise."""
    return FEATURE_DELTAS[feature]


def _require(skeleton: Skeleton, bones: tuple[str, ...], kind: str) -> None:
    missing = [b for b in bones if b not in skeleton.bone_index]
    if missing:
        raise SkeletonMismatch(f"{skeleton.path}: the {kind} feature needs bone(s) {', '.join(missing)}")


def features(skeleton: AnySkeleton, motion: AnyMotion, kind: str = "angles28") -> np.ndarray:
    """Feature vectors of every frame: ``(n_frames, n_columns)`` float64,
    columns as :func:`~smofinder.feature.weights.feature_columns`."""
    check_kind(kind)
    if is_bvh(skeleton):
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
    normal round (see :mod:`smofinder.kinematics.mapping`)."""
    check_kind(kind)
    _require(skeleton, ("lhipjoint", "rhipjoint"), kind)
    if kind == "angles28":
        return pose_angles(skeleton, directions, points, normal_sign)
    _require(skeleton, ("lfemur", "ltibia"), kind)
    return heading_positions(skeleton, points, relative=(kind == "posH93rel"))


def bone_directions(skeleton: Skeleton, g: np.ndarray) -> np.ndarray:
    """World directions ``u_b = G_b · direction_b`` (unit) of every bone,
    ``(n_frames, n_bones, 3)``, from the rotations ``g`` of
    :func:`~smofinder.kinematics.asf.forward`; zero for a bone of zero length or
    direction (with a warning naming the feature bones among them)."""
    unit, degenerate = unit_directions(skeleton)
    _warn_degenerate(skeleton, [b.name for b, d in zip(skeleton.bones, degenerate) if d and b.name in skeleton.feature_bones])
    return np.einsum("nbij,bj->nbi", g[:, 1:], unit)


def _warn_degenerate(skeleton: Skeleton, bad) -> None:
    if bad:
        warnings.warn(f"{skeleton.path}: bone(s) {', '.join(bad)} have zero length or direction; their angle is set to π/2")
