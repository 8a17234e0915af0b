"""Per-frame features, chosen by name (SPEC §3, §3b).

``angles28``
    The paper's feature (:mod:`smofinder.feature.angles`): for every bone
    except the hip joints, the angle in radians ``[0, π]`` between the bone's
    world direction and the normal of the body plane.  ``(n_frames, 28)`` for
    a CMU/HDM05 skeleton, columns :attr:`Skeleton.feature_bones`.
``angles28vel``
    ``angles28`` and, after its columns, how fast the root, the toes, the
    hands and the head move in the heading frame, in leg lengths per second
    (:func:`~smofinder.feature.positions.heading_velocities`): ``(n_frames,
    46)``.  The speed tells a kick from a step and a run from a walk, which
    the pose alone does not (measured: bench/RESULTS.md, docs/method.md).
``angles28up`` (the default)
    ``angles28`` and, after its columns, how fast the root, the ankles, the
    wrists and the head move (as ``angles28vel``'s,
    :data:`~smofinder.feature.positions.UP_VELOCITY_BONES`),
    then how the body stands to the world's vertical
    (:mod:`~smofinder.feature.posture`: the spine's and the body plane's
    angles to it, the root's height over the toes): ``(n_frames, 49)``.  The angles, all taken to the body plane, read lying on the back as
    standing and a crouch as a straight stance.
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

from smofinder.core.constants import DEFAULT_FEATURE, FEATURE_DELTAS, WARP_PENALTIES
from smofinder.core.errors import FormatError, SkeletonMismatch
from smofinder.feature.angles import plane_angles, pose_angles
from smofinder.feature.positions import (VELOCITY_KNEE, heading_positions, heading_velocities, in_place_window,
                                         velocity_bones, velocity_lag)
from smofinder.feature.posture import POSTURE_BONES, posture
from smofinder.feature.weights import check_kind
from smofinder.formats.asf import Skeleton
from smofinder.kinematics.asf import forward, unit_directions
from smofinder.kinematics.pose import canonical_pose
from smofinder.motions.load import AnyMotion, AnySkeleton, is_bvh, require_finite



#: The kinds that add velocities (and so read frames around each frame) to the angles.
WITH_VELOCITIES = ("angles28vel", "angles28up")


def default_delta(feature: str) -> float:
    """The δ a new index of ``feature`` gets unless told otherwise."""
    return FEATURE_DELTAS[feature]


def default_warp_penalty(feature: str) -> float:
    """What the query's DTW adds per horizontal or vertical step for ``feature``
    unless told otherwise (:data:`~smofinder.core.constants.WARP_PENALTIES`)."""
    return WARP_PENALTIES[feature]


def context_frames(feature: str, fps: float) -> int:
    """Frames either side of a frame that its feature reads (velocities span
    some, and the in-place carry averages over more): a clip's features are computed
    with that much of its motion around it."""
    return velocity_lag(fps) + in_place_window(fps) if feature in WITH_VELOCITIES else 0


def _require(skeleton: Skeleton, bones: tuple[str, ...], kind: str) -> None:
    missing = [b for b in bones if b not in skeleton.bone_index]
    if missing:
        raise SkeletonMismatch(f"{skeleton.path}: the {kind} feature needs bone(s) {', '.join(missing)}")


def _bones_of(kind: str) -> tuple[str, ...]:
    """The bones (besides the hip joints) that ``angles28vel`` / ``angles28up`` read."""
    return ("lfemur", "ltibia", *velocity_bones(kind), *(POSTURE_BONES if kind == "angles28up" else ()))


def _after_angles(skeleton: Skeleton, angles: np.ndarray, points: np.ndarray, fps: float, kind: str,
                  normal_sign: float = 1.0, spine: int = -1) -> np.ndarray:
    """``angles28vel`` / ``angles28up`` from the angles and the points ``(n_frames, 1 + n_bones, 3)``:
    the angles, the velocities, and for ``angles28up`` the posture columns."""
    knee = VELOCITY_KNEE if kind == "angles28up" else None
    columns = [angles, heading_velocities(skeleton, points, fps, velocity_bones(kind), knee)]
    if kind == "angles28up":
        columns.append(posture(skeleton, points, normal_sign, spine))
    return np.concatenate(columns, axis=1)


def features(skeleton: AnySkeleton, motion: AnyMotion, kind: str = DEFAULT_FEATURE) -> np.ndarray:
    """Feature vectors of every frame in feature ``kind`` (default: the one every new index uses,
    ``angles28up``): ``(n_frames, n_columns)`` float64,
    columns as :func:`~smofinder.feature.weights.feature_columns`; all finite, or
    :class:`FormatError` naming the motion file and its first bad frames (:func:`require_finite`)."""
    feats = _features(skeleton, motion, kind)
    if not np.isfinite(feats).all():
        _check_plane(skeleton, kind)  # the reason, when the body plane is undefined
        require_finite(feats, motion, "features")
    return feats


def _features(skeleton: AnySkeleton, motion: AnyMotion, kind: str) -> np.ndarray:
    check_kind(kind)
    if is_bvh(skeleton):
        description, directions, points, sign = canonical_pose(skeleton, motion)
        return pose_features(description, directions, points, kind, normal_sign=sign, fps=motion.fps,
                             spine=skeleton.mapping.spine)
    _require(skeleton, ("lhipjoint", "rhipjoint"), kind)
    if kind == "angles28":
        angles, degenerate = plane_angles(skeleton, motion)
        _warn_degenerate(skeleton, degenerate)
        return angles
    if kind in WITH_VELOCITIES:
        _require(skeleton, _bones_of(kind), kind)
        angles, degenerate, points = plane_angles(skeleton, motion, with_points=True)  # one compiled pass
        _warn_degenerate(skeleton, degenerate)
        return _after_angles(skeleton, angles, points, motion.fps, kind)
    g, p = forward(skeleton, motion)
    return pose_features(skeleton, None, p, kind)


def checked_features(skeleton: AnySkeleton, motion: AnyMotion, kind: str = "angles28") -> np.ndarray:
    """:func:`features` (all finite, or a per-file error) for the ingest
    worker: also :class:`SkeletonMismatch` naming the skeleton file when
    its body plane is undefined (``angles28``; :func:`body_plane_problem`)."""
    check_kind(kind)
    _check_plane(skeleton, kind)
    return features(skeleton, motion, kind)


def _check_plane(skeleton: AnySkeleton, kind: str) -> None:
    """:class:`SkeletonMismatch` naming the skeleton file if ``kind`` needs its body plane and it is undefined."""
    if kind in ("angles28", *WITH_VELOCITIES):
        described = skeleton.mapping.description if is_bvh(skeleton) and skeleton.mapping is not None else skeleton
        own = is_bvh(skeleton) and skeleton.mapping is not None and (skeleton.mapping.spine >= 0
                                                                       or skeleton.mapping.hips is not None)
        problem = body_plane_problem(described) if not is_bvh(described) and not own else None  # the mapping
        # took the plane through CMU's hip points, or from the hip line and the spine (kinematics/mapping.py)
        if problem:
            raise SkeletonMismatch(f"{skeleton.path}: {problem}")


def body_plane_problem(skeleton: Skeleton) -> str | None:
    """Why the body plane of an ASF skeleton (through the root and the ends
    of the two hip joint bones, SPEC §3) is undefined, or ``None``: a hip
    joint of zero length or direction, or hips in one line with the root at rest."""
    if any(b not in skeleton.bone_index for b in ("lhipjoint", "rhipjoint")):
        return None  # features() says which bones are missing
    ends = []
    for hip in ("lhipjoint", "rhipjoint"):
        bone = skeleton.bone(hip)
        if bone.length == 0 or not np.any(bone.direction):
            return f"{hip} has zero length: the body plane is undefined"
        end, name = np.zeros(3), hip
        while name != "root":  # the rest pose: every rotation 0
            b = skeleton.bone(name)
            end = end + b.length * np.asarray(b.direction, dtype=np.float64)
            name = skeleton.parent.get(name, "root")
        ends.append(end)
    with np.errstate(over="ignore", invalid="ignore"):
        normal = np.linalg.norm(np.cross(*ends))
        scale = np.linalg.norm(ends[0]) * np.linalg.norm(ends[1])
    if not (normal > 1e-9 * scale):
        return "the hip joints lie in one line with the root: the body plane is undefined"
    return None


def pose_features(skeleton: Skeleton, directions: np.ndarray | None, points: np.ndarray,
                  kind: str = "angles28", normal_sign: float = 1.0, fps: float | None = None,
                  spine: int = -1) -> np.ndarray:
    """Features of a pose computed elsewhere.  ``skeleton`` describes the bones
    (names, hierarchy, lengths); ``directions`` ``(n_frames, n_bones, 3)`` are
    their unit world directions (a zero row gives the angle π/2; only
    ``angles28`` needs them); ``points`` ``(n_frames, 1 + n_bones, 3)`` the
    root and every bone end, y up; ``normal_sign`` -1 turns the body plane's
    normal round and ``spine`` ≥ 0 takes it from the hip line and that point
    of ``points`` (a rig whose hips are level with its root; both: see
    :mod:`smofinder.kinematics.mapping`); ``fps`` the frame rate
    (``angles28vel`` and ``angles28up`` need it)."""
    check_kind(kind)
    _require(skeleton, ("lhipjoint", "rhipjoint"), kind)
    if kind == "angles28":
        return pose_angles(skeleton, directions, points, normal_sign, spine)
    if kind in WITH_VELOCITIES:
        if fps is None:
            raise ValueError(f"{kind} needs the frame rate (fps)")
        _require(skeleton, _bones_of(kind), kind)
        return _after_angles(skeleton, pose_angles(skeleton, directions, points, normal_sign, spine), points, fps,
                             kind, normal_sign, spine)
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
