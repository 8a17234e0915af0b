"""Approximate k nearest passages (SPEC §7).

1. The clip's frames are segmented with the index's δ into landmarks
   ``q_1 … q_m``.
2. Every shard's M-tree is searched (in a thread pool) for the landmarks
   within ``ε + δ`` of ``q_1`` and of ``q_m``; of each, the ``n_candidates``
   nearest over all shards go on (so the answer does not depend on how the
   index is split into shards).
3. A candidate passage is a start landmark ``s`` near ``q_1`` and an end
   landmark ``e`` near ``q_m`` of the same motion, ``s`` before ``e``, whose
   length is within a factor ``max_stretch`` of the clip's.  A one-landmark
   clip (a held pose) matches single landmarks, as a passage of up to the
   clip's length from the landmark's frame.  Otherwise, the clip's first and
   last landmarks are cut by the clip's ends, the motion's are not, so a
   passage covers no more of ``s``'s span than the clip's first landmark
   lasts (it starts at ``max(s, s + span_s − span_q1)``) and no more of
   ``e``'s span than the clip's last landmark lasts (it stops at
   ``e + min(span_e, span_qm)``).  At most ``max_candidates`` go on, those
   with the smallest ``d(q_1, s) + d(q_m, e)``.
4. Each candidate is scored by DTW of the clip and the passage, both as
   landmark sequences expanded by their spans and sampled every ``step``
   frames (exact banded DTW in a thread pool, or FastDTW).
5. The ``k`` best passages, no two of one motion overlapping by more than
   half of the shorter, are returned as :class:`Match` es.

Motions at other frame rates than the clip's are matched in time, not in
frames: lengths and spans of the clip count in each motion's frames (scaled
by its ``fps`` over the clip's), and ``step`` counts frames at
:data:`REFERENCE_FPS`, so every sequence is sampled at ``120 / step`` Hz
(every ``step · fps / 120``-th frame of a motion at ``fps``).
"""
from __future__ import annotations

import time
from concurrent.futures import Executor
from dataclasses import asdict, dataclass

import numpy as np

from .dtw import DTW_KINDS, dtw_batch, dtw_fast
from .segment import segment
from .shard import Shard

REFERENCE_FPS = 120.0  # the frame rate at which ``QuerySettings.step`` counts frames


@dataclass(frozen=True)
class QuerySettings:
    """Knobs of the query path (defaults in :data:`DEFAULTS`)."""

    k: int = 10
    epsilon: float = 0.4
    n_candidates: int = 1000
    max_candidates: int = 2000
    max_stretch: float = 2.0
    step: int = 4
    dtw: str = "exact"
    band: float = 0.25
    fastdtw_radius: int = 1
    jobs: int = 2

    def __post_init__(self):
        if self.k < 1:
            raise ValueError(f"k must be at least 1, got {self.k}")
        if self.epsilon < 0:
            raise ValueError(f"epsilon must be >= 0, got {self.epsilon}")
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
class _Candidates:
    """Candidate passages of one shard, one entry each: ``motion`` row,
    ``start``/``stop`` frames (0-based, stop exclusive) and ``bound`` =
    d(q_1, s) + d(q_m, e)."""

    motion: np.ndarray
    start: np.ndarray
    stop: np.ndarray
    bound: np.ndarray

    def take(self, keep: np.ndarray) -> "_Candidates":
        return _Candidates(self.motion[keep], self.start[keep], self.stop[keep], self.bound[keep])


def _search(shard: Shard, q1: np.ndarray, qm: np.ndarray | None, radius: float, n: int):
    """The landmarks near ``q_1`` and near ``q_m`` (``None``: the clip has one landmark)."""
    starts = shard.tree.knn_query(q1, n, max_radius=radius)
    return starts, starts if qm is None else shard.tree.knn_query(qm, n, max_radius=radius)


