"""Adaptive segmentation into LandMark frames (SPEC §5).

Greedy, in frame order: frame 0 is a landmark; each following frame belongs
to the current landmark ``L`` while ``d(f_t, f_L) < δ``; the first frame with
``d ≥ δ`` becomes the next landmark.  One compiled pass over the frames
computes each distance as :func:`smofinder.feature.kinds.distance` does (the same
products and numpy's pairwise order of summation, so the same bits).
"""
from __future__ import annotations

import numpy as np

from smofinder.core.compiled import njit
from smofinder.feature.distance import EXACT_TERMS, distance, sq_distance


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
    if features.ndim == 2 and weights.shape == features.shape[1:] and 0 < weights.size <= EXACT_TERMS:
        frames = np.empty(n, dtype=np.int64)
        frames = frames[:_landmarks(np.ascontiguousarray(features), weights, float(delta), frames)]
    else:
        frames = _landmarks_numpy(features, weights, delta)
    spans = np.diff(np.append(frames, n)).astype(np.int64)
    return frames, spans


@njit(cache=True, nogil=True)
def _landmarks(features, weights, delta, frames):
    """The landmark frames into ``frames``; returns their count."""
    n = features.shape[0]
    if n == 0:
        return 0
    frames[0] = 0
    count, landmark = 1, 0
    for t in range(1, n):
        if np.sqrt(sq_distance(features[t], features[landmark], weights)) >= delta:
            landmark = t
            frames[count] = t
            count += 1
    return count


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
