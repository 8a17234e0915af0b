"""Approximate k nearest passages (SPEC §7).

1. The clip's frames are segmented with the index's δ into landmarks
   ``q_1 … q_m``.
2. Every shard's M-tree is searched (in a thread pool) for the landmarks
   within ``ε + δ`` of ``q_1`` and of ``q_m``, at most ``n_candidates``
   nearest of each.
3. A candidate passage is a start landmark ``s`` near ``q_1`` and an end
   landmark ``e`` near ``q_m`` of the same motion, ``s`` before ``e``, whose
   length is within a factor ``max_stretch`` of the clip's.  A one-landmark
   clip (a held pose) matches single landmarks, as a passage of up to the
   clip's length from the landmark's frame.  Otherwise, the clip's first and last landmarks are
   cut by the clip's ends, the motion's are not, so a passage covers no more
   of ``s``'s span than the clip's first landmark lasts (it starts at
   ``max(s, s + span_s − span_q1)``) and no more of ``e``'s span than the
   clip's last landmark lasts (it stops at ``e + min(span_e, span_qm)``).
   At most ``max_candidates`` go on, those with the smallest
   ``d(q_1, s) + d(q_m, e)``.
4. Each candidate is scored by DTW of the clip and the passage, both as
   landmark sequences expanded by their spans and sampled every ``step``
   frames (exact banded DTW in a thread pool, or FastDTW).
5. The ``k`` best passages, no two of one motion overlapping by more than
   half of the shorter, are returned as :class:`Match` es.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from joblib import Parallel, delayed

from .dtw import DTW_KINDS, dtw_batch, dtw_fast
from .segment import segment
from .shard import Shard


@dataclass(frozen=True)
class QuerySettings:
    """Knobs of the query path (defaults in :data:`DEFAULTS`)."""

    k: int = 10
    epsilon: float = 0.2
    n_candidates: int = 200
    max_candidates: int = 600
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
    """One result passage: ``start``/``end`` are the AMC file's frame numbers
    (1-based, inclusive); ``distance`` the normalized DTW cost."""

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
    """Candidate passages, one entry each: ``shard`` index, landmark rows
    ``s``/``e`` in the shard, and ``bound`` = d(q_1, s) + d(q_m, e)."""

    shard: np.ndarray
    s: np.ndarray
    e: np.ndarray
    bound: np.ndarray


def _search(shard: Shard, q1: np.ndarray, qm: np.ndarray, radius: float, n: int):
    starts = shard.tree.knn_query(q1, n, max_radius=radius)
    ends = starts if qm is q1 else shard.tree.knn_query(qm, n, max_radius=radius)
    return starts, ends


def _pairs(shard: Shard, starts, ends, clip_len: int, cut: tuple[int, int], settings: QuerySettings, single: bool):
    """Candidate (s, e) rows of one shard: same motion, s before e, length in range."""
    s_rows, s_dist = starts
    e_rows, e_dist = ends
    if single:
        return s_rows, s_rows, s_dist
    out_s, out_e, out_b = [], [], []
    s_motion, e_motion = shard.motion[s_rows], shard.motion[e_rows]
    for mot in np.intersect1d(s_motion, e_motion):
        si, ei = np.flatnonzero(s_motion == mot), np.flatnonzero(e_motion == mot)
        s, e = s_rows[si][:, None], e_rows[ei][None, :]
        length = _stop(shard, e, cut[1]) - _start(shard, s, cut[0])
        ok = ((shard.frame[s] < shard.frame[e])
              & (length * settings.max_stretch >= clip_len) & (length <= clip_len * settings.max_stretch))
        a, b = np.nonzero(ok)
        out_s.append(s_rows[si][a])
        out_e.append(e_rows[ei][b])
        out_b.append(s_dist[si][a] + e_dist[ei][b])
    if not out_s:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    return np.concatenate(out_s), np.concatenate(out_e), np.concatenate(out_b)


def _sample_rows(landmark_frames: np.ndarray, first_row: int, start: int, stop: int, step: int) -> np.ndarray:
    """Rows of the landmarks that stand for frames ``start, start+step, … < stop``."""
    t = np.arange(start, stop, step)
    return first_row + np.searchsorted(landmark_frames, t, side="right") - 1


def clip_sequence(scaled: np.ndarray, frames: np.ndarray, n_frames: int, step: int) -> np.ndarray:
    """The clip as its landmarks expanded by their spans, every ``step``-th frame."""
    return scaled[_sample_rows(frames, 0, 0, n_frames, step)]


def run_query(shards: list[Shard], clip_features: np.ndarray, delta: float, weights: np.ndarray,
              settings: QuerySettings, exclude=None, pool: Parallel | None = None) -> list[Match]:
    """The query path over ``shards`` for a clip's features ``(n_frames, D)``.

    ``exclude(shard_index, motion_rows) -> bool mask`` may drop motions (for
    leave-one-out evaluation)."""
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
    q1, qm = q_scaled[0], (q_scaled[0] if single else q_scaled[-1])
    radius = settings.epsilon + delta
    pool = pool or Parallel(n_jobs=min(settings.jobs, max(1, len(shards))), prefer="threads")

    found = pool(delayed(_search)(sh, q1, qm, radius, settings.n_candidates) for sh in shards) if len(shards) > 1 \
        else [_search(sh, q1, qm, radius, settings.n_candidates) for sh in shards]
    parts = []
    for i, (sh, (starts, ends)) in enumerate(zip(shards, found)):
        s, e, b = _pairs(sh, starts, ends, n, cut, settings, single)
        if exclude is not None and len(s):
            keep = ~exclude(i, sh.motion[s])
            s, e, b = s[keep], e[keep], b[keep]
        parts.append(_Candidates(np.full(len(s), i), s, e, b))
    cands = _Candidates(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("shard", "s", "e", "bound")))
    if len(cands.s) == 0:
        return []
    keep = np.argsort(cands.bound, kind="stable")[: settings.max_candidates]
    cands = _Candidates(cands.shard[keep].astype(np.int64), cands.s[keep], cands.e[keep], cands.bound[keep])

    query_seq = clip_sequence(q_scaled, q_frames, n, settings.step)
    costs = _score(shards, cands, query_seq, cut, settings, pool)
    return _select(shards, cands, costs, cut, settings.k)


def _start(sh: Shard, s, first_span: int):
    """First frame (0-based) of passages starting at landmark row(s) ``s``."""
    return sh.frame[s] + np.maximum(0, sh.span[s] - first_span)


def _stop(sh: Shard, e, last_span: int):
    """Frame after the last one of passages ending at landmark row(s) ``e``."""
    return sh.frame[e] + np.minimum(sh.span[e], last_span)


def _passage(sh: Shard, s: int, e: int, cut: tuple[int, int]) -> tuple[int, int, int, int]:
    """(motion row, first landmark row of the motion, start frame, stop frame)."""
    mot = int(sh.motion[s])
    return mot, int(sh.motions["lm_start"][mot]), int(_start(sh, s, cut[0])), int(_stop(sh, e, cut[1]))


def _score(shards, cands: _Candidates, query_seq: np.ndarray, cut: tuple[int, int], settings: QuerySettings, pool) -> np.ndarray:
    costs = np.empty(len(cands.s))
    for i, sh in enumerate(shards):
        idx = np.flatnonzero(cands.shard == i)
        if not len(idx):
            continue
        rows = []
        for c in idx:
            mot, lm0, start, stop = _passage(sh, cands.s[c], cands.e[c], cut)
            count = int(sh.motions["lm_count"][mot])
            rows.append(_sample_rows(sh.frame[lm0:lm0 + count], lm0, start, stop, settings.step))
        if settings.dtw == "fastdtw":
            costs[idx] = [dtw_fast(query_seq, sh.scaled[r], settings.fastdtw_radius) for r in rows]
            continue
        chunks = np.array_split(np.arange(len(idx)), max(1, min(settings.jobs, len(idx) // 64)))
        results = pool(delayed(_score_chunk)(query_seq, sh.scaled, [rows[j] for j in ch], settings.band)
                       for ch in chunks) if len(chunks) > 1 else [_score_chunk(query_seq, sh.scaled, rows, settings.band)]
        costs[idx] = np.concatenate(results)
    return costs


def _score_chunk(query_seq, frames, rows: list[np.ndarray], band: float) -> np.ndarray:
    offsets = np.concatenate(([0], np.cumsum([len(r) for r in rows])))
    flat = np.concatenate(rows) if rows else np.zeros(0, np.int64)
    return dtw_batch(query_seq, frames, flat, offsets, band)


def _select(shards, cands: _Candidates, costs: np.ndarray, cut: tuple[int, int], k: int) -> list[Match]:
    """The k best passages, no two of a motion overlapping by more than half the shorter."""
    taken: dict[tuple[int, int], list[tuple[int, int]]] = {}
    matches: list[Match] = []
    for c in np.argsort(costs, kind="stable"):
        if not np.isfinite(costs[c]):
            break
        sh = shards[cands.shard[c]]
        mot, _, start, stop = _passage(sh, cands.s[c], cands.e[c], cut)
        key = (int(cands.shard[c]), mot)
        if any(min(stop, b) - max(start, a) > min(stop - start, b - a) / 2 for a, b in taken.get(key, [])):
            continue
        taken.setdefault(key, []).append((start, stop))
        first = int(sh.motions["first_frame"][mot])
        matches.append(Match(
            rank=len(matches) + 1, motion=str(sh.motions["name"][mot]), path=str(sh.motions["path"][mot]),
            start=first + start, end=first + stop - 1, distance=float(costs[c]),
            fps=float(sh.motions["fps"][mot]), motion_id=int(sh.motions["id"][mot]),
        ))
        if len(matches) == k:
            break
    return matches
