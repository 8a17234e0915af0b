"""Scoring the anchors of the query path (steps 3 and 4 of
:mod:`smofinder.query.coordinator`): the anchors of each shard, and open-end
DTW of the clip against every anchor's passage, nearest anchors first, in
batches of doubling size: on the motions' stored frame samples
(:class:`SampleScorer`), or on the landmark rows standing for a passage's
frames in a shard without samples (:class:`Scorer`).
"""
from __future__ import annotations

import math
from concurrent.futures import Executor
from dataclasses import dataclass

import numpy as np

from smofinder.core.compiled import njit
from smofinder.core.constants import REFERENCE_FPS
from smofinder.index.shard import Shard
from smofinder.query.dtw import DistanceTable, dtw_batch, dtw_fast, open_end_passage, row_floors
from smofinder.query.select import Source, greedy
from smofinder.query.settings import QuerySettings

FIRST_BATCH, LAST_BATCH = 16, 512  # anchors scored per batch: doubling from the first to the last


@dataclass
class Anchors:
    """The anchors of one shard (see 3.), one entry each: ``motion`` row,
    ``frame`` (a start anchor's first frame, an end anchor's stop frame;
    0-based), ``forward`` (a start anchor), ``dist`` (to ``q_1`` or ``q_m``),
    ``step`` (the motion's frames per sample); and, once scored, the passage
    found: ``start``/``stop`` frames (stop exclusive) and ``cost`` (``inf``
    while unscored or when abandoned)."""

    motion: np.ndarray
    frame: np.ndarray
    forward: np.ndarray
    dist: np.ndarray
    step: np.ndarray

    def __post_init__(self):
        self.start = np.zeros(len(self.motion), np.int64)
        self.stop = np.zeros(len(self.motion), np.int64)
        self.cost = np.full(len(self.motion), np.inf)

    def take(self, keep: np.ndarray) -> "Anchors":
        return Anchors(self.motion[keep], self.frame[keep], self.forward[keep], self.dist[keep], self.step[keep])

    def reach(self, sh: Shard, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The passages of up to ``frames`` frames away from each anchor, as ``(start, stop)``."""
        n_frames = sh.motions["n_frames"][self.motion]
        start = np.where(self.forward, self.frame, np.maximum(0, self.frame - frames))
        stop = np.where(self.forward, np.minimum(n_frames, self.frame + frames), self.frame)
        return start, stop


def find_anchors(sh: Shard, found, cut: tuple[int, int], single: bool, settings: QuerySettings,
                 clip_fps: float, n_clip: int | None = None) -> Anchors:
    """The start and end anchors of one shard (see 3.); a landmark whose span
    is longer than the clip's first (last) landmark's anchors a passage every
    :data:`SPREAD` of the clip's length along it too (``n_clip``: the clip's
    frames; ``None``: only the one passage of 3.)."""
    (s_rows, s_dist), (e_rows, e_dist) = found
    rate = sh.motions["fps"] / clip_fps  # frames of each motion per frame of the clip
    s_mot, e_mot = sh.motion[s_rows], sh.motion[e_rows]
    s_first = sh.frame[s_rows]
    first = s_first if single else _start(sh, s_rows, in_frames(cut[0], rate[s_mot]))
    last = _stop(sh, e_rows, in_frames(cut[1], rate[e_mot]))
    if n_clip is not None:  # the other places of the clip in a long landmark, every SPREAD of its length
        s_gap, e_gap = (np.maximum(1, np.rint(in_frames(n_clip, rate[m]) * SPREAD)).astype(np.int64)
                        for m in (s_mot, e_mot))
        if single:  # from the landmark's frame on, as long as the clip fits in its span
            s_take, s_more = _spread(first, s_first + sh.span[s_rows] - in_frames(n_clip, rate[s_mot]), s_gap, 1)
        else:  # back from the start of 3. to the landmark's frame
            s_take, s_more = _spread(first, s_first, s_gap, -1)
        e_take, e_more = _spread(last, sh.frame[e_rows] + sh.span[e_rows], e_gap, 1)  # on to the landmark's end
        s_mot, s_dist, first = (np.concatenate((x, x[s_take])) for x in (s_mot, s_dist, first))
        first[len(s_rows):] = s_more
        e_mot, e_dist, last = (np.concatenate((x, x[e_take])) for x in (e_mot, e_dist, last))
        last[len(e_rows):] = e_more
    motion = np.concatenate((s_mot, e_mot))
    return Anchors(motion, np.concatenate((first, last)), np.arange(len(motion)) < len(s_mot),
                   np.concatenate((s_dist, e_dist)), settings.step * sh.motions["fps"][motion] / REFERENCE_FPS)


SPREAD = 0.25  #: the spacing of a long landmark's extra anchors, in clip lengths


def _spread(base: np.ndarray, limit: np.ndarray, gap: np.ndarray, way: int) -> tuple[np.ndarray, np.ndarray]:
    """The frames ``base + way · gap, base + way · 2 gap, …`` up to ``limit`` of each
    anchor (``way`` ±1), ``base`` itself left out (it is an anchor already): ``(anchor, frame)`` of each."""
    count = np.maximum(0, way * (limit - base)) // gap
    which = np.repeat(np.arange(len(base)), count)
    j = np.arange(1, int(count.sum()) + 1) - np.repeat(np.cumsum(count) - count, count)
    return which, base[which] + way * j * gap[which]


def in_frames(clip_frames: int, rate):
    """A number of the clip's frames in frames of motions at ``rate`` times its fps."""
    return np.rint(clip_frames * rate).astype(np.int64)


