"""Feature columns and their chain weights (SPEC §4, §3b).

A column's weight is proportional to the size of the bone chain it moves:
the number of bones on the longest path from the bone down to a leaf, itself
included (``Skeleton.chain_sizes``); position columns take their point's
bone, the root one more than its largest child chain.  The weights sum to 1,
so the frame distance is ``d(x, y) = sqrt(Σ w (x − y)²)``
(:mod:`smofinder.feature.distance`).  A BVH skeleton's columns and weights are
those of the canonical CMU skeleton it maps to.
"""
from __future__ import annotations

import numpy as np

from smofinder.core.constants import FEATURE_KINDS
from smofinder.feature.positions import velocity_bones
from smofinder.feature.posture import POSTURE_COLUMNS
from smofinder.formats.asf import Skeleton
from smofinder.formats.bvh import BVHSkeleton
from smofinder.kinematics.rigs import CMU
from smofinder.motions.load import is_bvh



def check_kind(kind: str) -> None:
    """``ValueError`` for a feature kind that is not one of :data:`FEATURE_KINDS`."""
    if kind not in FEATURE_KINDS:
        raise ValueError(f"unknown feature kind {kind!r} (choose from {', '.join(FEATURE_KINDS)})")


def _topology(skeleton: Skeleton | BVHSkeleton) -> Skeleton:
    """The skeleton whose bones the columns are: an ASF skeleton itself, the canonical CMU one for BVH."""
    return CMU if is_bvh(skeleton) else skeleton


#: The share of the velocity columns in the weights of ``angles28vel`` (the angles' is
#: 1 − this): 0.1 / 1.1, chosen on HDM05 and CMU (docs/method.md).
VELOCITY_SHARE = 0.1 / 1.1
#: The shares of ``angles28up``'s weights: its angles (in their chain proportions), its
#: velocities and its posture columns (each of those evenly), chosen on HDM05, CMU and
#: rigs/ with the query's warping penalty and the velocities' knee (docs/method.md).
UP_SHARES = {"angles": 0.30, "velocities": 0.25, "posture": 0.45}


def feature_columns(skeleton: Skeleton | BVHSkeleton, kind: str = "angles28") -> tuple[str, ...]:
    """Column names: the feature bones for ``angles28`` (and ``angles28vel``,
    then ``root.vx`` … of its velocities; ``angles28up``, then
    :data:`~smofinder.feature.posture.POSTURE_COLUMNS`), ``joint.x`` … for the others."""
    check_kind(kind)
    skeleton = _topology(skeleton)
    if kind == "angles28":
        return skeleton.feature_bones
    if kind in ("angles28vel", "angles28up"):
        velocities = tuple(f"{j}.v{c}" for j in ("root", *velocity_bones(kind)) for c in "xyz")
        return skeleton.feature_bones + velocities + (POSTURE_COLUMNS if kind == "angles28up" else ())
    return tuple(f"{j}.{c}" for j in skeleton.joint_names for c in "xyz")


def feature_weights(skeleton: Skeleton | BVHSkeleton, kind: str = "angles28") -> np.ndarray:
    """Chain-size weights of the feature columns, summing to 1 (SPEC §4, §3b)."""
    check_kind(kind)
    skeleton = _topology(skeleton)
    sizes = skeleton.chain_sizes
    if kind in ("angles28", "angles28vel", "angles28up"):
        c = np.array([sizes[b] for b in skeleton.feature_bones], dtype=np.float64)
        n_vel = 3 * (1 + len(velocity_bones(kind)))
        if kind == "angles28vel":  # the angles' chain weights, then the velocities' share, evenly
            return np.concatenate([(1 - VELOCITY_SHARE) * c / c.sum(), np.full(n_vel, VELOCITY_SHARE / n_vel)])
        if kind == "angles28up":  # the angles' chain weights, the velocities' and the posture's shares, evenly
            n_up = len(POSTURE_COLUMNS)
            return np.concatenate([UP_SHARES["angles"] * c / c.sum(), np.full(n_vel, UP_SHARES["velocities"] / n_vel),
                                   np.full(n_up, UP_SHARES["posture"] / n_up)])
    else:
        root = 1 + max(sizes[b] for b in skeleton.children.get("root", []))
        c = np.repeat([root] + [sizes[b] for b in skeleton.bone_names], 3).astype(np.float64)
    return c / c.sum()


def chain_weights(skeleton: Skeleton | BVHSkeleton) -> np.ndarray:
    """Weights of the ``angles28`` columns (:attr:`Skeleton.feature_bones`), summing to 1."""
    return feature_weights(skeleton, "angles28")
