"""Features in the heading frame: ``posH93`` and ``posH93rel`` (SPEC §3b),
the root and every bone end — position on the floor and heading removed,
height kept (``posH93rel``: the root's height removed too) — divided by the
leg length ``length_lfemur + length_ltibia``: ``(n_frames, 93)``, x, y, z per
point; and the velocity columns of ``angles28vel`` and ``angles28up``: how
fast the root and the ends of :func:`velocity_bones` move, in the frame's
heading frame, in leg lengths per second: ``(n_frames, 18)``.

The heading frame's x axis is the horizontal direction from the right hip
joint to the left (x when the hips are level with each other), y is up, z
their cross product.
"""
from __future__ import annotations

import numpy as np

from smofinder.core.compiled import njit
from smofinder.formats.asf import Skeleton


#: The bones whose ends' velocities ``angles28vel`` adds to the angles (with the root's).
VELOCITY_BONES = ("ltoes", "rtoes", "lhand", "rhand", "head")
#: ``angles28up``'s: the ankles and the wrists (the ends of the shins and forearms) for the
#: toes and the hands, whose ends rigs place differently (a BVH take and its AMC twin
#: differed by 0.24–0.33 leg lengths per second at the hands, 0.12–0.15 at the wrists), and which
#: measured better on HDM05 and CMU too (docs/method.md).
UP_VELOCITY_BONES = ("ltibia", "rtibia", "lradius", "rradius", "head")


def velocity_bones(kind: str) -> tuple[str, ...]:
    """The bones whose ends' velocities ``angles28vel`` / ``angles28up`` have (with the root's)."""
    return UP_VELOCITY_BONES if kind == "angles28up" else VELOCITY_BONES

#: Seconds either side of a frame over which its velocity is taken (a centred difference).
VELOCITY_LAG = 1 / 30


