"""Approximate k nearest passages (SPEC §7, with open-ended anchors).

1. The clip's frames are segmented with the index's δ into landmarks
   ``q_1 … q_m``.
2. Every shard's M-tree is searched (in a thread pool) for the landmarks
   within ``ε + δ`` of ``q_1`` and of ``q_m``; of each, the nearest over all
   shards go on (so the answer does not depend on how the index is split
   into shards): ``n_candidates`` of them for up to 10 results, and
   proportionally more for more (:attr:`QuerySettings.anchors`).
3. Each landmark ``s`` near ``q_1`` *anchors* passages that start at it and
   each landmark ``e`` near ``q_m`` passages that end at it.  The clip's first
   and last landmarks are cut by the clip's ends, the motion's are not, so a
   passage covers no more of ``s``'s span than the clip's first landmark lasts
   (it starts at ``max(s, s + span_s − span_q1)``) and no more of ``e``'s span
   than the clip's last landmark lasts (it stops at ``e + min(span_e,
   span_qm)``).  A one-landmark clip (a held pose) has start anchors only, at
   the landmarks' own frames.
4. Scoring (``dtw="exact"``, the default): the clip's frames against the
   passage's landmarks expanded by their spans, both every ``step`` frames,
   by exact DTW **open at the far end**: from a start anchor, the passage may
   end anywhere that keeps its length within ``max_stretch`` of the clip's;
   the end with the smallest normalized cost is the anchor's passage (for an
   end anchor the same backwards: the best start; the passage found is then
   scored forwards).  This is the exact reference's DTW (no band, lengths
   bounded by the stretch), run on landmarks and only from the anchors.
   Anchors are scored nearest first, in growing batches in a thread pool;
   once ``k`` results are known, a passage is abandoned as soon as row and
   column lower bounds show it cannot beat the ``k``-th (which changes no
   answer, see :func:`smofinder.dtw.open_end_dtw`).
   ``dtw="banded"`` and ``dtw="fastdtw"`` instead score, from every anchor, the
   passage of the clip's own length, by exact DTW in a slanted Sakoe–Chiba
   band or by FastDTW (the paper's choice).
5. The ``k`` best passages, no two of one motion overlapping by more than
   half of the shorter, are returned as :class:`Match` es.

Where this departs from SPEC §7 — passages from single anchors with an open
far end instead of pairs of a landmark near ``q_1`` and one near ``q_m``, and
the clip's own frames instead of its landmarks in DTW — it is because that
measured closer to the exact reference (``bench/RESULTS.md``): the pairs rule
cannot reach a passage whose best end is not near ``q_m``.

Motions at other frame rates than the clip's are matched in time, not in
frames: lengths and spans of the clip count in each motion's frames (scaled
by its ``fps`` over the clip's), and ``step`` counts frames at
:data:`REFERENCE_FPS`, so every sequence is sampled at ``120 / step`` Hz
(every ``step · fps / 120``-th frame of a motion at ``fps``).
"""
from __future__ import annotations

import math
import time
from concurrent.futures import Executor
from dataclasses import asdict, dataclass

import numba
import numpy as np

from .dtw import DTW_KINDS, DistanceTable, dtw_batch, dtw_fast
from .segment import segment
from .shard import Shard

REFERENCE_FPS = 120.0  # the frame rate at which ``QuerySettings.step`` counts frames
_FIRST_BATCH, _LAST_BATCH = 16, 512  # anchors scored per batch: doubling from the first to the last


@dataclass(frozen=True)
class QuerySettings:
    """Knobs of the query path (defaults in :data:`DEFAULTS`)."""

    k: int = 10
    epsilon: float = 0.4
    n_candidates: int = 600
    max_stretch: float = 2.0
    step: int = 4
    dtw: str = "exact"
    band: float = 0.25
    fastdtw_radius: int = 1
    jobs: int = 2

    @property
    def anchors(self) -> int:
        """Landmarks kept near ``q_1`` and near ``q_m``: ``n_candidates`` per 10
        results asked, never fewer than ``n_candidates``."""
        return self.n_candidates * max(10, self.k) // 10

    def __post_init__(self):
        if self.k < 1:
            raise ValueError(f"k must be at least 1, got {self.k}")
        if self.epsilon < 0:
            raise ValueError(f"epsilon must be >= 0, got {self.epsilon}")
        if self.n_candidates < 1:
            raise ValueError(f"n_candidates must be at least 1, got {self.n_candidates}")
        if self.dtw not in DTW_KINDS:
            raise ValueError(f"dtw must be one of {', '.join(DTW_KINDS)}, got {self.dtw!r}")
        if self.step < 1 or self.max_stretch < 1:
            raise ValueError("step must be >= 1 and max_stretch >= 1")


