"""The query's second stage: each shortlisted passage scored again on every
one of the motion's stored frame samples (a shard's ``/frames``, format 3;
the first stage reads every other one), as the exact reference scores it
(``smofinder.query.reference``): open-end DTW from every start near the
first stage's, then the clip's sampling phase tried against the best start,
so that a passage starts and ends on the frame the best alignment says.

Why: the first stage's passages start at a sample, every 16 frames at 120 Hz,
with the clip sampled from its first frame; the clip's own passage must come
back on its own frames at distance ≈ 0.  The samples are every
:data:`~smofinder.core.constants.SAMPLE_STEP` frames at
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
from smofinder.query.scoring import ClipSamples, lengths
from smofinder.query.select import Passages, Source, greedy
from smofinder.query.settings import QuerySettings

PAD = 0.5  # starts tried: within this many clip lengths (and at least MIN_PAD samples) of the first stage's, every other one
# (with the first stage on the frame samples, 2.0 gave recall@10 0.966 on bench/query_path.py's clips and 0.964 on
# 50 others, 0.5 gave 0.966 and 0.960 in 0.7 ms less: docs/method.md)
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
    :data:`PAD` clip lengths) at the clip's sampling phase that fits it, each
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
    min_len, max_len = lengths(len(q), settings)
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
    :func:`refine`).  Two compiled calls per sampling of the clip: first the
    best start of each of the first :attr:`~QuerySettings.shortlist`
    candidates (the first stage's start first, then every other one, each
    abandoned against the cheapest so far), whose ``k`` + 5-th best is then
    the limit that every other start is abandoned against.  The candidates of
    one sampling share a distance table, their motions' samples side by side;
    those of one motion share their starts."""
    plans = [p for p in (_plan(c, shard, clip, clip_fps, settings) for c in candidates) if p is not None]
    lead = {id(p) for p in plans[:settings.shortlist]}  # the first stage's best: the first pass's
    merged: dict[tuple[float, int], dict[int, list[_Plan]]] = {}
    for p in plans:
        merged.setdefault((p.h, p.phase), {}).setdefault(p.of.motion, []).append(p)
    groups = [_Group(shard.samples, [_merge(ps) for ps in by_motion.values()],
                     [any(id(p) in lead for p in ps) for ps in by_motion.values()])
              for by_motion in merged.values()]
    if not groups:
        return []
    for g in groups:  # pass 1
        g.score(g.first, np.inf, chain=True, penalty=settings.warp_penalty)
    own = _own(source, candidates[0].shard)
    passages = lambda: Passages(*(np.concatenate(x) for x in zip(*(g.passages() for g in groups))))  # noqa: E731
    chosen = greedy([passages()], settings.shortlist, per_motion=settings.per_motion, source=own)
    limit = chosen[-1][2] if len(chosen) == settings.shortlist else np.inf
    for g in groups:  # pass 2: every other start of every plan, against the limit (_best_phases tries their neighbours)
        g.score(g.others[~np.isfinite(g.cost[g.others]) & ~g.near_best(g.others)], limit, chain=False,
                penalty=settings.warp_penalty)
    found = passages()
    where = [(g, i) for g in groups for i in np.flatnonzero(np.isfinite(g.cost))]  # in the order of passages()
    out = []
    for _, r, cost in greedy([found], settings.shortlist, per_motion=settings.per_motion, source=own):
        g, i = where[r]
        p = g.plans[g.owner[i]]
        out.append(Alignment(p, cost, int(g.js[i]), int(g.js[i] + g.end[i]), p.phase, p.last_clip))
    return out


def _merge(plans: list[_Plan]) -> _Plan:
    """The plans of one motion and clip sampling as one: the first's, with the starts of all."""
    if len(plans) == 1:
        return plans[0]
    return replace(plans[0], starts=np.unique(np.concatenate([p.starts for p in plans])))


