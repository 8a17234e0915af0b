"""The query's second stage: each shortlisted passage scored again on the
motion's stored frame samples (a shard's ``/frames``, format 3) instead of
its landmarks, as the exact reference scores it (``smofinder.query.reference``):
open-end DTW from every start near the first stage's, then the clip's
sampling phase tried against the best start, so that a passage starts and
ends on the frame the best alignment says, not on a landmark.

Why: landmarks stand for up to δ of difference, so the first stage's costs
carry that much error and its boundaries fall where landmarks are (the clip's
own passage came back at distance ≈ 0.02, with its ends up to 64 frames off).
The samples are every :data:`~smofinder.core.constants.SAMPLE_STEP` frames at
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
    ``pool_map(fn, items)`` runs the shards' candidates."""
    clip = ClipSamples(clip_scaled)
    mine = [[i for i, c in enumerate(candidates) if c.shard == s] for s in sorted({c.shard for c in candidates})]

    def one_shard(rows: list[int]) -> list[Alignment | None]:
        shard = shards[candidates[rows[0]].shard]
        if shard.samples is None:
            return [None] * len(rows)
        return _best_phases(_best_starts(shard, [candidates[i] for i in rows], clip, clip_fps, settings), clip, settings)

    found: list[Alignment | None] = [None] * len(candidates)
    for rows, aligned in zip(mine, pool_map(one_shard, mine)):
        for i, a in zip(rows, aligned):
            found[i] = a
    return [c if a is None else a.candidate() for c, a in zip(candidates, found)]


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


@dataclass
class _Plan:
    """One candidate's motion samples and where :func:`_best_starts` looks in
    them: the clip's samples ``q`` at ``phase``, passages of ``min_len`` …
    ``max_len`` samples from the motion's samples ``lo … hi − 1``
    (``starts``: those a passage may start at), and what turns samples into
    frames (``first``/``count``: the motion's samples in ``samples``;
    ``stride``: its frames a sample; ``h``: the clip's frames a sample;
    ``rate``: its frames a clip frame)."""

    of: Candidate
    phase: int
    q: np.ndarray
    last_clip: int
    min_len: int
    max_len: int
    guess: int
    starts: np.ndarray
    samples: object
    first: int
    count: int
    stride: int
    h: float
    rate: float
    n_frames: int
    n_clip: int

    @property
    def lo(self) -> int:
        return int(self.starts[0])

    @property
    def hi(self) -> int:
        return min(self.count, int(self.starts[-1]) + self.max_len)


@dataclass
class Alignment:
    """A candidate's best alignment so far on its motion's samples (``plan``):
    cost, first and last sample ``j``/``e`` (of the motion's), the clip's
    sampling ``phase`` and its last frame sampled."""

    plan: _Plan
    cost: float
    j: int
    e: int
    phase: int
    last_clip: int

    def candidate(self) -> Candidate:
        p = self.plan
        start = max(0, int(round(self.j * p.stride - self.phase * p.rate)))
        stop = int(round(self.e * p.stride + (p.n_clip - 1 - self.last_clip) * p.rate)) + 1
        return Candidate(p.of.shard, p.of.motion, start, max(start + 1, min(stop, p.n_frames)), self.cost)


def _plan(c: Candidate, shard: Shard, clip: ClipSamples, clip_fps: float, settings: QuerySettings) -> _Plan | None:
    """The sampling phase that fits the first stage's start and the starts near it (``None``: none fits)."""
    samples = shard.samples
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
    return _Plan(c, phase, q, last_clip, min_len, max_len, guess, starts, samples, first, count, stride, h, rate,
                 n_frames, len(clip.frames))


def _best_starts(shard: Shard, candidates: list[Candidate], clip: ClipSamples, clip_fps: float,
                 settings: QuerySettings) -> list[Alignment | None]:
    """For each candidate of one shard, open-end DTW of the clip, sampled at
    the phase that fits the first stage's start, from every sample near that
    start, the nearest first (its cost abandons the others early).  The
    candidates of one sampling share a distance table: their motions'
    samples side by side."""
    plans = [_plan(c, shard, clip, clip_fps, settings) for c in candidates]
    found: list[Alignment | None] = [None] * len(candidates)
    groups: dict[tuple[float, int], list[int]] = {}
    for i, p in enumerate(plans):
        if p is not None:
            groups.setdefault((p.h, p.phase), []).append(i)
    values = shard.samples.values
    for members in groups.values():
        group = [plans[i] for i in members]
        widths = [p.hi - p.lo for p in group]
        base = np.concatenate(([0], np.cumsum(widths)))  # each candidate's first column in the table
        table = DistanceTable.between(group[0].q, values, np.concatenate(
            [np.arange(p.first + p.lo, p.first + p.hi) for p in group]))
        for i, p, col in zip(members, group, base[:-1].tolist()):
            found[i] = _starts_of(p, table, col, settings.warp_penalty)
    return found


