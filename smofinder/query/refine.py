"""The query's second stage: each shortlisted passage scored again on the
motion's stored frame samples (a shard's ``/frames``, format 3) instead of
its landmarks, as the exact reference scores it (``smofinder.query.reference``):
open-end DTW from every start near the first stage's, then the clip's
sampling phase tried against the best start, so that a passage starts and
ends on the frame the best alignment says, not on a landmark.

Why: landmarks stand for up to δ of difference, so the first stage's costs
carry that much error and its boundaries fall where landmarks are (the clip's
own passage came back at distance ≈ 0.02, with its ends up to 64 frames off).
The samples are every :data:`~smofinder.constants.SAMPLE_STEP` frames at
120 Hz, quantized to 16 bits per column: a passage equal to the clip, at the
clip's phase, costs below 1e-4.

The samples are the motion's frames ``0, s, 2s …`` (``s`` the motion's
stride); the clip is sampled at the same spacing in time, ``h = s · clip_fps
/ fps`` of its frames, starting at its frame ``φ``.  A passage whose first
sample is ``j`` then starts at motion frame ``j·s − φ·fps/clip_fps``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from smofinder.index.shard import Shard
from smofinder.query.dtw import DistanceTable
from smofinder.query.settings import QuerySettings

PAD = 0.5  # starts tried: within this fraction of the clip (and at least MIN_PAD samples) of the first stage's, every other one
MIN_PAD = 4
HEAD = 8  # clip samples that choose the sampling phase


@dataclass
class Candidate:
    """A shortlisted passage: ``shard`` (position), ``motion`` (row), frames
    ``start`` … ``stop`` (0-based, stop exclusive) and ``cost``; refining
    replaces the last three."""

    shard: int
    motion: int
    start: int
    stop: int
    cost: float


def refine(shards: list[Shard], candidates: list[Candidate], clip_scaled: np.ndarray, clip_fps: float,
           settings: QuerySettings, pool_map) -> list[Candidate]:
    """Every candidate of a shard with samples scored on them (the others as
    they are): the same list, in the same order, with new boundaries and
    costs: the best start at the clip's sampling phase that fits the first
    stage's start, then the best of the other phases near it (which moves a
    passage by a few frames and matters most where the distance is near 0).  ``clip_scaled``
    ``(n, D)`` is every frame of the clip, scaled by ``sqrt(weights)``;
    ``pool_map(fn, items)`` runs the candidates."""
    clip = ClipSamples(clip_scaled)
    found = pool_map(lambda c: _best_start(c, shards[c.shard], clip, clip_fps, settings), candidates)
    chosen = [i for i, a in enumerate(found) if a is not None]
    for i, a in zip(chosen, pool_map(lambda i: _best_phase(found[i], clip, settings), chosen)):
        found[i] = a
    return [c if a is None else a.candidate() for c, a in zip(candidates, found)]


@dataclass
class Alignment:
    """A candidate's best alignment so far on its motion's samples: cost, first
    and last sample ``j``/``e`` (of the motion's), the clip's sampling ``phase``,
    and what turns them into frames."""

    of: Candidate
    cost: float
    j: int
    e: int
    phase: int
    samples: object
    first: int
    count: int
    stride: int
    h: float
    rate: float
    n_frames: int
    n_clip: int
    last_clip: int

    def candidate(self) -> Candidate:
        start = max(0, int(round(self.j * self.stride - self.phase * self.rate)))
        stop = int(round(self.e * self.stride + (self.n_clip - 1 - self.last_clip) * self.rate)) + 1
        return Candidate(self.of.shard, self.of.motion, start, max(start + 1, min(stop, self.n_frames)), self.cost)


class ClipSamples:
    """The clip's frames ``(n, D)`` sampled every ``h`` frames from frame
    ``phase``, each sampling made once per query (candidates share them)."""

    def __init__(self, frames: np.ndarray):
        self.frames = frames
        self._made: dict[tuple[float, int], tuple[np.ndarray, int]] = {}

    def __call__(self, h: float, phase: int) -> tuple[np.ndarray, int]:
        """``(samples, last frame sampled)``."""
        key = (h, phase)
        if key not in self._made:
            n = len(self.frames)
            rows = np.minimum(np.rint(np.arange(phase, n - 0.5, h)).astype(np.int64), n - 1)
            self._made[key] = (np.ascontiguousarray(self.frames[rows]), int(rows[-1]))
        return self._made[key]


def _lengths(m: int, settings: QuerySettings) -> tuple[int, int]:
    """Shortest and longest passage, in samples, for ``m`` clip samples."""
    min_len = max(1, math.ceil(m / settings.max_stretch))
    return min_len, max(min_len, math.floor(m * settings.max_stretch))


def _best_start(c: Candidate, shard: Shard, clip: ClipSamples, clip_fps: float,
                settings: QuerySettings) -> Alignment | None:
    """Open-end DTW of the clip, sampled at the phase that fits the first
    stage's start, from every sample near that start, the nearest first (its
    cost abandons the others early)."""
    samples = shard.samples
    if samples is None:
        return None
    fps, n_frames = float(shard.motions["fps"][c.motion]), int(shard.motions["n_frames"][c.motion])
    stride = int(samples.stride[c.motion])
    first, count = int(samples.start[c.motion]), int(samples.count[c.motion])
    h = stride * clip_fps / fps  # clip frames per sample
    rate = fps / clip_fps  # motion frames per clip frame
    # the sampling phase that puts the clip's first sample on a motion sample if the
    # first stage's start is right (exactly so for the clip's own frames)
    guess = math.ceil(c.start / stride)
    phase = int(round((guess * stride - c.start) / rate)) % max(1, min(math.ceil(h - 1e-9), len(clip.frames)))
    q, last_clip = clip(h, phase)
    min_len, max_len = _lengths(len(q), settings)
    pad = MIN_PAD + math.ceil(PAD * len(q))
    starts = np.arange(max(0, guess - pad), min(count - min_len, guess + pad) + 1)
    if not len(starts):
        return None
    lo, hi = int(starts[0]), min(count, int(starts[-1]) + max_len)
    table = DistanceTable.between(q, samples.values, np.arange(first + lo, first + hi))

    def from_starts(js: np.ndarray, limit: float) -> tuple[np.ndarray, np.ndarray]:
        width = np.minimum(max_len, hi - js)
        offsets = np.concatenate(([0], np.cumsum(width)))
        cols = np.arange(offsets[-1]) - np.repeat(offsets[:-1] - (js - lo), width)
        return table.open_end(cols, offsets, min_len, limit)

    # the first stage's start first (its cost abandons the others early), then every other
    # start within pad, then the neighbours of the best of those
    seed = int(starts[np.argmin(np.abs(starts - guess))])
    cost, end = from_starts(np.array([seed]), math.inf)
    best = (float(cost[0]), seed, seed + int(end[0]))
    for js in (starts[((starts - seed) % 2 == 0) & (starts != seed)], None):
        if js is None:
            js = np.array([j for j in (best[1] - 1, best[1] + 1) if lo <= j <= int(starts[-1])], dtype=np.int64)
        if not len(js):
            continue
        cost, end = from_starts(js, best[0])
        b = int(np.argmin(cost))
        if cost[b] < best[0]:
            best = (float(cost[b]), int(js[b]), int(js[b] + end[b]))
    if not np.isfinite(best[0]):
        return None
    return Alignment(c, *best, phase, samples, first, count, stride, h, rate, n_frames, len(clip.frames), last_clip)


def _best_phase(a: Alignment, clip: ClipSamples, settings: QuerySettings) -> Alignment:
    """The clip's sampling phase (and start, one sample either way) whose first
    :data:`HEAD` samples fit the motion's best, scored by open-end DTW from
    there: ``a`` moved there if that costs less."""
    if a.h <= 1:
        return a
    phases = range(min(math.ceil(a.h - 1e-9), a.n_clip))
    head = min(HEAD, *(len(clip(a.h, p)[0]) for p in phases))
    values = a.samples.values
    js = [j for j in (a.j - 1, a.j, a.j + 1) if 0 <= j and j + head <= a.count]
    if not js:
        return a
    heads = np.stack([clip(a.h, p)[0][:head] for p in phases])  # (phases, head, D)
    windows = np.stack([values[a.first + j:a.first + j + head] for j in js])  # (starts, head, D)
    # fit[p, j]: the sum of the head's frame distances; the first minimum in (phase, start) order
    fit = np.sqrt(((heads[:, None] - windows[None]) ** 2).sum(axis=-1)).sum(axis=-1)
    best_p, best_j = np.unravel_index(int(np.argmin(fit)), fit.shape)
    p, j = phases[best_p], js[best_j]
    if (p, j) == (a.phase, a.j):
        return a
    q, last_clip = clip(a.h, p)
    min_len, max_len = _lengths(len(q), settings)
    width = min(max_len, a.count - j)
    if width < min_len:
        return a
    table = DistanceTable.between(q, values, np.arange(a.first + j, a.first + j + width))
    cost, end = table.open_end(np.arange(width), np.array([0, width]), min_len, a.cost)
    if not cost[0] < a.cost:
        return a
    return replace(a, cost=float(cost[0]), j=j, e=j + int(end[0]), phase=p, last_clip=last_clip)
