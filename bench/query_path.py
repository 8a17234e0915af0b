"""The query path on CMU + HDM05 (issue 30): warm CPU time beside recall@10
against the exact reference, per data set.

Library: every CMU trial and HDM05 clip in one index (default feature).
Clips: 20 of CMU and 20 of HDM05, 1–4 s (seed 1; an HDM05 clip shorter than
the length drawn is taken whole), queried with ``query_features`` (no
``source``: the clip's own passage must be found by the search itself), and
10 held-out CMU clips (seed 3) queried with their motion left out
(``exclude``), against the reference without that motion.  A result is
found when it overlaps an exact one of the same motion by at least half of
the shorter (:func:`bench.cmu.recall_at`).  Times are CPU seconds
(``time.process_time``, all threads) of the warm query, the median over the
clips, each clip run ``REPEAT`` times (the best taken).  ``own`` counts the
clips whose own passage (overlapping the clip by half) is among the results.
"""
from __future__ import annotations

import pickle
import time
from contextlib import contextmanager, nullcontext
from functools import partial
from pathlib import Path

import numpy as np

import smofinder
from smofinder.core.constants import DEFAULT_FEATURE
from smofinder.feature.kinds import default_warp_penalty
from smofinder.query.reference import FrameLibrary, reference_search

from .cmu import recall_at
from .common import DATA, all_features, append_results, cmu, hdm05, scratch, table, weights

REPEAT = 3


def library():
    """Trials (CMU then HDM05), their features, the weights and an opened index of them all."""
    kind = DEFAULT_FEATURE
    trials = cmu() + hdm05()
    feats = all_features(trials, kind)
    shards = scratch("bench-qp-")
    smofinder.ingest([DATA / "cmu", DATA / "hdm05"], shards, jobs=2)
    return trials, feats, weights(trials[0], kind), smofinder.open_index(shards)


def clips(trials, feats, n_cmu: int = 20, n_hdm: int = 20, n_held: int = 10):
    """``(set, trial, start, stop)`` of the bench's clips."""
    out = []
    for name, n, seed, pick in (("CMU", n_cmu, 1, lambda t: "HDM" not in t.name),
                                ("HDM05", n_hdm, 1, lambda t: "HDM" in t.name),
                                ("held-out CMU", n_held, 3, lambda t: "HDM" not in t.name)):
        rng = np.random.default_rng(seed)
        pool = [i for i, t in enumerate(trials) if pick(t) and len(feats[i]) >= 120]
        for _ in range(n):
            i = int(rng.choice(pool))
            length = min(len(feats[i]), int(rng.integers(120, 481)))
            start = int(rng.integers(0, len(feats[i]) - length + 1))
            out.append((name, i, start, start + length))
    return out


def exact_results(trials, feats, w, cs, cache: Path | None = None):
    """The reference's top 10 of each clip (cached in ``cache`` if given: it takes a while)."""
    if cache is not None and cache.exists():
        return pickle.loads(cache.read_bytes())
    lib = FrameLibrary.from_features([t.name for t in trials], feats, w)
    pen = default_warp_penalty(DEFAULT_FEATURE)
    out = [reference_search(lib, feats[i][a:b], w, k=10, warp_penalty=pen, exclude={i} if name.startswith("held") else None)
           for name, i, a, b in cs]
    if cache is not None:
        cache.write_bytes(pickle.dumps(out))
    return out


def measure(index, trials, feats, cs, exacts, **settings):
    """Per clip: (set, recall, CPU ms, own passage found, results)."""
    by_name = {t.name: i for i, t in enumerate(trials)}
    rows = []
    for (name, i, a, b), exact in zip(cs, exacts):
        held = name.startswith("held")
        kw = dict(settings)
        if held:
            kw["exclude"] = lambda shard, motions, sh=index.shards, n=trials[i].name: np.array(
                [str(x) == n for x in sh[shard].motions["name"][motions]], bool)
        best = np.inf
        for _ in range(REPEAT):
            t0 = time.process_time()
            approx = index.query_features(feats[i][a:b], k=10, **kw)
            best = min(best, time.process_time() - t0)
        own = held or any(by_name[m.motion] == i and min(m.end, b) - max(m.start - 1, a) >= (b - a) / 2 for m in approx)
        rows.append((name, recall_at(exact, approx, by_name), 1000 * best, own, approx))
    return rows


