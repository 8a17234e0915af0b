"""Approximate k nearest passages (SPEC §7, with open-ended anchors).

1. The clip's frames are segmented with the index's δ into landmarks
   ``q_1 … q_m``.
2. Every shard's M-tree is searched for the landmarks within ``ε + δ`` of
   ``q_1`` and of ``q_m``, one shard after another, each within the
   ``n_candidates``-th distance found so far; of each, the nearest over all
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
4. Scoring (``dtw="exact"``, the default): the clip against the motion's
   stored frame samples (every :data:`~smofinder.query.scoring.EVERY`-th: 7.5
   Hz; a shard without samples, older than format 3: against the passage's
   landmarks expanded by their spans, both every ``step`` frames),
   by exact DTW **open at the far end**: from a start anchor, the passage may
   end anywhere that keeps its length within ``max_stretch`` of the clip's;
   the end with the smallest normalized cost is the anchor's passage (for an
   end anchor the same backwards: the best start; the passage found is then
   scored forwards).  Every horizontal and vertical step of the warping path
   costs ``warp_penalty`` more (:attr:`QuerySettings.warp_penalty`; the
   feature's :data:`~smofinder.core.constants.WARP_PENALTIES` by default).  This is the exact reference's DTW (no band, lengths
   bounded by the stretch), run only from the anchors.
   Anchors are scored nearest first, in growing batches in a thread pool;
   once ``k`` results are known, a passage is abandoned as soon as row and
   column lower bounds show it cannot beat the ``k``-th (which changes no
   answer, see :meth:`smofinder.query.dtw.DistanceTable.open_end`).
   ``dtw="banded"`` and ``dtw="fastdtw"`` instead score, from every anchor, the
   passage of the clip's own length, by exact DTW in a slanted Sakoe–Chiba
   band or by FastDTW (the paper's choice).
5. With a second stage the first abandons against its ``k`` + 5-th best
   (:attr:`QuerySettings.shortlist`); its best passages, up to
   :attr:`QuerySettings.rescored` of them, and the clip's own frames when it
   is cut from an indexed motion, are scored again on every stored frame
   sample, at every phase of the clip's sampling (:mod:`smofinder.query.refine`:
   every start near each, exact boundaries and distances; a place
   may give several results; ``refine=False`` skips it, as do shards older
   than format 3).  A landmark longer than the clip's first (last) one
   anchors a passage every quarter of the clip along it too, so that a clip
   that starts in a long held pose finds the passages inside the pose.
6. The ``k`` best, no two of one motion overlapping by more than half of
   the shorter, at most ``per_motion`` of one motion, and none but the
   self-match on the clip's own frames (:mod:`smofinder.query.select`), are
   returned as :class:`Match` es; ``exclude_motion`` leaves the clip's own
   motion out.  Steps 3 and 4 live in :mod:`smofinder.query.scoring`.

Where this departs from SPEC §7 — passages from single anchors with an open
far end instead of pairs of a landmark near ``q_1`` and one near ``q_m``, and
the clip's own frames instead of its landmarks in DTW — it is because that
measured closer to the exact reference (``bench/RESULTS.md``): the pairs rule
cannot reach a passage whose best end is not near ``q_m``.

Motions at other frame rates than the clip's are matched in time, not in
frames: lengths and spans of the clip count in each motion's frames (scaled
by its ``fps`` over the clip's), and ``step`` counts frames at
:data:`REFERENCE_FPS`, so every sequence is sampled at ``120 / step`` Hz
(every ``step · fps / 120``-th frame of a motion at ``fps``; :data:`~smofinder.core.constants.REFERENCE_FPS`).
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from smofinder.core.clock import Clock
from smofinder.core.constants import REFERENCE_FPS
from smofinder.feature.segment import segment
from smofinder.index.shard import Shard
from smofinder.query.scoring import find_anchors, pool_map, score_fixed, score_open_end, scorer
from smofinder.query.refine import Candidate, refine
from smofinder.query.select import Match, Passages, Source, greedy, select
from smofinder.query.settings import DEFAULTS, QuerySettings

__all__ = ["DEFAULTS", "Match", "QuerySettings", "first_stage", "run_query", "second_stage"]


def search(shards: list[Shard], q: np.ndarray, radius: float, n: int) -> list[tuple[np.ndarray, np.ndarray]]:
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


def locate(shards: list[Shard], source: tuple[int, int, int] | None) -> Source | None:
    """The :class:`Source` of a clip cut from frames ``start..end`` (file
    numbers) of indexed motion ``motion_id``, or ``None`` if it is not indexed here."""
    if source is None:
        return None
    motion_id, start, end = source
    for i, sh in enumerate(shards):
        rows = np.flatnonzero(sh.motions["id"] == motion_id)
        if rows.size:
            first = int(sh.motions["first_frame"][rows[0]])
            return Source(i, int(rows[0]), start - first, end - first + 1)
    return None


def run_query(shards: list[Shard], clip_features: np.ndarray, delta: float, weights: np.ndarray,
              settings: QuerySettings, exclude=None, pool=None,
              timings: dict | None = None, clip_fps: float = REFERENCE_FPS,
              source: tuple[int, int, int] | None = None, exclude_motion: bool = False,
              first=None, refiner=None) -> list[Match]:
    """The query path over ``shards`` for a clip's features ``(n_frames, D)``
    at ``clip_fps`` frames per second.

    ``source`` ``(motion_id, start, end)`` says where the clip was cut from
    (file frame numbers, 1-based, inclusive) when it is an indexed motion's:
    then no result but the self-match overlaps those frames, and
    ``exclude_motion`` drops that motion from the results.

    ``exclude(shard_index, motion_rows) -> bool mask`` may drop motions (for
    leave-one-out evaluation); ``pool`` runs the shard searches and the DTW
    batches (threads: the compiled kernels release the GIL) of an index of
    several shards; ``timings``, if
    given, receives the seconds spent in ``search`` (clip landmarks and the
    M-trees), ``candidates`` (anchors and distance tables) and ``dtw``
    (scoring and selection).

    ``first`` (default :func:`first_stage`, same arguments) and ``refiner``
    (:func:`second_stage`'s) run the stages elsewhere: on the resident shards
    of a Dask cluster (:mod:`smofinder.pipeline.resident`)."""
    if settings.warp_penalty is None:
        raise ValueError("run_query needs settings.warp_penalty (the feature's: smofinder.feature.kinds.default_warp_penalty)")
    clock = Clock(timings)
    if len(shards) < 2:  # one shard's work split over threads costs more than it gains: 56 -> 47 ms on CMU
        pool = None
    clip_features = np.asarray(clip_features, dtype=np.float64)
    if len(clip_features) == 0:
        raise ValueError("the clip has no frames")
    clip_scaled = clip_features * np.sqrt(weights)
    second = settings.refine and any(sh.samples is not None for sh in shards)
    own = locate(shards, source)
    # with a second stage the first abandons against its k + 5-th best (QuerySettings.shortlist) and the
    # second takes up to QuerySettings.rescored of what it scored; the rule of the clip's own frames
    # waits: the passage nearest the clip may not be the first stage's cheapest on them
    anchors = (first or first_stage)(shards, clip_features, delta, weights, settings,
                                     settings.shortlist if second else settings.k, clip_fps, pool, clock, exclude,
                                     own if exclude_motion else None, None if second or exclude_motion else own)
    if exclude_motion:
        own = None
    if not second:
        matches = select(shards, anchors, settings.k, settings.per_motion, own)
        clock.lap("dtw")
        return matches
    return second_stage(shards, anchors, clip_scaled, clip_fps, settings, pool, clock, own, refiner)


def clip_landmarks(clip_features: np.ndarray, delta: float, weights: np.ndarray,
                   settings: QuerySettings) -> tuple[list[np.ndarray], tuple[int, int], bool, float]:
    """Step 1's query points: the clip's first and last landmark scaled by
    ``sqrt(weights)`` (one if the clip is one landmark), how much of their spans a
    passage may cover (``cut``, see 3.), whether it is one landmark, and the search radius ``ε + δ``."""
    q_frames, q_spans = segment(clip_features, weights, delta)
    q_scaled = clip_features[q_frames] * np.sqrt(weights)
    single = len(q_frames) == 1
    points = [q_scaled[0]] if single else [q_scaled[0], q_scaled[-1]]
    return points, (int(q_spans[0]), int(q_spans[-1])), single, settings.epsilon + delta


def first_stage(shards: list[Shard], clip_features: np.ndarray, delta: float, weights: np.ndarray,
                settings: QuerySettings, keep: int, clip_fps: float, pool, clock: Clock, exclude=None,
                left_out: Source | None = None, held: Source | None = None) -> list:
    """Steps 1–4 for ``keep`` passages: the clip's landmarks, the shard
    searches, the anchors of each shard (less those ``exclude`` drops and
    those of motion ``left_out``), each scored (``held``: the clip's own
    frames, for the rule that only one result overlaps them).  Returns each
    shard's scored :class:`~smofinder.query.scoring.Anchors`."""
    n = len(clip_features)
    sqrt_w = np.sqrt(weights)
    points, cut, single, radius = clip_landmarks(clip_features, delta, weights, settings)
    near = pool_map(pool, lambda q: search(shards, q, radius, settings.anchors), points)
    if single:  # one landmark: start anchors only
        near.append([(rows[:0], dist[:0]) for rows, dist in near[0]])
    clock.lap("search")
    anchors = []
    for i, (sh, f) in enumerate(zip(shards, zip(*near))):
        a = find_anchors(sh, f, cut, single, settings, clip_fps, n)
        if exclude is not None and len(a.motion):
            a = a.take(~exclude(i, a.motion))
        if left_out is not None and left_out.shard == i:
            a = a.take(a.motion != left_out.motion)
        anchors.append(a)
    clip_scaled = clip_features * sqrt_w
    if settings.dtw == "exact":
        scorers = pool_map(pool, lambda ia: scorer(shards[ia[0]], ia[1], clip_scaled, clip_fps, settings)
                           if len(ia[1].motion) else None, list(enumerate(anchors)))
        clock.lap("candidates")
        score_open_end(anchors, scorers, replace(settings, k=keep), pool, held)
    else:
        clock.lap("candidates")
        for sh, a in zip(shards, anchors):
            score_fixed(sh, a, clip_scaled, clip_fps, settings, pool)
    return anchors


def second_stage(shards: list[Shard], anchors: list, clip_scaled: np.ndarray, clip_fps: float,
                 settings: QuerySettings, pool, clock: Clock, own: Source | None, refiner=None) -> list[Match]:
    """Steps 5 and 6: the first stage's best passages (``anchors`` scored for
    :attr:`QuerySettings.rescored`), and the clip's own frames ``own``, scored
    again on the shards' frame samples, and the ``k`` best of those; more of
    the first stage's are scored while passages that became one leave fewer than ``k``.
    ``refiner(candidates, clip_scaled, clip_fps, settings, own)`` does the scoring (default:
    :func:`~smofinder.query.refine.refine` here; resident shards on Dask: on their workers)."""
    if refiner is None:
        run = lambda fn, xs: pool_map(pool, fn, xs)  # noqa: E731
        refiner = lambda cs, *rest: refine(shards, cs, *rest[:3], run, rest[3])  # noqa: E731
    rescored = settings.rescored
    ranked = [Candidate(i, int(anchors[i].motion[r]), int(anchors[i].start[r]), int(anchors[i].stop[r]), cost)
              for i, r, cost in greedy(anchors, 4 * rescored, per_motion=settings.per_motion)]
    shortlist = ranked[:rescored]
    if own is not None:  # the clip's own frames, when it was cut from an indexed motion: its passage for sure
        shortlist.append(Candidate(own.shard, own.motion, own.start, own.stop, np.inf))
    clock.lap("dtw")
    refined, done = refiner(shortlist, clip_scaled, clip_fps, settings, own), rescored
    while True:
        matches = select(shards, [_passages(refined, i) for i in range(len(shards))], settings.k, settings.per_motion, own)
        if len(matches) == settings.k or done >= len(ranked):  # passages that became one: refine the next ones
            break
        refined += refiner(ranked[done:done + rescored], clip_scaled, clip_fps, settings, own)
        done += rescored
    clock.lap("refine")
    return matches


def _passages(candidates: list[Candidate], shard: int) -> Passages:
    """The candidates of one shard as :class:`Passages`."""
    mine = [c for c in candidates if c.shard == shard]
    return Passages(*(np.array([getattr(c, f) for c in mine], dtype=np.float64 if f == "cost" else np.int64)
                      for f in ("motion", "start", "stop", "cost")))
