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
from smofinder.query.select import Passages, Source, greedy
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
           settings: QuerySettings, pool_map, source: Source | None = None) -> list[Candidate]:
    """The candidates of shards with samples scored again on them (the others
    as they are): around each, every start near the first stage's (within
    :data:`PAD` of the clip) at the clip's sampling phase that fits it, each
    start's best end (open-end DTW), and of all those passages of a shard
    the best ``k`` + 5 by the rules of :func:`~smofinder.query.select.greedy`
    (``settings.per_motion``, the clip's own frames ``source``), each then
    moved to the best of the other phases near it where that costs less
    (which moves a passage by a few frames and matters most where the
    distance is near 0).  A window can hold several results: the first stage
    keeps one passage of each place, the reference as many as do not overlap.
    ``clip_scaled`` ``(n, D)`` is every frame of the clip, scaled by
    ``sqrt(weights)``; ``pool_map(fn, items)`` runs the shards' candidates."""
    clip = ClipSamples(clip_scaled)
    mine: dict[int, list[Candidate]] = {}
    for c in candidates:
        mine.setdefault(c.shard, []).append(c)

    def one_shard(cs: list[Candidate]) -> list[Candidate]:
        shard = shards[cs[0].shard]
        if shard.samples is None:
            return cs
        found = _best_starts(shard, cs, clip, clip_fps, settings, source)
        return [a.candidate() for a in _best_phases(found, clip, settings)]

    return [c for out in pool_map(one_shard, list(mine.values())) for c in out]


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
                 settings: QuerySettings, source: Source | None) -> list[Alignment]:
    """Of one shard's candidates (all of one shard), open-end DTW of the clip,
    sampled at the phase that fits each candidate's start, from every sample
    near that start, and the best ``k`` + 5 of those passages (see
    :func:`refine`).  Two compiled calls per sampling of the clip: first each
    candidate's best start (the first stage's start first, then every other
    one, each abandoned against the cheapest so far), whose ``k``-th best is
    then the limit that every other start is abandoned against.  The
    candidates of one sampling share a distance table: their motions' samples
    side by side."""
    plans = [p for p in (_plan(c, shard, clip, clip_fps, settings) for c in candidates) if p is not None]
    groups: dict[tuple[float, int], list[_Plan]] = {}
    for p in plans:
        groups.setdefault((p.h, p.phase), []).append(p)
    samples, tables = shard.samples, []
    for group in groups.values():
        base = np.concatenate(([0], np.cumsum([p.hi - p.lo for p in group])))  # each candidate's first column
        rows = np.concatenate([np.arange(p.first + p.lo, p.first + p.hi) for p in group])
        table = DistanceTable.between(group[0].q, samples.take(rows), np.arange(len(rows)))
        # every start of every candidate; the first pass: the first stage's start, then every other one
        js = [p.starts for p in group]
        seeds = [int(np.argmin(np.abs(j - p.guess))) for j, p in zip(js, group)]
        first = [np.concatenate(([sd], np.flatnonzero(((j - j[sd]) % 2 == 0) & (j != j[sd])))) for j, sd in zip(js, seeds)]
        owner = np.concatenate([np.full(len(j), c) for c, j in enumerate(js)])
        column = np.concatenate([j - p.lo + base[c] for c, (j, p) in enumerate(zip(js, group))])
        stops = np.concatenate([np.full(len(j), base[c + 1]) for c, j in enumerate(js)])
        offset = np.concatenate(([0], np.cumsum([len(j) for j in js])))
        tables.append((group, table, owner, column, stops, offset, first))
    lead = {id(p) for p in plans[:settings.shortlist]}  # the first stage's best: the first pass's
    cost_of, end_of = {}, {}
    for group, table, owner, column, stops, offset, first in tables:  # pass 1
        order = np.concatenate([f + offset[c] for c, f in enumerate(first) if id(group[c]) in lead] + [offset[:0]])
        cost_of[id(table)], end_of[id(table)] = np.full(len(owner), np.inf), np.full(len(owner), -1)
        if len(order):
            cost, end = table.each_start(column[order], stops[order], group[0].max_len, group[0].min_len,
                                         np.full(len(order), np.inf), owner[order], settings.warp_penalty)
            cost_of[id(table)][order], end_of[id(table)][order] = cost, end
    limit = _kth(candidates[0].shard, tables, cost_of, end_of, settings, source)
    for group, table, owner, column, stops, offset, first in tables:  # pass 2: the other starts, against the limit
        rest = np.flatnonzero(~np.isfinite(cost_of[id(table)]))
        if len(rest) and limit > 0:
            cost, end = table.each_start(column[rest], stops[rest], group[0].max_len, group[0].min_len,
                                         np.full(len(rest), limit), np.full(len(rest), -1), settings.warp_penalty)
            cost_of[id(table)][rest], end_of[id(table)][rest] = cost, end
    found = _passages(tables, cost_of, end_of)
    chosen = greedy([found[0]], settings.shortlist, per_motion=settings.per_motion,
                    source=_own(source, candidates[0].shard))
    return [Alignment(p, cost, j, j + e, p.phase, p.last_clip)
            for p, j, e, cost in (found[1][r] for _, r, cost in chosen)]


def _passages(tables, cost_of, end_of) -> tuple[Passages, list[tuple]]:
    """The finite passages of :func:`_best_starts`' tables, as :class:`Passages` (frames) and
    as ``(plan, first sample, end, cost)`` each."""
    rows = []
    for group, table, owner, column, stops, offset, first in tables:
        cost, end = cost_of[id(table)], end_of[id(table)]
        for i in np.flatnonzero(np.isfinite(cost)):
            p = group[owner[i]]
            rows.append((p, int(p.starts[i - offset[owner[i]]]), int(end[i]), float(cost[i])))
    frames = [Alignment(p, cost, j, j + e, p.phase, p.last_clip).candidate() for p, j, e, cost in rows]
    return Passages(*(np.array([getattr(c, f) for c in frames], dtype=np.float64 if f == "cost" else np.int64)
                      for f in ("motion", "start", "stop", "cost"))), rows


def _kth(shard: int, tables, cost_of, end_of, settings: QuerySettings, source: Source | None) -> float:
    """The ``k`` + 5-th best cost of the first pass's passages by the rules of
    :func:`greedy` (``inf`` if fewer): no start that cannot beat it is among the best."""
    found, _ = _passages(tables, cost_of, end_of)
    chosen = greedy([found], settings.shortlist, per_motion=settings.per_motion, source=_own(source, shard))
    return chosen[-1][2] if len(chosen) == settings.shortlist else np.inf


def _own(source: Source | None, shard: int) -> Source | None:
    """The clip's own frames as :func:`greedy` looks for them in a list of shard ``shard``'s passages alone."""
    return source._replace(shard=0) if source is not None and source.shard == shard else None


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
        samples = al[0].plan.samples
        windows = samples.take(np.minimum(rows, len(samples.codes) - 1))  # (C, 3, head, D); those not ok are not used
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
    rows = np.concatenate([np.arange(a.plan.first + j, a.plan.first + j + w) for a, j, w in zip(al, js, widths)])
    table = DistanceTable.between(q, al[0].plan.samples.take(rows), np.arange(len(rows)))
    out = []
    for a, j, w, col in zip(al, js, widths, base[:-1].tolist()):
        if w >= min_len:
            cost, i, end = table.best_start(np.array([col]), w, min_len, a.cost, col + w, settings.warp_penalty)
            if i == 0:
                a = replace(a, cost=cost, j=j, e=j + end, phase=p, last_clip=last_clip)
        out.append(a)
    return out