def summary(rows) -> list[list]:
    out = []
    for name in ("CMU", "HDM05", "held-out CMU", "all"):
        mine = [r for r in rows if name == "all" or r[0] == name]
        if mine:
            out.append([name, len(mine), float(np.mean([r[1] for r in mine])),
                        f"{np.median([r[2] for r in mine]):.1f}", f"{sum(r[3] for r in mine)}/{len(mine)}"])
    return out


@contextmanager
def first_stage_on_landmarks():
    """The query path as it was before 2026-12-25, for the comparison below: the
    first stage scored on the landmarks (what a shard without frame samples
    still does), with the second stage's starts within twice the clip's
    length that was chosen for it (``refine.PAD`` 2.0)."""
    from smofinder.query import coordinator, refine
    from smofinder.query.scoring import scorer

    saved = coordinator.scorer, refine.PAD
    coordinator.scorer, refine.PAD = partial(scorer, on_samples=False), 2.0
    try:
        yield
    finally:
        coordinator.scorer, refine.PAD = saved


def interleaved(index, feats, cs, trials) -> tuple[list[float], list[float]]:
    """Warm CPU ms of each clip with the first stage on the samples and on the
    landmarks, the two in turn ``REPEAT + 1`` times a clip (the best of each)."""
    mine, theirs = [], []
    for name, i, a, b in cs:
        kw = {}
        if name.startswith("held"):
            kw["exclude"] = lambda shard, motions, sh=index.shards, n=trials[i].name: np.array(
                [str(x) == n for x in sh[shard].motions["name"][motions]], bool)
        best = [np.inf, np.inf]
        for _ in range(REPEAT + 1):
            for way in (0, 1):
                with first_stage_on_landmarks() if way else nullcontext():
                    t0 = time.process_time()
                    index.query_features(feats[i][a:b], k=10, **kw)
                    best[way] = min(best[way], time.process_time() - t0)
        mine.append(1000 * best[0])
        theirs.append(1000 * best[1])
    return mine, theirs


def run(quick: bool = False) -> None:
    trials, feats, w, index = library()
    cs = clips(trials, feats, *((6, 6, 3) if quick else (20, 20, 10)))
    exacts = exact_results(trials, feats, w, cs)
    t0 = time.process_time()
    index.query_features(feats[cs[0][1]][cs[0][2]:cs[0][3]])  # warm-up (compiles, first read of the samples)
    first = time.process_time() - t0
    rows = measure(index, trials, feats, cs, exacts)
    with first_stage_on_landmarks():
        before = measure(index, trials, feats, cs, exacts)
    mine, theirs = interleaved(index, feats, cs, trials)
    recall = [f"{r[2]:.3f}" for r in summary(rows)]
    recall_before = [f"{r[2]:.3f}" for r in summary(before)]
    body = (__doc__.split("\n\n", 1)[1].strip() + "\n\n"
            f"Index: {index.stats()['motions']} motions, {index.stats()['landmarks']} landmarks; first query "
            f"{first:.1f} s CPU (compiling).\n\n"
            + table(["clips", "n", "recall@10", "warm CPU ms p50", "own passage found"], summary(rows))
            + "\n\nThe first stage on the frame samples against the same on the landmarks "
              "(:func:`first_stage_on_landmarks`, as before 2026-12-25), the two in turn on each clip "
              f"in this process: warm CPU p50 **{np.median(mine):.2f} ms** against {np.median(theirs):.2f} ms "
              f"({np.median(mine) / np.median(theirs):.2f}x; per clip, median "
              f"{np.median(np.array(mine) / np.array(theirs)):.2f}x); recall@10 (CMU, HDM05, held-out, all) "
              f"{', '.join(recall)} against {', '.join(recall_before)}.")
    append_results("Query path: recall and speed, CMU + HDM05", body, quick)
    index.close()


if __name__ == "__main__":
    import sys
    run(quick="--quick" in sys.argv)