DEFAULTS = QuerySettings()


@dataclass
class Match:
    """One result passage: ``start``/``end`` are the motion file's frame
    numbers (1-based, inclusive; a BVH file's rows); ``distance`` the
    normalized DTW cost."""

    rank: int
    motion: str
    path: str
    start: int
    end: int
    distance: float
    fps: float
    motion_id: int

    @property
    def n_frames(self) -> int:
        return self.end - self.start + 1

    @property
    def seconds(self) -> tuple[float, float]:
        """Start and end time in seconds from the motion's first frame."""
        return ((self.start - 1) / self.fps, self.end / self.fps)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class _Anchors:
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

    def take(self, keep: np.ndarray) -> "_Anchors":
        return _Anchors(self.motion[keep], self.frame[keep], self.forward[keep], self.dist[keep], self.step[keep])

    def reach(self, sh: Shard, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The passages of up to ``frames`` frames away from each anchor, as ``(start, stop)``."""
        n_frames = sh.motions["n_frames"][self.motion]
        start = np.where(self.forward, self.frame, np.maximum(0, self.frame - frames))
        stop = np.where(self.forward, np.minimum(n_frames, self.frame + frames), self.frame)
        return start, stop


def _search(shards: list[Shard], q: np.ndarray, radius: float, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each shard's landmarks among the ``n`` nearest to ``q`` within ``radius``
    over all shards (ties kept), as ``(rows, distances)``, so that the
    anchors, and the answer, do not depend on how the index is split into
    shards.  The shards are searched one after another, each within the
    ``n``-th distance found so far, which prunes the later ones."""
    found, bound, nearest = [], radius, np.zeros(0)  # nearest: the n smallest distances so far
    for sh in shards:
        rows, dist = sh.tree.knn_query(q, n, max_radius=bound)
        found.append((rows, dist))
        nearest = np.concatenate((nearest, dist))
        if len(nearest) >= n:
            nearest = np.partition(nearest, n - 1)[:n]
            bound = min(bound, float(nearest.max()))
    return [(rows[dist <= bound], dist[dist <= bound]) for rows, dist in found]


def _anchors(sh: Shard, found, cut: tuple[int, int], single: bool, settings: QuerySettings,
             clip_fps: float) -> _Anchors:
    """The start and end anchors of one shard (see 3.)."""
    (s_rows, s_dist), (e_rows, e_dist) = found
    rate = sh.motions["fps"] / clip_fps  # frames of each motion per frame of the clip
    s_mot, e_mot = sh.motion[s_rows], sh.motion[e_rows]
    first = sh.frame[s_rows] if single else _start(sh, s_rows, _in_frames(cut[0], rate[s_mot]))
    motion = np.concatenate((s_mot, e_mot))
    return _Anchors(motion, np.concatenate((first, _stop(sh, e_rows, _in_frames(cut[1], rate[e_mot])))),
                    np.arange(len(motion)) < len(s_rows), np.concatenate((s_dist, e_dist)),
                    settings.step * sh.motions["fps"][motion] / REFERENCE_FPS)


def _in_frames(clip_frames: int, rate):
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


@numba.njit(cache=True, nogil=True)
def _walk(frame, motion, first_row, origin, forward, step, offsets, rows):
    """Landmark rows of every passage's samples, walking from each passage's
    first (or, backwards, last) landmark row."""
    for p in range(offsets.shape[0] - 1):
        r, m = first_row[p], motion[first_row[p]]
        for t in range(offsets[p + 1] - offsets[p]):
            shift = int(math.floor(t * step[p]))
            if forward[p]:
                f = origin[p] + shift
                while r + 1 < frame.shape[0] and motion[r + 1] == m and frame[r + 1] <= f:
                    r += 1
            else:
                f = origin[p] - 1 - shift
                while frame[r] > f:
                    r -= 1
            rows[offsets[p] + t] = r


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
    counts = np.maximum(0, np.ceil((stop - start) / step).astype(np.int64))
    offsets = np.concatenate(([0], np.cumsum(counts)))
    origin = np.where(forward, start, stop)
    first_row = np.searchsorted(shard.order_key, shard.key(motion, np.where(forward, start, stop - 1)), side="right") - 1
    rows = np.empty(offsets[-1], np.int64)
    _walk(shard.frame, shard.motion, first_row, origin, forward, step, offsets, rows)
    return rows, offsets


class _Scorer:
    """Open-end DTW of the clip against one shard's anchors (see 4.): one
    distance table for every landmark the anchors can reach, shared by all
    batches."""

    def __init__(self, sh: Shard, anchors: _Anchors, query: np.ndarray, settings: QuerySettings):
        self.sh, self.a, self.query = sh, anchors, query
        n = len(query)
        self.min_len = max(1, math.ceil(n / settings.max_stretch))
        self.max_len = max(self.min_len, math.floor(n * settings.max_stretch))
        self.reach = anchors.reach(sh, np.floor(self.max_len * anchors.step).astype(np.int64))
        start, stop = self.reach
        lo = np.searchsorted(sh.order_key, sh.key(anchors.motion, start), side="right") - 1
        hi = np.searchsorted(sh.order_key, sh.key(anchors.motion, np.maximum(start, stop - 1)), side="right") - 1
        rows = _union_of_ranges(lo, hi)  # the landmark rows of the passages, table column by column
        self.table = DistanceTable.between(query, sh.scaled, rows)
        self.first_row = int(rows[0]) if len(rows) else 0
        self.column = np.empty(int(rows[-1]) - self.first_row + 1 if len(rows) else 0, np.int64)
        self.column[rows - self.first_row] = np.arange(len(rows))  # landmark row - first_row -> column
        if not anchors.forward.all():  # the reversed query's table, for end anchors
            self.rev_table = self.table.reversed()

    def _columns(self, rows: np.ndarray) -> np.ndarray:
        """The table columns of landmark rows (rows within the anchors' reach)."""
        return self.column[rows - self.first_row]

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
            rows, offsets = passage_rows(self.sh, a.motion[part], start[sel], stop[sel], a.step[part], not fwd)
            table = self.table if fwd else self.rev_table
            cost, end = table.open_end(self._columns(rows), offsets, self.min_len, limit)
            ok = end >= 0
            part, cost, end = part[ok], cost[ok], end[ok]
            length = np.ceil((end + 1) * a.step[part]).astype(np.int64)
            if fwd:
                first = a.frame[part]
                last = np.minimum(self.sh.motions["n_frames"][a.motion[part]], a.frame[part] + length)
            else:  # the best start found backwards; the passage is scored forwards
                first, last = np.maximum(0, a.frame[part] - length), a.frame[part]
                rows, offsets = passage_rows(self.sh, a.motion[part], first, last, a.step[part])
                cost = self.table.fixed(self._columns(rows), offsets, limit)
            out.append((part, first, last, cost))
        return tuple(np.concatenate(col) for col in zip(*out)) if out else (js[:0], js[:0], js[:0], np.zeros(0))


def _union_of_ranges(lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """The sorted integers of the ranges ``lo[i] … hi[i]`` (inclusive), each once."""
    if not len(lo):
        return np.zeros(0, np.int64)
    order = np.argsort(lo, kind="stable")
    lo, hi = lo[order], np.maximum.accumulate(hi[order])
    new = np.concatenate(([True], lo[1:] > hi[:-1] + 1))  # a range that starts a new run
    starts = lo[new]
    stops = np.concatenate((hi[np.flatnonzero(new)[1:] - 1], [hi[-1]])) + 1
    counts = stops - starts
    return np.repeat(starts - np.concatenate(([0], np.cumsum(counts)[:-1])), counts) + np.arange(counts.sum())


def run_query(shards: list[Shard], clip_features: np.ndarray, delta: float, weights: np.ndarray,
              settings: QuerySettings, exclude=None, pool: Executor | None = None,
              timings: dict | None = None, clip_fps: float = REFERENCE_FPS) -> list[Match]:
    """The query path over ``shards`` for a clip's features ``(n_frames, D)``
    at ``clip_fps`` frames per second.

    ``exclude(shard_index, motion_rows) -> bool mask`` may drop motions (for
    leave-one-out evaluation); ``pool`` runs the shard searches and the DTW
    batches (threads: the compiled kernels release the GIL); ``timings``, if
    given, receives the seconds spent in ``search`` (clip landmarks and the
    M-trees), ``candidates`` (anchors and distance tables) and ``dtw``
    (scoring and selection)."""
    clock = _Clock(timings)
    clip_features = np.asarray(clip_features, dtype=np.float64)
    n = len(clip_features)
    if n == 0:
        raise ValueError("the clip has no frames")
    sqrt_w = np.sqrt(weights)
    q_frames, q_spans = segment(clip_features, weights, delta)
    q_scaled = clip_features[q_frames] * sqrt_w
    single = len(q_frames) == 1
    # How much of the first and last landmark's span a passage may cover (see 3.)
    cut = (int(q_spans[0]), int(q_spans[-1]))
    radius = settings.epsilon + delta
    points = [q_scaled[0]] if single else [q_scaled[0], q_scaled[-1]]
    near = _map(pool, lambda q: _search(shards, q, radius, settings.anchors), points)
    if single:  # one landmark: start anchors only
        near.append([(rows[:0], dist[:0]) for rows, dist in near[0]])
    found = list(zip(*near))
    clock.lap("search")
    anchors = []
    for i, (sh, f) in enumerate(zip(shards, found)):
        a = _anchors(sh, f, cut, single, settings, clip_fps)
        if exclude is not None and len(a.motion):
            a = a.take(~exclude(i, a.motion))
        anchors.append(a)
    query = clip_samples(clip_features * sqrt_w, settings.step * clip_fps / REFERENCE_FPS)
    if settings.dtw == "exact":
        scorers = _map(pool, lambda ia: _Scorer(shards[ia[0]], ia[1], query, settings) if len(ia[1].motion) else None,
                       list(enumerate(anchors)))
        clock.lap("candidates")
        matches = _score_open_end(shards, anchors, scorers, settings, pool)
    else:
        clock.lap("candidates")
        for sh, a in zip(shards, anchors):
            _score_fixed(sh, a, query, settings, pool, _in_frames(n, sh.motions["fps"][a.motion] / clip_fps))
        matches = _select(shards, anchors, settings.k)
    clock.lap("dtw")
    return matches


def _score_open_end(shards, anchors: list[_Anchors], scorers: list, settings: QuerySettings, pool) -> list[Match]:
    """Score the anchors nearest first, in batches of doubling size; after
    each batch the ``k``-th best cost so far is the limit for the next."""
    shard_of = np.concatenate([np.full(len(a.motion), i) for i, a in enumerate(anchors)])
    row_of = np.concatenate([np.arange(len(a.motion)) for a in anchors])
    order = np.argsort(np.concatenate([a.dist for a in anchors]), kind="stable")
    limit, done, size = np.inf, 0, _FIRST_BATCH
    while done < len(order):
        batch = order[done:done + size]
        done, size = done + len(batch), min(2 * size, _LAST_BATCH)
        jobs = []
        for i in np.unique(shard_of[batch]):
            js = np.sort(row_of[batch[shard_of[batch] == i]])
            jobs += [(i, part) for part in np.array_split(js, max(1, min(settings.jobs, len(js) // 32)))]
        results = _map(pool, lambda job, limit=limit: scorers[job[0]].score(job[1], limit), jobs)
        for (i, _), (js, start, stop, cost) in zip(jobs, results):
            anchors[i].start[js], anchors[i].stop[js], anchors[i].cost[js] = start, stop, cost
        if any(len(r[3]) for r in results):  # something below the limit: a new k-th?
            chosen = _greedy(anchors, settings.k, limit)
            if len(chosen) == settings.k:
                limit = chosen[-1][2]
    return _select(shards, anchors, settings.k)


def _score_fixed(sh: Shard, a: _Anchors, query: np.ndarray, settings: QuerySettings, pool, length: np.ndarray) -> None:
    """``banded`` / ``fastdtw``: the passage of the clip's length from each anchor."""
    if not len(a.motion):
        return
    a.start, a.stop = a.reach(sh, length)
    rows, offsets = passage_rows(sh, a.motion, a.start, a.stop, a.step)
    if settings.dtw == "fastdtw":
        a.cost = np.array([dtw_fast(query, sh.scaled[rows[offsets[i]:offsets[i + 1]]], settings.fastdtw_radius)
                           for i in range(len(a.motion))])
        return
    n_chunks = max(1, min(settings.jobs, len(a.motion) // 64))
    bounds = np.linspace(0, len(a.motion), n_chunks + 1).astype(int)
    chunks = [(rows[offsets[lo]:offsets[hi]], offsets[lo:hi + 1] - offsets[lo]) for lo, hi in zip(bounds, bounds[1:])]
    a.cost = np.concatenate(_map(pool, lambda ch: dtw_batch(query, sh.scaled, ch[0], ch[1], settings.band), chunks))


class _Clock:
    """Adds the seconds since the last lap to ``timings[name]`` (nothing if timings is None)."""

    def __init__(self, timings: dict | None):
        self.timings, self.t = timings, time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        if self.timings is not None:
            self.timings[name] = self.timings.get(name, 0.0) + now - self.t
        self.t = now


def _map(pool: Executor | None, fn, items: list) -> list:
    if pool is None or len(items) < 2:
        return [fn(x) for x in items]
    return list(pool.map(fn, items))


def _select(shards: list[Shard], anchors: list[_Anchors], k: int) -> list[Match]:
    """The k best passages, no two of a motion overlapping by more than half the shorter."""
    matches = []
    for i, r, cost in _greedy(anchors, k):
        sh, a = shards[i], anchors[i]
        mot, start, stop = int(a.motion[r]), int(a.start[r]), int(a.stop[r])
        first = int(sh.motions["first_frame"][mot])
        matches.append(Match(
            rank=len(matches) + 1, motion=str(sh.motions["name"][mot]), path=str(sh.motions["path"][mot]),
            start=first + start, end=first + stop - 1, distance=cost,
            fps=float(sh.motions["fps"][mot]), motion_id=int(sh.motions["id"][mot]),
        ))
    return matches


def _greedy(anchors: list[_Anchors], k: int, below: float = np.inf) -> list[tuple[int, int, float]]:
    """``(shard, anchor, cost)`` of the k best scored passages, cheapest first,
    skipping any that overlaps a cheaper one of its motion by more than half
    of the shorter (of the passages costing less than ``below``: the others
    cannot be among the k best, nor keep one of those out)."""
    scored = [np.flatnonzero(a.cost < below) for a in anchors]
    shard_of = np.concatenate([np.full(len(r), i) for i, r in enumerate(scored)]).tolist()
    row_of = np.concatenate(scored).tolist()
    cost = np.concatenate([a.cost[r] for a, r in zip(anchors, scored)])
    motion = np.concatenate([a.motion[r] for a, r in zip(anchors, scored)]).tolist()
    start = np.concatenate([a.start[r] for a, r in zip(anchors, scored)]).tolist()
    stop = np.concatenate([a.stop[r] for a, r in zip(anchors, scored)]).tolist()
    taken: dict[tuple[int, int], list[tuple[int, int]]] = {}
    chosen = []
    for j in np.argsort(cost, kind="stable").tolist():
        x, y, key = start[j], stop[j], (shard_of[j], motion[j])
        if any(min(y, b) - max(x, a) > min(y - x, b - a) / 2 for a, b in taken.get(key, ())):
            continue
        taken.setdefault(key, []).append((x, y))
        chosen.append((shard_of[j], row_of[j], float(cost[j])))
        if len(chosen) == k:
            break
    return chosen
