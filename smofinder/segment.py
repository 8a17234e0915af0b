"""Adaptive segmentation into LandMark frames (SPEC §5).

Greedy, in frame order: frame 0 is a landmark; each following frame belongs
to the current landmark ``L`` while ``d(f_t, f_L) < δ``; the first frame with
``d ≥ δ`` becomes the next landmark.  The loop runs once per landmark; the
distances from a landmark to the frames after it are computed a window at a
time (the window doubles until a frame at least δ away is found).
"""
from __future__ import annotations

import numpy as np

from .features import distance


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
    frames = np.array(frames, dtype=np.int64)
    spans = np.diff(np.append(frames, n)).astype(np.int64)
    return frames, spans