def _pairs(shard: Shard, starts, ends, clip_len: int, cut: tuple[int, int], settings: QuerySettings,
           clip_fps: float) -> _Candidates:
    """Candidate passages of one shard: same motion, s before e, length within
    the stretch (the clip's frames counted in each motion's frames)."""
    (s_rows, s_dist), (e_rows, e_dist) = starts, ends
    rate = shard.motions["fps"] / clip_fps  # frames of each motion per frame of the clip
    if ends is starts:  # one-landmark clip: single landmarks
        r = rate[shard.motion[s_rows]]
        return _Candidates(shard.motion[s_rows], _start(shard, s_rows, cut[0]), _stop(shard, s_rows, _in_frames(cut[1], r)), s_dist)
    parts = []
    s_motion, e_motion = shard.motion[s_rows], shard.motion[e_rows]
    for mot in np.intersect1d(s_motion, e_motion):
        si, ei = np.flatnonzero(s_motion == mot), np.flatnonzero(e_motion == mot)
        s, e = s_rows[si][:, None], e_rows[ei][None, :]
        r = rate[mot]
        start, stop = _start(shard, s, _in_frames(cut[0], r)), _stop(shard, e, _in_frames(cut[1], r))
        length = stop - start
        ok = ((shard.frame[s] < shard.frame[e])
              & (length * settings.max_stretch >= clip_len * r) & (length <= clip_len * r * settings.max_stretch))
        a, b = np.nonzero(ok)
        parts.append((np.full(len(a), mot), start[a, 0], stop[0, b], s_dist[si][a] + e_dist[ei][b]))
    if not parts:
        return _Candidates(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    return _Candidates(*(np.concatenate(col) for col in zip(*parts)))


def _in_frames(clip_frames: int, rate):
    """A number of the clip's frames in frames of motions at ``rate`` times its fps."""
    return np.rint(clip_frames * rate).astype(np.int64)


def _start(sh: Shard, s, first_span: int):
    """First frame (0-based) of passages starting at landmark row(s) ``s``."""
    return sh.frame[s] + np.maximum(0, sh.span[s] - first_span)


def _stop(sh: Shard, e, last_span: int):
    """Frame after the last one of passages ending at landmark row(s) ``e``."""
    return sh.frame[e] + np.minimum(sh.span[e], last_span)


def clip_sequence(scaled: np.ndarray, frames: np.ndarray, n_frames: int, step: float) -> np.ndarray:
    """The clip as its landmarks expanded by their spans, every ``step``-th
    frame (``step`` need not be whole)."""
    return scaled[np.searchsorted(frames, np.arange(0, n_frames, step), side="right") - 1]


def passage_rows(shard: Shard, motion: np.ndarray, start: np.ndarray, stop: np.ndarray,
                 step: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Landmark rows standing for frames ``start, ⌊start + step⌋, … < stop`` of
    each passage, all passages at once: ``(rows, offsets)``, passage ``c``
    being ``rows[offsets[c]:offsets[c + 1]]``; ``step`` (one, or one per
    passage) need not be whole."""
    step = np.broadcast_to(np.asarray(step, dtype=np.float64), np.shape(start))
    counts = np.ceil((stop - start) / step).astype(np.int64)
    offsets = np.concatenate(([0], np.cumsum(counts)))
    owner = np.repeat(np.arange(len(counts)), counts)
    frame = start[owner] + np.floor(step[owner] * (np.arange(offsets[-1]) - offsets[owner])).astype(np.int64)
    rows = np.searchsorted(shard.order_key, shard.key(motion[owner], frame), side="right") - 1
    return rows, offsets


def run_query(shards: list[Shard], clip_features: np.ndarray, delta: float, weights: np.ndarray,
              settings: QuerySettings, exclude=None, pool: Executor | None = None,
              timings: dict | None = None, clip_fps: float = REFERENCE_FPS) -> list[Match]:
    """The query path over ``shards`` for a clip's features ``(n_frames, D)``
    at ``clip_fps`` frames per second.

    ``exclude(shard_index, motion_rows) -> bool mask`` may drop motions (for
    leave-one-out evaluation); ``pool`` runs the shard searches and the DTW
    batches (threads: the compiled kernels release the GIL); ``timings``, if
    given, receives the seconds spent in ``search`` (clip landmarks and the
    M-trees), ``candidates`` and ``dtw`` (scoring and selection)."""
    clock = _Clock(timings)
    clip_features = np.asarray(clip_features, dtype=np.float64)
    n = len(clip_features)
    if n == 0:
        raise ValueError("the clip has no frames")
    sqrt_w = np.sqrt(weights)
    q_frames, q_spans = segment(clip_features, weights, delta)
    q_scaled = clip_features[q_frames] * sqrt_w
    single = len(q_frames) == 1
    # How much of the first and last landmark's span a passage may cover (see 3.);
    # a held-pose clip starts at its landmark and runs for up to the clip's length.
    cut = (np.iinfo(np.int64).max, n) if single else (int(q_spans[0]), int(q_spans[-1]))
    radius = settings.epsilon + delta
    found = _nearest_overall(_map(pool, lambda sh: _search(sh, q_scaled[0], None if single else q_scaled[-1],
                                                           radius, settings.n_candidates), shards),
                             settings.n_candidates)
    clock.lap("search")
    cands = []
    for i, (sh, (starts, ends)) in enumerate(zip(shards, found)):
        c = _pairs(sh, starts, ends, n, cut, settings, clip_fps)
        if exclude is not None and len(c.motion):
            c = c.take(~exclude(i, c.motion))
        cands.append(c)
    # the max_candidates with the smallest bound, over all shards
    bounds = np.concatenate([c.bound for c in cands])
    if not len(bounds):
        return []
    limit = np.sort(bounds)[min(settings.max_candidates, len(bounds)) - 1]
    cands = [c.take(np.flatnonzero(c.bound <= limit)) for c in cands]
    clock.lap("candidates")

    query_seq = clip_sequence(q_scaled, q_frames, n, settings.step * clip_fps / REFERENCE_FPS)
    costs = [_score(sh, c, query_seq, settings, pool) for sh, c in zip(shards, cands)]
    matches = _select(shards, cands, costs, settings.k)
    clock.lap("dtw")
    return matches


class _Clock:
    """Adds the seconds since the last lap to ``timings[name]`` (nothing if timings is None)."""

    def __init__(self, timings: dict | None):
        self.timings, self.t = timings, time.perf_counter()

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        if self.timings is not None:
            self.timings[name] = self.timings.get(name, 0.0) + now - self.t
        self.t = now


def _nearest_overall(found: list, n: int) -> list:
    """Of each shard's landmarks near q_1 (and near q_m), those among the ``n``
    nearest over all shards (ties kept), so that the candidates, and the
    answer, do not depend on how the index is split into shards."""
    def cut(lists):
        dist = np.concatenate([d for _, d in lists])
        if len(dist) <= n:
            return lists
        limit = np.partition(dist, n - 1)[n - 1]
        return [(rows[d <= limit], d[d <= limit]) for rows, d in lists]

    starts = cut([s for s, _ in found])
    if all(e is s for s, e in found):  # one-landmark clip
        return [(s, s) for s in starts]
    return list(zip(starts, cut([e for _, e in found])))


def _map(pool: Executor | None, fn, items: list) -> list:
    if pool is None or len(items) < 2:
        return [fn(x) for x in items]
    return list(pool.map(fn, items))


def _score(sh: Shard, c: _Candidates, query_seq: np.ndarray, settings: QuerySettings, pool) -> np.ndarray:
    """DTW cost of every candidate passage of one shard."""
    if not len(c.motion):
        return np.zeros(0)
    step = settings.step * sh.motions["fps"][c.motion] / REFERENCE_FPS  # the same rate in seconds
    rows, offsets = passage_rows(sh, c.motion, c.start, c.stop, step)
    if settings.dtw == "fastdtw":
        return np.array([dtw_fast(query_seq, sh.scaled[rows[offsets[i]:offsets[i + 1]]], settings.fastdtw_radius)
                         for i in range(len(c.motion))])
    n_chunks = max(1, min(settings.jobs, len(c.motion) // 64))
    bounds = np.linspace(0, len(c.motion), n_chunks + 1).astype(int)
    chunks = [(rows[offsets[a]:offsets[b]], offsets[a:b + 1] - offsets[a]) for a, b in zip(bounds, bounds[1:])]
    return np.concatenate(_map(pool, lambda ch: dtw_batch(query_seq, sh.scaled, ch[0], ch[1], settings.band), chunks))


def _select(shards: list[Shard], cands: list[_Candidates], costs: list[np.ndarray], k: int) -> list[Match]:
    """The k best passages, no two of a motion overlapping by more than half the shorter."""
    shard_of = np.concatenate([np.full(len(c), i) for i, c in enumerate(costs)])
    row_of = np.concatenate([np.arange(len(c)) for c in costs])
    flat = np.concatenate(costs)
    taken: dict[tuple[int, int], list[tuple[int, int]]] = {}
    matches: list[Match] = []
    for j in np.argsort(flat, kind="stable"):
        if not np.isfinite(flat[j]):
            break
        i, r = int(shard_of[j]), int(row_of[j])
        sh, c = shards[i], cands[i]
        mot, start, stop = int(c.motion[r]), int(c.start[r]), int(c.stop[r])
        if any(min(stop, b) - max(start, a) > min(stop - start, b - a) / 2 for a, b in taken.get((i, mot), [])):
            continue
        taken.setdefault((i, mot), []).append((start, stop))
        first = int(sh.motions["first_frame"][mot])
        matches.append(Match(
            rank=len(matches) + 1, motion=str(sh.motions["name"][mot]), path=str(sh.motions["path"][mot]),
            start=first + start, end=first + stop - 1, distance=float(flat[j]),
            fps=float(sh.motions["fps"][mot]), motion_id=int(sh.motions["id"][mot]),
        ))
        if len(matches) == k:
            break
    return matches