def _starts_of(p: _Plan, table: DistanceTable, col: int, penalty: float) -> Alignment | None:
    """:func:`_best_starts` for one candidate whose sample ``lo`` is column ``col`` of ``table``
    (``penalty``: DTW's per horizontal or vertical step)."""
    stop = col + p.hi - p.lo

    def from_starts(js: np.ndarray, limit: float) -> tuple[float, int, int] | None:
        """The cheapest passage from starts ``js`` below ``limit``: (cost, start, last sample)."""
        cost, i, end = table.best_start(js - p.lo + col, p.max_len, p.min_len, limit, stop, penalty)
        return None if i < 0 else (cost, int(js[i]), int(js[i]) + end)

    # the first stage's start first (its cost abandons the others early), then every other
    # start within pad, then the neighbours of the best of those
    starts = p.starts
    seed = int(starts[np.argmin(np.abs(starts - p.guess))])
    best = from_starts(np.array([seed]), math.inf) or (math.inf, seed, seed - 1)
    best = from_starts(starts[((starts - seed) % 2 == 0) & (starts != seed)], best[0]) or best
    near = np.array([j for j in (best[1] - 1, best[1] + 1) if p.lo <= j <= int(starts[-1])], dtype=np.int64)
    best = from_starts(near, best[0]) or best
    if not np.isfinite(best[0]):
        return None
    return Alignment(p, *best, p.phase, p.last_clip)


def _best_phases(found: list[Alignment | None], clip: ClipSamples, settings: QuerySettings) -> list[Alignment | None]:
    """Of each alignment of one shard, the clip's sampling phase (and start,
    one sample either way) whose first :data:`HEAD` samples fit the motion's
    best, scored by open-end DTW from there: the alignment moved there if
    that costs less."""
    out = list(found)
    groups: dict[float, list[int]] = {}
    for i, a in enumerate(found):
        if a is not None and a.plan.h > 1:
            groups.setdefault(a.plan.h, []).append(i)
    for h, members in groups.items():
        phases = range(min(math.ceil(h - 1e-9), len(clip.frames)))
        head = min(HEAD, *(len(clip(h, p)[0]) for p in phases))
        heads = np.stack([clip(h, p)[0][:head] for p in phases])  # (phases, head, D)
        al = [found[i] for i in members]
        js = np.array([a.j for a in al])[:, None] + np.array([-1, 0, 1])  # (C, 3): the starts tried
        count = np.array([a.plan.count for a in al])[:, None]
        ok = (js >= 0) & (js + head <= count)
        rows = np.array([a.plan.first for a in al])[:, None, None] + np.where(ok, js, 0)[:, :, None] + np.arange(head)
        values = al[0].plan.samples.values
        windows = values[np.minimum(rows, len(values) - 1)]  # (C, 3, head, D); those not ok are not used
        # fit[p, c, s]: the sum of the head's frame distances
        fit = np.sqrt(((heads[:, None, None] - windows[None]) ** 2).sum(axis=-1)).sum(axis=-1)
        fit = np.where(ok[None], fit, np.inf)
        moves: dict[int, list[tuple[int, int]]] = {}  # phase -> (alignment, start) to try
        for c, (i, a) in enumerate(zip(members, al)):
            if not ok[c].any():
                continue
            best_p, best_s = np.unravel_index(int(np.argmin(fit[:, c])), (len(phases), 3))  # the first in (phase, start) order
            p, j = phases[best_p], int(js[c, best_s])
            if (p, j) != (a.phase, a.j):
                moves.setdefault(p, []).append((i, j))
        for p, tries in moves.items():
            for i, a in zip((i for i, _ in tries), _moved([found[i] for i, _ in tries], clip, p, [j for _, j in tries], settings)):
                out[i] = a
    return out


def _moved(al: list[Alignment], clip: ClipSamples, p: int, js: list[int], settings: QuerySettings) -> list[Alignment]:
    """Each alignment ``al[c]`` (of one shard and clip sampling) with the clip
    sampled at phase ``p`` from the motion's sample ``js[c]``, where that costs less."""
    q, last_clip = clip(al[0].plan.h, p)
    min_len, max_len = _lengths(len(q), settings)
    widths = [min(max_len, a.plan.count - j) for a, j in zip(al, js)]
    base = np.concatenate(([0], np.cumsum(widths)))
    table = DistanceTable.between(q, al[0].plan.samples.values, np.concatenate(
        [np.arange(a.plan.first + j, a.plan.first + j + w) for a, j, w in zip(al, js, widths)]))
    out = []
    for a, j, w, col in zip(al, js, widths, base[:-1].tolist()):
        if w >= min_len:
            cost, i, end = table.best_start(np.array([col]), w, min_len, a.cost, col + w, settings.warp_penalty)
            if i == 0:
                a = replace(a, cost=cost, j=j, e=j + end, phase=p, last_clip=last_clip)
        out.append(a)
    return out
