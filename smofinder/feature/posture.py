"""The posture columns of ``angles28up``: how the body stands to the world's
vertical, which the angles (all taken to the body plane's normal) do not tell
(lying on the back reads as standing to them; a crouch as a straight stance).

Three columns a frame, from the points ``p`` ``(n_frames, 1 + n_bones, 3)``
(root, bone ends; y up):

* ``spine.up``: the angle in radians ``[0, π]`` between the up axis and the
  spine, from the root to the end of ``upperneck``;
* ``normal.up``: the angle between the up axis and the body plane's normal,
  the normal ``angles28`` measures its angles to (:func:`~smofinder.kinematics.bodycheck.body_normal`);
* ``root.height``: the root's height above the lower of the two toes' ends,
  in leg lengths (``length_lfemur + length_ltibia``).
"""
from __future__ import annotations

import numpy as np

from smofinder.formats.asf import Skeleton
from smofinder.kinematics.bodycheck import body_normal

#: The bones the posture columns read (besides the hip joints and the root).
POSTURE_BONES = ("upperneck", "ltoes", "rtoes")
#: Their column names, in order.
POSTURE_COLUMNS = ("spine.up", "normal.up", "root.height")


def posture(skeleton: Skeleton, p: np.ndarray, normal_sign: float = 1.0, spine: int = -1) -> np.ndarray:
    """``(n_frames, 3)``: :data:`POSTURE_COLUMNS` of the points ``p`` ``(n_frames, 1 + n_bones, 3)``
    (``normal_sign`` and ``spine``: the body plane as :func:`~smofinder.feature.angles.pose_angles` takes it)."""
    at = {b: 1 + skeleton.bone_index[b] for b in ("lhipjoint", "rhipjoint", *POSTURE_BONES)}
    root = p[:, 0]
    normal = body_normal(root, p[:, at["lhipjoint"]], p[:, at["rhipjoint"]], p[:, spine] if spine >= 0 else None)
    back = p[:, at["upperneck"]] - root
    out = np.empty((len(p), 3))
    with np.errstate(invalid="ignore", divide="ignore"):  # a degenerate plane or spine: NaN, which the caller reports
        out[:, 0] = back[:, 1] / np.sqrt(np.einsum("ij,ij->i", back, back))
        out[:, 1] = normal[:, 1] * normal_sign / np.sqrt(np.einsum("ij,ij->i", normal, normal))
    np.arccos(np.clip(out[:, :2], -1.0, 1.0, out=out[:, :2]), out=out[:, :2])
    out[:, 2] = (root[:, 1] - np.minimum(p[:, at["ltoes"], 1], p[:, at["rtoes"], 1])) / skeleton.leg_length
    return out