class _Group:
    """The plans of one clip sampling in :func:`_best_starts`: their table (the motions'
    samples ``lo … hi − 1`` side by side) and, per start of each (``js``, ``owner``:
    its plan), the table column it starts at, the column it must stop before, and
    its ``cost`` and ``end`` once scored (``inf``, −1 before); ``first``: the starts of the
    first pass (of the ``lead`` plans, the first stage's start, then every other one), ``others``:
    those of the second (of every plan, every other start)."""

    def __init__(self, samples, plans: list[_Plan], lead: list[bool]):
        self.plans, p0 = plans, plans[0]
        base = np.concatenate(([0], np.cumsum([p.hi - p.lo for p in plans])))  # each plan's first column
        rows = np.concatenate([np.arange(p.first + p.lo, p.first + p.hi) for p in plans])
        self.table = DistanceTable(samples.distances(p0.q, rows))
        self.js = np.concatenate([p.starts for p in plans])
        counts = np.array([len(p.starts) for p in plans])
        self.owner = np.repeat(np.arange(len(plans)), counts)
        lo = np.array([p.lo for p in plans])
        self.column = self.js - lo[self.owner] + base[:-1][self.owner]
        self.stops = base[1:][self.owner]
        offset = np.cumsum(counts) - counts
        # each plan's start nearest the first stage's (the first of equal ones), and those of its parity
        index = np.arange(len(self.js))
        seed = np.lexsort((index, np.abs(self.js - np.array([p.guess for p in plans])[self.owner]), self.owner))[offset]
        self.others = np.flatnonzero((self.js - self.js[seed][self.owner]) % 2 == 0)
        mine = self.others[np.asarray(lead, bool)[self.owner[self.others]]]  # the lead plans': seed first in each
        self.first = mine[np.lexsort((mine, mine != seed[self.owner[mine]], self.owner[mine]))]
        self.cost, self.end = np.full(len(self.js), np.inf), np.full(len(self.js), -1)
        # what turns a plan's samples into frames (Alignment.candidate, vectorized)
        self._frames = {f: np.array([getattr(p, f) for p in plans]) for f in ("stride", "rate", "phase", "last_clip",
                                                                              "n_frames", "n_clip")}
        self._motion = np.array([p.of.motion for p in plans], np.int64)

    def score(self, which: np.ndarray, limit: float, chain: bool, penalty: float) -> None:
        """Score the starts ``which`` (one compiled call), each against ``limit`` (``chain``:
        and the cheapest before it of its plan's)."""
        if not len(which) or not limit > 0:
            return
        p0 = self.plans[0]
        run = self.owner[which] if chain else np.full(len(which), -1)
        self.cost[which], self.end[which] = self.table.each_start(
            self.column[which], self.stops[which], p0.max_len, p0.min_len, np.full(len(which), limit), run, penalty)

    def near_best(self, which: np.ndarray) -> np.ndarray:
        """Whether each start ``which`` is within a quarter of its plan's best passage so far
        (the first pass's) of that passage's start: its passage would overlap that cheaper one by
        more than half, and not be a result of its own (but for passages of a quarter of the other's length)."""
        done = np.flatnonzero(np.isfinite(self.cost))
        if not len(done):
            return np.zeros(len(which), bool)
        best = done[np.lexsort((self.cost[done], self.owner[done]))]
        best = best[np.concatenate(([True], np.diff(self.owner[best]) != 0))]  # each plan's cheapest
        j_best = np.full(len(self.plans), -(10 ** 9))
        reach = np.zeros(len(self.plans))
        j_best[self.owner[best]], reach[self.owner[best]] = self.js[best], (self.end[best] + 1) / 4
        o = self.owner[which]
        return np.abs(self.js[which] - j_best[o]) <= reach[o]

    def passages(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The scored starts' passages in frames, as the fields of :class:`Passages` (:meth:`Alignment.candidate`)."""
        i = np.flatnonzero(np.isfinite(self.cost))
        o, f = self.owner[i], self._frames
        start = np.maximum(0, np.rint(self.js[i] * f["stride"][o] - f["phase"][o] * f["rate"][o]).astype(np.int64))
        stop = np.rint((self.js[i] + self.end[i]) * f["stride"][o]
                       + (f["n_clip"][o] - 1 - f["last_clip"][o]) * f["rate"][o]).astype(np.int64) + 1
        return self._motion[o], start, np.maximum(start + 1, np.minimum(stop, f["n_frames"][o])), self.cost[i]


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
    min_len, max_len = lengths(len(q), settings)
    widths = [min(max_len, a.plan.count - j) for a, j in zip(al, js)]
    base = np.concatenate(([0], np.cumsum(widths)))
    rows = np.concatenate([np.arange(a.plan.first + j, a.plan.first + j + w) for a, j, w in zip(al, js, widths)])
    table = DistanceTable(al[0].plan.samples.distances(q, rows))
    out = []
    for a, j, w, col in zip(al, js, widths, base[:-1].tolist()):
        if w >= min_len:
            cost, i, end = table.best_start(np.array([col]), w, min_len, a.cost, col + w, settings.warp_penalty)
            if i == 0:
                a = replace(a, cost=cost, j=j, e=j + end, phase=p, last_clip=last_clip)
        out.append(a)
    return out