def _start(sh: Shard, s, first_span):
    """First frame (0-based) of passages starting at landmark row(s) ``s``."""
    return sh.frame[s] + np.maximum(0, sh.span[s] - first_span)


def _stop(sh: Shard, e, last_span):
    """Frame after the last one of passages ending at landmark row(s) ``e``."""
    return sh.frame[e] + np.minimum(sh.span[e], last_span)


def clip_samples(clip_scaled: np.ndarray, step: float) -> np.ndarray:
    """The clip's frames ``(n, D)`` every ``step``-th (``step`` need not be whole)."""
    return clip_scaled[np.arange(0, len(clip_scaled), step).astype(np.int64)]


def landmark_query(clip_scaled: np.ndarray, clip_fps: float, settings: QuerySettings) -> np.ndarray:
    """The clip's frames that passages on landmarks are scored against: every
    ``settings.step`` frames at :data:`REFERENCE_FPS` (:class:`Scorer`, :func:`score_fixed`)."""
    return clip_samples(clip_scaled, settings.step * clip_fps / REFERENCE_FPS)


class ClipSamples:
    """The clip's frames ``(n, D)`` sampled every ``h`` frames from frame
    ``phase``, each sampling made once per query (passages share them)."""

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


def lengths(m: int, settings: QuerySettings) -> tuple[int, int]:
    """Shortest and longest passage, in samples, for ``m`` clip samples (within ``max_stretch``)."""
    min_len = max(1, math.ceil(m / settings.max_stretch))
    return min_len, max(min_len, math.floor(m * settings.max_stretch))


@njit(cache=True, nogil=True, inline="always")
def _walk_one(frame, motion, r, origin, forward, step, count, out):
    """``out[t]``, ``t < count``: the landmark row standing for the passage's
    sample ``t``, walking from its first (or, backwards, last) landmark row ``r``."""
    m = motion[r]
    for t in range(count):
        shift = int(math.floor(t * step))
        if forward:
            f = origin + shift
            while r + 1 < frame.shape[0] and motion[r + 1] == m and frame[r + 1] <= f:
                r += 1
        else:
            f = origin - 1 - shift
            while frame[r] > f:
                r -= 1
        out[t] = r


@njit(cache=True, nogil=True)
def _walk(frame, motion, first_row, origin, forward, step, offsets, rows):
    """Landmark rows of every passage's samples (:func:`_walk_one` of each)."""
    for p in range(offsets.shape[0] - 1):
        _walk_one(frame, motion, first_row[p], origin[p], forward[p], step[p], offsets[p + 1] - offsets[p],
                  rows[offsets[p]:offsets[p + 1]])


