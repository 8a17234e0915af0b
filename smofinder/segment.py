"""Adaptive segmentation into LandMark frames (SPEC §5).

Greedy, in frame order: frame 0 is a landmark; each following frame belongs
to the current landmark ``L`` while ``d(f_t, f_L) < δ``; the first frame with
``d ≥ δ`` becomes the next landmark.  One compiled pass over the frames
computes each distance as :func:`smofinder.features.distance` does (the same
products and numpy's pairwise order of summation, so the same bits).
"""
from __future__ import annotations

import numba
import numpy as np

from .features import distance

_PAIRWISE_BLOCK = 128  # numpy sums up to this many terms with 8 accumulators, more by halving


def segment(features: np.ndarray, weights: np.ndarray, delta: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Landmarks of one motion.

    ``features`` ``(n_frames, n_columns)``, ``weights`` ``(n_columns,)``.
    Returns ``(frames, spans)``, both int64 ``(n_landmarks,)``: the 0-based
    landmark frames and the number of frames each stands for (itself
    included; the spans add up to ``n_frames``)."""
    features = np.asarray(features, dtype=np.float64)
    n = len(features)
    if delta <= 0:
        raise ValueError(f"delta must be positive, got {delta}")
    weights = np.asarray(weights, dtype=np.float64)
    if features.ndim == 2 and weights.shape == features.shape[1:] and 0 < weights.size <= _PAIRWISE_BLOCK:
        frames = np.empty(n, dtype=np.int64)
        frames = frames[:_landmarks(np.ascontiguousarray(features), weights, float(delta), frames)]
    else:
        frames = _landmarks_numpy(features, weights, delta)
    spans = np.diff(np.append(frames, n)).astype(np.int64)
    return frames, spans


@numba.njit(cache=True, nogil=True)
def _landmarks(features, weights, delta, frames):
    """The landmark frames into ``frames``; returns their count."""
    n, m = features.shape
    if n == 0:
        return 0
    terms = np.empty(m)
    frames[0] = 0
    count, landmark = 1, 0
    for t in range(1, n):
        for j in range(m):
            d = features[t, j] - features[landmark, j]
            terms[j] = weights[j] * d * d
        if np.sqrt(_pairwise_sum(terms)) >= delta:
            landmark = t
            frames[count] = t
            count += 1
    return count


@numba.njit(cache=True, nogil=True, inline="always")
def _pairwise_sum(a):
    """``np.sum`` of up to 128 numbers, in numpy's order (its ``pairwise_sum``)."""
    n = a.shape[0]
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[i]
        return res
    r0, r1, r2, r3, r4, r5, r6, r7 = a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7]
    i = 8
    while i < n - n % 8:
        r0 += a[i]
        r1 += a[i + 1]
        r2 += a[i + 2]
        r3 += a[i + 3]
        r4 += a[i + 4]
        r5 += a[i + 5]
        r6 += a[i + 6]
        r7 += a[i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[i]
        i += 1
    return res


def _landmarks_numpy(features: np.ndarray, weights: np.ndarray, delta: float) -> np.ndarray:
    """The same landmarks with numpy a window at time (any number of columns)."""
    n = len(features)
    frames = [0] if n else []
    landmark, t = 0, 1
    window = 16
    while t < n:
        stop = min(n, t + window)
        far = np.flatnonzero(distance(features[t:stop], features[landmark], weights) >= delta)
        if far.size:
            landmark = t + int(far[0])
            frames.append(landmark)
            t, window = landmark + 1, 16
        else:
            t, window = stop, window * 2
    return np.array(frames, dtype=np.int64)
