"""CMU: labelled-clip quality, approximation recall and query speed (issue 10, items 2–4).

* Quality: 2–4 s clips (seeded) of labelled trials; precision over the first
  ``N`` distinct *other* trials returned, ``N = min(10, class size − 1)``.
* Approximation: 50 seeded clips of 1–4 s; recall@10 of the default query
  path against the exact reference's top 10 (a result is found when it
  overlaps an exact result of the same motion by at least half of the
  shorter of the two).
* Speed: the same 50 clips; warm latency (index open, one warm-up query)
  split into landmark search, candidate generation and DTW; cold latency
  (a new :class:`Index` per query: manifest and shards read, OS file cache
  warm); the exact reference's latency; their ratio.
"""
from __future__ import annotations

import tempfile

import numpy as np

import smofinder
from smofinder.query.reference import FrameLibrary, reference_search
from smofinder.query.select import overlap_excess

from .common import DATA, Timer, all_features, append_results, cmu, table, weights


def _clips(trials, feats, n: int, seconds: tuple[float, float], seed: int, labelled: bool):
    rng = np.random.default_rng(seed)
    pool = [i for i, t in enumerate(trials) if (t.label is not None or not labelled)
            and len(feats[i]) > seconds[1] * 120]
    out = []
    for _ in range(n):
        i = int(rng.choice(pool))
        length = int(rng.integers(seconds[0] * 120, seconds[1] * 120 + 1))
        start = int(rng.integers(0, len(feats[i]) - length + 1))
        out.append((i, start, start + length))
    return out


def _overlap(a: tuple[int, int], b: tuple[int, int]) -> bool:
    """Whether two passages share at least half of the shorter (an approximate result 'finds' an exact one)."""
    return overlap_excess(a, b) >= 0


def run(quick: bool = False) -> None:
    trials = cmu()
    kind = "angles28"
    feats = all_features(trials, kind)
    w = weights(trials[0], kind)
    shards = tempfile.mkdtemp(prefix="bench-cmu-")
    report = smofinder.build_index(DATA / "cmu", shards, jobs=2)
    index = smofinder.open_index(shards)
    by_name = {t.name: i for i, t in enumerate(trials)}
    library = FrameLibrary.from_features([t.name for t in trials], feats, w)

    # --- approximation and speed ----------------------------------------------------------
    clips = _clips(trials, feats, 12 if quick else 50, (1, 4), seed=1, labelled=False)
    index.query_features(feats[clips[0][0]][clips[0][1]:clips[0][2]])  # warm-up (compiles, pools)
    warm, phases, ref_times, recalls = [], [], [], []
    for i, a, b in clips:
        clip = feats[i][a:b]
        timings: dict = {}
        with Timer() as t:
            approx = index.query_features(clip, k=10, timings=timings)
        warm.append(t.seconds)
        phases.append([timings.get(p, 0.0) for p in ("search", "candidates", "dtw")])
        with Timer() as t:
            exact = reference_search(library, clip, w, k=10)
        ref_times.append(t.seconds)
        found = [m for m in exact if any(by_name[x.motion] == m.motion and _overlap((x.start - 1, x.end), (m.start, m.stop))
                                         for x in approx)]
        recalls.append(len(found) / max(1, len(exact)))
    cold = []
    for i, a, b in clips[:10]:
        with Timer() as t:
            fresh = smofinder.open_index(shards, jobs=2)
            fresh.query_features(feats[i][a:b], k=10)
        fresh.close()
        cold.append(t.seconds)
    warm_ms, cold_ms, ref_ms = (1000 * np.array(x) for x in (warm, cold, ref_times))
    phase_ms = 1000 * np.median(np.array(phases), axis=0)
    speed = table(["path", "p50 ms", "p95 ms"], [
        ["query path, warm", float(np.median(warm_ms)), float(np.percentile(warm_ms, 95))],
        ["query path, cold (open + query)", float(np.median(cold_ms)), float(np.percentile(cold_ms, 95))],
        ["exact reference", float(np.median(ref_ms)), float(np.percentile(ref_ms, 95))],
    ])

    # --- labelled quality, both features --------------------------------------------------
    sizes: dict[str, int] = {}
    for t in trials:
        if t.label:
            sizes[t.label] = sizes.get(t.label, 0) + 1
    precision: dict[str, list[float]] = {}
    for kind_q in ("angles28", "posH93"):
        feats_q = feats if kind_q == kind else all_features(trials, kind_q)
        w_q = weights(trials[0], kind_q)
        lib_q = library if kind_q == kind else FrameLibrary.from_features([t.name for t in trials], feats_q, w_q)
        if kind_q == kind:
            index_q = index
        else:
            shards_q = tempfile.mkdtemp(prefix="bench-cmu-")
            smofinder.build_index(DATA / "cmu", shards_q, jobs=2, feature=kind_q)
            index_q = smofinder.open_index(shards_q)
        for i, a, b in _clips(trials, feats, 20 if quick else 60, (2, 4), seed=2, labelled=True):
            label, n = trials[i].label, min(10, sizes[trials[i].label] - 1)
            if n < 1:
                continue
            clip = feats_q[i][a:b]
            approx = [by_name[m.motion] for m in index_q.query_features(clip, k=40)]
            exact = [m.motion for m in reference_search(lib_q, clip, w_q, k=40)]
            for name, ranked in ((f"query path, {kind_q}", approx), (f"exact reference, {kind_q}", exact)):
                others = list(dict.fromkeys(j for j in ranked if j != i))[:n]
                precision.setdefault(name, []).append(sum(trials[j].label == label for j in others) / n)
    quality = table(["method", "precision"], [[k, float(np.mean(v))] for k, v in precision.items()])
    stats = index.stats()
    body = (f"Index: {stats['motions']} motions, {stats['landmarks']} landmarks, feature {kind}, δ {stats['delta']}; "
            f"{len(clips)} clips of 1–4 s (seed 1).\n\n"
            f"Recall@10 of the query path against the exact reference: **{np.mean(recalls):.3f}** "
            f"(min {np.min(recalls):.2f}).\n\n{speed}\n\n"
            f"Warm query phases (median ms): landmark search {phase_ms[0]:.1f}, candidates {phase_ms[1]:.1f}, "
            f"DTW and selection {phase_ms[2]:.1f}. Exact reference / query path (p50): "
            f"**{np.median(ref_ms) / np.median(warm_ms):.0f}×**.\n\n"
            f"Labelled clips (2–4 s, seed 2, {len(next(iter(precision.values())))} clips): precision over the "
            f"distinct other trials returned (the first min(10, class size − 1)):\n\n{quality}\n\n"
            f"Index build: {report.seconds:.1f} s.")
    append_results("CMU: quality, approximation, speed", body, quick)
    index.close()


if __name__ == "__main__":
    import sys
    run(quick="--quick" in sys.argv)