def heading_axis(skeleton: Skeleton, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each frame's heading x axis, the horizontal unit direction from the right hip joint
    to the left (x when the hips are one above the other): its x and z ``(n_frames,)``,
    from the points ``p`` ``(n_frames, 1 + n_bones, 3)``, y up."""
    hips = p[:, 1 + skeleton.bone_index["lhipjoint"]] - p[:, 1 + skeleton.bone_index["rhipjoint"]]
    ax, az = hips[:, 0], hips[:, 2]
    norm = np.sqrt(ax * ax + az * az)
    level = norm < 1e-6
    safe = np.where(level, 1.0, norm)
    return np.where(level, 1.0, ax / safe), np.where(level, 0.0, az / safe)


def heading_frame(skeleton: Skeleton, p: np.ndarray) -> np.ndarray:
    """Each frame's heading frame ``H`` ``(n_frames, 3, 3)``, its axes as columns
    (:func:`heading_axis`, up, their cross product), from the points ``p``
    ``(n_frames, 1 + n_bones, 3)``, y up."""
    ax, az = heading_axis(skeleton, p)
    a = np.stack([ax, np.zeros_like(ax), az], axis=1)
    up = np.array([0.0, 1.0, 0.0])
    return np.stack([a, np.broadcast_to(up, a.shape), np.cross(a, up)], axis=2)


def heading_positions(skeleton: Skeleton, p: np.ndarray, relative: bool) -> np.ndarray:
    """``(n_frames, 3 · (1 + n_bones))`` from the points ``p`` ``(n_frames, 1 + n_bones, 3)``, y up."""
    origin = p[:, 0].copy()
    if not relative:
        origin[:, 1] = 0.0
    v = p - origin[:, None, :]
    local = np.einsum("nij,npi->npj", heading_frame(skeleton, p), v)  # Hᵀ v for every point
    return (local / skeleton.leg_length).reshape(len(p), -1)


def velocity_lag(fps: float) -> int:
    """Frames either side of a frame that its velocity spans: :data:`VELOCITY_LAG` at ``fps``."""
    return max(1, round(VELOCITY_LAG * fps))


#: Locomotion exported in place (:func:`heading_velocities`): a frame is *held* where the lower
#: ankle slides back (against the heading) faster than :data:`IN_PLACE_SLIDE` leg lengths per
#: second while the root moves horizontally slower than :data:`IN_PLACE_RATIO` times that.  The
#: figure is carried wherever at least :data:`IN_PLACE_SHARE` of the frames within
#: :data:`IN_PLACE_WINDOW` seconds either side are held and the root moves slower than
#: :data:`IN_PLACE_RATIO` times their mean slide: at that mean, so that a game's run cycle, whose
#: planted foot slides back at 0 to 7 leg lengths per second and whose lower ankle is no planted
#: foot a third of the time, is carried at its runner's steady speed.  (A planted foot of real
#: mocap hardly slides, and where it does the root moves on.)
IN_PLACE_SLIDE = 0.2
IN_PLACE_RATIO = 0.2
IN_PLACE_WINDOW = 0.25
IN_PLACE_SHARE = 0.25


def in_place_window(fps: float) -> int:
    """Frames either side of a frame over which its in-place carry is averaged:
    :data:`IN_PLACE_WINDOW` at ``fps``."""
    return round(IN_PLACE_WINDOW * fps)


#: ``angles28up``'s velocities are soft-limited at this speed (leg lengths per second):
#: ``v · c / sqrt(c² + |v|²)`` for each point, so that the fast feet and hands of a
#: cartwheel, a kick or a sprint, which differ most between rigs and performers, count like
#: a brisk walk's while slow motions keep their speeds (chosen on rigs/, HDM05 and CMU:
#: docs/method.md).
VELOCITY_KNEE = 2.5


def heading_velocities(skeleton: Skeleton, p: np.ndarray, fps: float, bones: tuple[str, ...],
                       knee: float | None = None) -> np.ndarray:
    """``(n_frames, 3 · (1 + len(bones)))``: the velocities of the root and of the ends of
    ``bones``, ``(p[t + L] − p[t − L]) · fps / 2L`` (``L`` =
    :func:`velocity_lag`, the first and last frame repeated beyond the
    ends; locomotion held in place carried at its walker's speed, from the frames within
    :func:`in_place_window` around: :data:`IN_PLACE_SLIDE`), turned into frame ``t``'s
    heading frame, in leg lengths per second; with ``knee``,
    each point's velocity soft-limited there (:data:`VELOCITY_KNEE`).
    (:func:`heading_frame` written out: its x axis ``a`` (:func:`heading_axis`) is
    horizontal, so ``Hᵀ v`` is ``(a·v, v_y, a_x v_z − a_z v_x)``.)"""
    ankles = [1 + skeleton.bone_index[b] for b in ("ltibia", "rtibia")]
    rows = np.array([0] + [1 + skeleton.bone_index[b] for b in bones], dtype=np.int64)
    lag, n = velocity_lag(fps), len(p)
    scale = fps / (2 * lag) / skeleton.leg_length
    t = np.arange(n)
    before, after = np.maximum(t - lag, 0), np.minimum(t + lag, n - 1)  # the ends' frames repeated beyond
    # locomotion exported in place (game walk and run cycles: the root held still, the feet sliding
    # under it) is carried at the speed the planted (lower) ankle slides back, from the frames
    # around (_carry), so that a clip reads as its whole take does
    slide, root_h = np.empty((n, 3)), np.empty(n)
    _lower_ankle_slides(p, ankles[0], ankles[1], before, after, scale, slide, root_h)
    ax, az = heading_axis(skeleton, p)
    slide_h = np.hypot(slide[:, 0], slide[:, 2])
    back = slide[:, 2] * ax - slide[:, 0] * az < 0  # its heading z (forward) component
    held = back & (slide_h > IN_PLACE_SLIDE) & (root_h < IN_PLACE_RATIO * slide_h)
    out = np.empty((n, 3 * len(rows)))
    _heading_velocities(p, rows, before, after, scale, ax, az, _carry(slide, held, root_h, in_place_window(fps)),
                        0.0 if knee is None else float(knee), out)
    return out


def _carry(slide: np.ndarray, held: np.ndarray, root_h: np.ndarray, w: int) -> np.ndarray:
    """``(n_frames, 3)``: the velocity each frame is carried at (0 where it is not): the mean
    ``slide`` of the ``held`` frames within ``w`` frames of it, where they are at least
    :data:`IN_PLACE_SHARE` of those frames and the root's horizontal speed ``root_h`` is under
    :data:`IN_PLACE_RATIO` times that mean's (the window cut at the take's ends)."""
    n = len(held)
    if not held.any():
        return np.zeros((n, 3))
    sums = np.concatenate((np.zeros((1, 3)), np.cumsum(np.where(held[:, None], slide, 0.0), axis=0)))
    counts = np.concatenate(([0], np.cumsum(held)))
    t = np.arange(n)
    lo, hi = np.maximum(t - w, 0), np.minimum(t + w + 1, n)
    k = counts[hi] - counts[lo]
    mean = (sums[hi] - sums[lo]) / np.maximum(k, 1)[:, None]
    carried = (k >= IN_PLACE_SHARE * (hi - lo)) & (root_h < IN_PLACE_RATIO * np.hypot(mean[:, 0], mean[:, 2]))
    return np.where(carried[:, None], mean, 0.0)


@njit(cache=True, nogil=True)
def _lower_ankle_slides(p, left, right, before, after, scale, slide, root_h):
    """Into ``slide[t]``: the horizontal velocity of the lower of the ankles ``p[:, left]`` and
    ``p[:, right]`` in frame ``t`` (``(p[after[t]] − p[before[t]]) · scale``, y up, y set to 0);
    into ``root_h[t]``: the root's (``p[:, 0]``) horizontal speed."""
    for t in range(p.shape[0]):
        a, b = before[t], after[t]
        r = left if p[t, left, 1] <= p[t, right, 1] else right
        slide[t, 0], slide[t, 1], slide[t, 2] = (p[b, r, 0] - p[a, r, 0]) * scale, 0.0, (p[b, r, 2] - p[a, r, 2]) * scale
        root_h[t] = np.hypot((p[b, 0, 0] - p[a, 0, 0]) * scale, (p[b, 0, 2] - p[a, 0, 2]) * scale)


@njit(cache=True, nogil=True)
def _heading_velocities(p, rows, before, after, scale, ax, az, carry, knee, out):
    """Into ``out[t, 3i:3i + 3]``: ``(p[after[t], rows[i]] − p[before[t], rows[i]]) · scale −
    carry[t]`` turned into frame ``t``'s heading frame (its x axis ``(ax[t], 0, az[t])``),
    soft-limited at ``knee`` where ``knee`` > 0."""
    for t in range(p.shape[0]):
        a, b, cx, cy, cz = before[t], after[t], carry[t, 0], carry[t, 1], carry[t, 2]
        for i in range(rows.shape[0]):
            r = rows[i]
            vx = (p[b, r, 0] - p[a, r, 0]) * scale - cx
            vy = (p[b, r, 1] - p[a, r, 1]) * scale - cy
            vz = (p[b, r, 2] - p[a, r, 2]) * scale - cz
            hx, hz = vx * ax[t] + vz * az[t], vz * ax[t] - vx * az[t]
            if knee > 0.0:
                s = np.sqrt(1.0 + (hx * hx + vy * vy + hz * hz) / (knee * knee))
                hx, vy, hz = hx / s, vy / s, hz / s
            out[t, 3 * i], out[t, 3 * i + 1], out[t, 3 * i + 2] = hx, vy, hz