def _walk_starts(shard: Shard, motion: np.ndarray, start: np.ndarray, stop: np.ndarray, step: np.ndarray,
                 forward: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Of each passage, the number of samples, the frame a walk counts from and the landmark row it starts at."""
    counts = np.maximum(0, np.ceil((stop - start) / step).astype(np.int64))
    origin = np.where(forward, start, stop)
    first_row = np.searchsorted(shard.order_key, shard.key(motion, np.where(forward, start, stop - 1)), side="right") - 1
    return counts, origin, first_row


def passage_rows(shard: Shard, motion: np.ndarray, start: np.ndarray, stop: np.ndarray,
                 step: float | np.ndarray, backward: bool | np.ndarray = False) -> tuple[np.ndarray, np.ndarray]:
    """Landmark rows standing for frames ``start, ⌊start + step⌋, … < stop`` of
    each passage (``backward``: frames ``stop − 1, ⌈stop − 1 − step⌉, … ≥
    start``, last frame first), all passages at once: ``(rows, offsets)``,
    passage ``c`` being ``rows[offsets[c]:offsets[c + 1]]``; ``step`` and
    ``backward`` may be one per passage, and ``step`` need not be whole."""
    motion, start, stop = (np.asarray(x, dtype=np.int64) for x in (motion, start, stop))
    step = np.ascontiguousarray(np.broadcast_to(np.asarray(step, dtype=np.float64), motion.shape))
    forward = np.ascontiguousarray(~np.broadcast_to(np.asarray(backward, dtype=bool), motion.shape))
    counts, origin, first_row = _walk_starts(shard, motion, start, stop, step, forward)
    offsets = np.concatenate(([0], np.cumsum(counts)))
    rows = np.empty(offsets[-1], np.int64)
    _walk(shard.frame, shard.motion, first_row, origin, forward, step, offsets, rows)
    return rows, offsets


@njit(cache=True, nogil=True)
def _score_walks(dist, block_min, col_floor, column, row0, frame, motion, first_row, origin, forward, step, counts,
                 min_len, limit, penalty, cost, end):
    """Open-end DTW (:func:`~smofinder.query.dtw.open_end_passage`) of every
    passage given by its walk (:func:`_walk_one`), its samples' landmark rows
    ``r`` being table columns ``column[r − row0]``: ``cost``, ``end``
    (``penalty``: the warping steps', :func:`~smofinder.query.dtw.open_end_passage`)."""
    longest = 0
    for p in range(counts.shape[0]):
        longest = max(longest, counts[p])
    cols, prev, cur, floor = np.empty(longest, np.int64), np.empty(longest), np.empty(longest), np.zeros(dist.shape[0] + 1)
    for p in range(counts.shape[0]):
        c = counts[p]
        if c == 0:
            cost[p], end[p] = np.inf, -1
            continue
        _walk_one(frame, motion, first_row[p], origin[p], forward, step[p], c, cols)
        lo, hi = dist.shape[1], 0
        for t in range(c):
            j = column[cols[t] - row0]
            cols[t] = j
            lo, hi = min(lo, j), max(hi, j)
        if limit < np.inf:
            row_floors(block_min, lo, hi, floor)
        cost[p], end[p] = open_end_passage(dist, cols[:c], min_len[p], floor, col_floor, limit, prev, cur, penalty)


def scorer(sh: Shard, anchors: Anchors, clip_scaled: np.ndarray, clip_fps: float, settings: QuerySettings,
           on_samples: bool = True):
    """The first stage's scorer of one shard's anchors: on the motions' stored
    frame samples (:class:`SampleScorer`) where the shard has them (format 3 on),
    on its landmarks (:class:`Scorer`) where it does not, or where ``on_samples``
    is false (``bench/query_path.py`` compares the two).  ``clip_scaled``: every
    frame of the clip ``(n, D)``, scaled by ``sqrt(weights)``."""
    if on_samples and sh.samples is not None:
        return SampleScorer(sh, anchors, clip_scaled, clip_fps, settings)
    return Scorer(sh, anchors, landmark_query(clip_scaled, clip_fps, settings), settings)


class Scorer:
    """Open-end DTW of the clip against one shard's anchors (see 4.) on its
    landmarks (a shard without frame samples): one distance table for every
    landmark the anchors can reach, shared by all batches."""

    def __init__(self, sh: Shard, anchors: Anchors, query: np.ndarray, settings: QuerySettings):
        self.sh, self.a, self.query = sh, anchors, query
        self.penalty = float(settings.warp_penalty)
        self.min_len, self.max_len = lengths(len(query), settings)
        self.reach = anchors.reach(sh, np.floor(self.max_len * anchors.step).astype(np.int64))
        start, stop = self.reach
        lo = np.searchsorted(sh.order_key, sh.key(anchors.motion, start), side="right") - 1
        hi = np.searchsorted(sh.order_key, sh.key(anchors.motion, np.maximum(start, stop - 1)), side="right") - 1
        rows = union_of_ranges(lo, hi)  # the landmark rows of the passages, table column by column
        self.table = DistanceTable.between(query, sh.tree.entry_points, sh.tree.row_entry[rows])
        self.first_row = int(rows[0]) if len(rows) else 0
        self.column = np.empty(int(rows[-1]) - self.first_row + 1 if len(rows) else 0, np.int64)
        self.column[rows - self.first_row] = np.arange(len(rows))  # landmark row - first_row -> column
        if not anchors.forward.all():  # the reversed query's table, for end anchors
            self.rev_table = self.table.reversed()

    def _walks(self, table: DistanceTable, part: np.ndarray, first: np.ndarray, last: np.ndarray, forward: bool,
               min_len: int | None, limit: float) -> tuple[np.ndarray, np.ndarray]:
        """Open-end DTW on ``table`` of anchors ``part``'s passages of frames
        ``first`` … ``last`` (exclusive), sampled from ``first`` (``forward``) or
        back from ``last``, at least ``min_len`` samples long (``None``: the whole
        passage): ``(cost, end)`` as :meth:`DistanceTable.open_end`."""
        a, sh = self.a, self.sh
        step = a.step[part]
        counts, origin, first_row = _walk_starts(sh, a.motion[part], first, last, step, forward)
        cost, end = np.empty(len(part)), np.empty(len(part), np.int64)
        _score_walks(table.dist, table.block_min, table.col_floor, self.column, self.first_row, sh.frame, sh.motion,
                     first_row, origin, forward, step, counts,
                     counts if min_len is None else np.full(len(part), min_len, np.int64), float(limit),
                     self.penalty, cost, end)
        return cost, end

    def score(self, js: np.ndarray, limit: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Score anchors ``js``: ``(js, start, stop, cost)`` of the best passage
        of each that may beat ``limit`` (the others cannot).  Returns rather
        than stores, so that it can run in another process."""
        a, out = self.a, []
        start, stop = self.reach[0][js], self.reach[1][js]
        for fwd in (True, False):
            sel = a.forward[js] == fwd
            part = js[sel]
            if not len(part):
                continue
            table = self.table if fwd else self.rev_table
            cost, end = self._walks(table, part, start[sel], stop[sel], fwd, self.min_len, limit)
            ok = end >= 0
            part, cost, end = part[ok], cost[ok], end[ok]
            low, high = start[sel][ok], stop[sel][ok]  # the frames the table holds rows for
            length = np.ceil((end + 1) * a.step[part]).astype(np.int64)  # rounded up: may pass them by a step
            if fwd:
                first = a.frame[part]
                last = np.minimum(high, a.frame[part] + length)
            else:  # the best start found backwards; the passage is scored forwards
                first, last = np.maximum(low, a.frame[part] - length), a.frame[part]
                cost, _ = self._walks(self.table, part, first, last, True, None, limit)
            out.append((part, first, last, cost))
        return tuple(np.concatenate(col) for col in zip(*out)) if out else (js[:0], js[:0], js[:0], np.zeros(0))


EVERY = 2  #: the first stage scores every EVERY-th stored frame sample (7.5 Hz; docs/method.md has 1, 2 and 3)


class SampleScorer:
    """Open-end DTW of the clip against one shard's anchors (see 4.) on the
    motions' stored frame samples, every :data:`EVERY`-th of them, the clip
    sampled at the same spacing in time: the costs of the passages' own
    frames (to the samples' 16 bits), not of the landmarks standing for them,
    which are up to δ off.  A start anchor's passage starts at the sample
    nearest its frame, an end anchor's ends at the sample nearest its last
    frame.  One distance table per spacing of the clip (motions of other
    frame rates have others) over every sample the anchors can reach, shared
    by all batches."""

    def __init__(self, sh: Shard, anchors: Anchors, clip_scaled: np.ndarray, clip_fps: float,
                 settings: QuerySettings):
        self.sh, self.a, self.penalty = sh, anchors, float(settings.warp_penalty)
        s, m = sh.samples, anchors.motion
        count = (s.count + EVERY - 1) // EVERY  # samples scored of each motion, numbered ...
        first = np.cumsum(count) - count  # ... motion after motion, from first[motion]
        self.stride = s.stride[m] * EVERY  # motion frames a sample
        spacing = np.round(self.stride * clip_fps / sh.motions["fps"][m], 9)  # clip frames a sample
        kinds, self.kind = np.unique(spacing, return_inverse=True)
        # the anchor's own sample: a start anchor's first, an end anchor's last
        own = np.rint(np.where(anchors.forward, anchors.frame, anchors.frame - 1) / self.stride).astype(np.int64)
        self.j = np.clip(own, 0, np.maximum(count[m] - 1, 0))
        self.column, self.edge = np.zeros(len(m), np.int64), np.zeros(len(m), np.int64)
        clip = ClipSamples(clip_scaled)
        self.tables, self.reversed, self.bounds = [], [], []
        for k, h in enumerate(kinds):
            mine = np.flatnonzero(self.kind == k)
            q, _ = clip(float(h), 0)
            min_len, max_len = lengths(len(q), settings)
            fwd, j, base = anchors.forward[mine], self.j[mine], first[m[mine]]
            lo = np.where(fwd, j, np.maximum(0, j - max_len + 1)) + base  # the samples the passages may cover
            hi = np.where(fwd, np.minimum(count[m[mine]] - 1, j + max_len - 1), j) + base
            rows = union_of_ranges(lo, hi)
            at = np.empty(int(rows[-1]) - int(rows[0]) + 1, np.int64)  # sample number - rows[0] -> table column
            at[rows - rows[0]] = np.arange(len(rows))
            self.column[mine] = at[j + base - rows[0]]
            self.edge[mine] = np.where(fwd, at[hi - rows[0]] + 1, at[lo - rows[0]])  # a start's stop, an end's floor
            motion = np.searchsorted(first, rows, side="right") - 1
            table = DistanceTable(s.distances(q, s.start[motion] + EVERY * (rows - first[motion]), motion))
            self.tables.append(table)
            self.reversed.append(table.reversed() if not fwd.all() else None)
            self.bounds.append((min_len, max_len))

    def score(self, js: np.ndarray, limit: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """As :meth:`Scorer.score`: ``(js, start, stop, cost)`` of the best passage
        of each anchor ``js`` that may beat ``limit``."""
        a, out = self.a, []
        for k in np.unique(self.kind[js]):
            table, (min_len, max_len) = self.tables[k], self.bounds[k]
            for fwd in (True, False):
                part = js[(self.kind[js] == k) & (a.forward[js] == fwd)]
                if not len(part):
                    continue
                col, edge, bound = self.column[part], self.edge[part], np.full(len(part), float(limit))
                no_run = np.full(len(part), -1)
                if fwd:
                    cost, end = table.each_start(col, edge, max_len, min_len, bound, no_run, self.penalty)
                    ok = end >= 0
                    part, cost, first, last = part[ok], cost[ok], self.j[part][ok], (self.j[part] + end)[ok]
                else:  # the best start found backwards; the passage is scored forwards
                    _, end = self.reversed[k].each_start(col, edge, max_len, min_len, bound, no_run, self.penalty,
                                                         backward=True)
                    ok = end >= 0
                    part, col, end = part[ok], col[ok], end[ok]
                    width = end + 1
                    cost, _ = table.open_end(ranges(col - end, width), np.concatenate(([0], np.cumsum(width))), width,
                                             limit, self.penalty)
                    ok = np.isfinite(cost)
                    part, cost, first, last = part[ok], cost[ok], (self.j[part] - end)[ok], self.j[part][ok]
                stride = self.stride[part]
                start = first * stride
                stop = np.minimum(self.sh.motions["n_frames"][a.motion[part]], (last + 1) * stride)
                out.append((part, start, np.maximum(start + 1, stop), cost))
        return tuple(np.concatenate(col) for col in zip(*out)) if out else (js[:0], js[:0], js[:0], np.zeros(0))


def union_of_ranges(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The sorted integers of the ranges ``lo[i] … hi[i]`` (inclusive), each once."""
    if not len(lo):
        return np.zeros(0, np.int64)
    order = np.argsort(lo, kind="stable")
    lo, hi = lo[order], np.maximum.accumulate(hi[order])
    new = np.concatenate(([True], lo[1:] > hi[:-1] + 1))  # a range that starts a new run
    starts = lo[new]
    stops = np.concatenate((hi[np.flatnonzero(new)[1:] - 1], [hi[-1]])) + 1
    return ranges(starts, stops - starts)


def ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """``starts[i] … starts[i] + counts[i] − 1``, range after range, as one int64 array."""
    return np.repeat(starts - (np.cumsum(counts) - counts), counts) + np.arange(counts.sum())


def score_open_end(anchors: list[Anchors], scorers: list, settings: QuerySettings, pool,
                   source: Source | None = None) -> None:
    """Score the anchors nearest first, in batches of doubling size; after
    each batch the ``k``-th best cost so far (by the rules of
    :func:`~smofinder.query.select.greedy`) is the limit for the next."""
    shard_of = np.concatenate([np.full(len(a.motion), i) for i, a in enumerate(anchors)])
    row_of = np.concatenate([np.arange(len(a.motion)) for a in anchors])
    order = np.argsort(np.concatenate([a.dist for a in anchors]), kind="stable")
    limit, done, size = np.inf, 0, FIRST_BATCH
    while done < len(order):
        batch = order[done:done + size]
        done, size = done + len(batch), min(2 * size, LAST_BATCH)
        jobs = []
        for i in np.flatnonzero(np.bincount(shard_of[batch], minlength=len(anchors))):  # the shards of the batch
            js = np.sort(row_of[batch[shard_of[batch] == i]])
            parts = 1 if pool is None else max(1, min(settings.jobs, len(js) // 32))  # a part per thread
            jobs += [(i, part) for part in np.array_split(js, parts)]
        results = pool_map(pool, lambda job, limit=limit: scorers[job[0]].score(job[1], limit), jobs)
        for (i, _), (js, start, stop, cost) in zip(jobs, results):
            anchors[i].start[js], anchors[i].stop[js], anchors[i].cost[js] = start, stop, cost
        if any(len(r[3]) for r in results):  # something below the limit: a new k-th?
            chosen = greedy(anchors, settings.k, limit, settings.per_motion, source)
            if len(chosen) == settings.k:
                limit = chosen[-1][2]


def score_fixed(sh: Shard, a: Anchors, clip_scaled: np.ndarray, clip_fps: float, settings: QuerySettings,
                pool) -> None:
    """``banded`` / ``fastdtw``: the passage of the clip's length from each anchor, on
    the landmarks (``clip_scaled``: every frame of the clip, scaled by ``sqrt(weights)``)."""
    if not len(a.motion):
        return
    query = landmark_query(clip_scaled, clip_fps, settings)
    a.start, a.stop = a.reach(sh, in_frames(len(clip_scaled), sh.motions["fps"][a.motion] / clip_fps))
    rows, offsets = passage_rows(sh, a.motion, a.start, a.stop, a.step)
    if settings.dtw == "fastdtw":
        points = sh.tree.entry_points[sh.tree.row_entry[rows]]
        a.cost = np.array([dtw_fast(query, points[offsets[i]:offsets[i + 1]], settings.fastdtw_radius, settings.warp_penalty)
                           for i in range(len(a.motion))])
        return
    n_chunks = max(1, min(settings.jobs, len(a.motion) // 64))
    bounds = np.linspace(0, len(a.motion), n_chunks + 1).astype(int)
    chunks = [(rows[offsets[lo]:offsets[hi]], offsets[lo:hi + 1] - offsets[lo]) for lo, hi in zip(bounds, bounds[1:])]
    a.cost = np.concatenate(pool_map(pool, lambda ch: dtw_batch(query, sh.tree.entry_points, sh.tree.row_entry[ch[0]], ch[1],
                                                              settings.band, settings.warp_penalty), chunks))


def pool_map(pool: Executor | None, fn, items: list) -> list:
    if pool is None or len(items) < 2:
        return [fn(x) for x in items]
    return list(pool.map(fn, items))
