"""Slow, obvious reference implementations used to check the fast code.

Plain scans and per-frame, per-bone loops written from SPEC §2–5 and the
DTW definition, no code shared with the package: brute-force range and kNN
search, forward kinematics, the angles28 feature, the velocities (with the
in-place carry of docs/rigs.md), chain sizes, the weighted
distance, greedy segmentation and O(nm) DTW.
"""
from __future__ import annotations

import math

import numpy as np


def brute_force_range(points: np.ndarray, q: np.ndarray,
                      radius: float) -> tuple[np.ndarray, np.ndarray]:
    """(indices int64, distances float64) of all rows p of ``points`` (n, d) with
    ||q - p|| <= radius, sorted by distance, ties by index.  Scans every row."""
    dist = np.linalg.norm(np.asarray(points, dtype=np.float64) - np.asarray(q, dtype=np.float64),
                          axis=1)
    inside = np.flatnonzero(dist <= radius)
    order = sorted(inside.tolist(), key=lambda i: (dist[i], i))
    return np.array(order, dtype=np.int64), dist[order].astype(np.float64)


def brute_force_knn(points: np.ndarray, q: np.ndarray, k: int,
                    max_radius: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """The k rows of ``points`` (n, d) nearest to q with distance <= max_radius (fewer if
    fewer exist), as (indices int64, distances float64) sorted by distance, ties by index."""
    idx, dist = brute_force_range(points, q, max_radius)
    return idx[:k], dist[:k]


def rot(axis: str, a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    if axis == "X":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "Y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def euler(angles, order: str) -> np.ndarray:
    """R = R_C(c) · R_B(b) · R_A(a) for order ABC."""
    r = np.eye(3)
    for a, axis in zip(angles, order):
        r = rot(axis, a) @ r
    return r


def pose(skeleton, motion, frame: int) -> tuple[dict, dict]:
    """(G, p) of one frame: dicts joint name -> rotation (3, 3) / point (3,)."""
    scale = math.pi / 180 if motion.angle_unit == "deg" else 1.0
    root_vals = dict(zip(skeleton.root_order, motion.values["root"][frame]))
    c_root = euler(skeleton.root_orientation, skeleton.root_axis)
    m_root = euler([root_vals[ch] * scale for ch in skeleton.root_order if ch.startswith("r")],
                   "".join(ch[1].upper() for ch in skeleton.root_order if ch.startswith("r")))
    G = {"root": c_root @ m_root @ np.linalg.inv(c_root)}
    p = {"root": np.array([root_vals.get("tx", 0.0), root_vals.get("ty", 0.0), root_vals.get("tz", 0.0)])}
    pending = list(skeleton.bones)
    while pending:
        bone = pending.pop(0)
        parent = skeleton.parent[bone.name]
        if parent not in G:
            pending.append(bone)
            continue
        c = euler(bone.axis, bone.axis_order)
        rdofs = [(i, d) for i, d in enumerate(bone.dof) if d.startswith("r")]
        vals = motion.values[bone.name][frame] if bone.dof else []
        m = euler([vals[i] * scale for i, _ in rdofs], "".join(d[1].upper() for _, d in rdofs))
        G[bone.name] = G[parent] @ c @ m @ np.linalg.inv(c)
        p[bone.name] = p[parent] + bone.length * (G[bone.name] @ bone.direction)
    return G, p


def positions(skeleton, motion) -> np.ndarray:
    out = np.zeros((motion.n_frames, 1 + len(skeleton.bones), 3))
    for t in range(motion.n_frames):
        _, p = pose(skeleton, motion, t)
        out[t, 0] = p["root"]
        for i, bone in enumerate(skeleton.bones):
            out[t, 1 + i] = p[bone.name]
    return out


def angles28(skeleton, motion) -> np.ndarray:
    bones = [b for b in skeleton.bones if b.name not in ("lhipjoint", "rhipjoint")]
    out = np.zeros((motion.n_frames, len(bones)))
    for t in range(motion.n_frames):
        G, p = pose(skeleton, motion, t)
        r = np.cross(p["lhipjoint"] - p["root"], p["rhipjoint"] - p["root"])
        r = r / np.linalg.norm(r)
        for j, bone in enumerate(bones):
            u = G[bone.name] @ bone.direction
            u = u / np.linalg.norm(u)
            out[t, j] = math.acos(max(-1.0, min(1.0, float(r @ u))))
    return out


def posture(skeleton, motion) -> np.ndarray:
    """The posture columns of ``angles28up``, frame by frame from :func:`pose`: the angles of
    the spine (root to the end of upperneck) and of the body plane's normal to the up axis
    (y), and the root's height above the lower toe's end in leg lengths."""
    out = np.zeros((motion.n_frames, 3))
    leg = skeleton.bone("lfemur").length + skeleton.bone("ltibia").length
    for t in range(motion.n_frames):
        _, p = pose(skeleton, motion, t)
        r = np.cross(p["lhipjoint"] - p["root"], p["rhipjoint"] - p["root"])
        spine = p["upperneck"] - p["root"]
        out[t, 0] = math.acos(max(-1.0, min(1.0, float(spine[1] / np.linalg.norm(spine)))))
        out[t, 1] = math.acos(max(-1.0, min(1.0, float(r[1] / np.linalg.norm(r)))))
        out[t, 2] = (p["root"][1] - min(p["ltoes"][1], p["rtoes"][1])) / leg
    return out


def velocities(skeleton, motion, bones, lag: int, knee: float | None = None) -> np.ndarray:
    """The velocity columns of ``angles28vel`` / ``angles28up`` of an ASF motion, frame by frame
    from :func:`pose`: :func:`point_velocities` of the root and each bone end of ``bones``,
    in leg lengths (``lfemur`` + ``ltibia``) per second, in frame ``t``'s heading frame; with
    ``knee`` (``angles28up``), soft-limited.  (Mocap: hardly a frame is carried as locomotion
    exported in place.)"""
    names = ["root", *bones, "lhipjoint", "rhipjoint", "ltibia", "rtibia"]
    points = np.array([[p[name] for name in names] for p in (pose(skeleton, motion, t)[1]
                                                             for t in range(motion.n_frames))])
    leg = skeleton.bone("lfemur").length + skeleton.bone("ltibia").length
    k = 1 + len(bones)
    return point_velocities(points, motion.fps, leg, list(range(k)), (k, k + 1), (k + 2, k + 3), lag,
                            round(0.25 * motion.fps), knee)


def point_velocities(points: np.ndarray, fps: float, leg: float, rows: list[int], hips: tuple[int, int],
                     ankles: tuple[int, int], lag: int, window: int, knee: float | None = None) -> np.ndarray:
    """The velocity columns of ``angles28vel`` / ``angles28up`` from world points ``(n, m, 3)``
    (y up), frame by frame: ``(p[t + lag] − p[t − lag]) · fps / (2 lag) / leg`` (frames clamped
    to the motion) in frame ``t``'s heading frame (x the horizontal direction from the right
    hip joint to the left, y up, z = x × y), each point's ``v`` as ``v · knee / sqrt(knee² +
    |v|²)`` with ``knee``, and locomotion held in place carried (docs/rigs.md): ``rows`` the
    points whose velocities are wanted (the root first), ``hips`` the left and right hip joints' rows,
    ``ankles`` the left and right ankles' rows.  A frame is held where the lower ankle (the left
    on a tie) slides back against the heading faster than 0.2 leg lengths per second and the
    root moves horizontally slower than a fifth of that; a frame is carried, at the mean slide
    of the held frames within ``window`` frames of it, where they are at least a quarter of
    those frames and its root moves slower than a fifth of that mean's speed."""
    n = len(points)

    def vel(t, r):
        return (points[min(n - 1, t + lag), r] - points[max(0, t - lag), r]) * fps / (2 * lag) / leg

    def axis(t):
        h = points[t, hips[0]] - points[t, hips[1]]
        norm = math.hypot(h[0], h[2])
        return (1.0, 0.0) if norm < 1e-6 else (h[0] / norm, h[2] / norm)

    slide, held, root_h = [], [], []
    for t in range(n):
        lower = ankles[0] if points[t, ankles[0], 1] <= points[t, ankles[1], 1] else ankles[1]
        s = vel(t, lower)
        s[1] = 0.0
        ax, az = axis(t)
        speed, root = math.hypot(s[0], s[2]), vel(t, rows[0])
        slide.append(s)
        root_h.append(math.hypot(root[0], root[2]))
        held.append(s[2] * ax - s[0] * az < 0 and speed > 0.2 and root_h[t] < 0.2 * speed)
    out = np.zeros((n, 3 * len(rows)))
    for t in range(n):
        around = range(max(0, t - window), min(n, t + window + 1))
        mine = [slide[u] for u in around if held[u]]
        carry = np.zeros(3)
        if mine and len(mine) >= 0.25 * len(around):
            mean = np.mean(mine, axis=0)
            if root_h[t] < 0.2 * math.hypot(mean[0], mean[2]):
                carry = mean
        ax, az = axis(t)
        for k, r in enumerate(rows):
            v = vel(t, r) - carry
            local = np.array([v[0] * ax + v[2] * az, v[1], v[2] * ax - v[0] * az])
            if knee is not None:
                local = local * knee / math.sqrt(knee * knee + float(local @ local))
            out[t, 3 * k:3 * k + 3] = local
    return out


def chain_size(skeleton, name: str) -> int:
    kids = [c for c, p in skeleton.parent.items() if p == name]
    return 1 + max((chain_size(skeleton, k) for k in kids), default=0)


def wdist(x, y, w) -> float:
    return math.sqrt(sum(wi * (a - b) ** 2 for wi, a, b in zip(w, x, y)))


def segment(feats, w, delta):
    frames = [0]
    for t in range(1, len(feats)):
        if wdist(feats[t], feats[frames[-1]], w) >= delta:
            frames.append(t)
    spans = [b - a for a, b in zip(frames, frames[1:] + [len(feats)])]
    return frames, spans


def dtw(a, b, penalty: float = 0.0) -> float:
    """Plain O(nm) symmetric DTW (diagonal weight 2, first cell 2, ``penalty``
    added by every horizontal and vertical step), / (n + m)."""
    n, m = len(a), len(b)
    D = np.full((n, m), np.inf)
    for i in range(n):
        for j in range(m):
            d = float(np.linalg.norm(a[i] - b[j]))
            if i == 0 and j == 0:
                D[i, j] = 2 * d
                continue
            best = math.inf
            if i > 0:
                best = min(best, D[i - 1, j] + d + penalty)
            if j > 0:
                best = min(best, D[i, j - 1] + d + penalty)
            if i > 0 and j > 0:
                best = min(best, D[i - 1, j - 1] + 2 * d)
            D[i, j] = best
    return D[n - 1, m - 1] / (n + m)


def dtw_open_end(a, b, min_len: int, penalty: float = 0.0) -> tuple[float, int]:
    """The best ``dtw(a, b[:j + 1])`` over ``j >= min_len - 1``, and that ``j``
    (one plain DTW per end: slow and obvious)."""
    best = (math.inf, -1)
    for j in range(min_len - 1, len(b)):
        c = dtw(a, b[:j + 1], penalty)
        if c < best[0]:
            best = (c, j)
    return best
