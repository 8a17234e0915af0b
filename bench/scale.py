"""Scale (issue 10, item 9): query latency and memory on an index of 2.5M landmarks.

The index is grown as in ``bench.index_search`` (time-warped copies of the
CMU motions' landmark sequences, per-landmark noise and a per-copy style
offset), written as real shards of the default size (250k landmarks) with their M-trees and a
manifest, and opened with :func:`smofinder.open_index`.  Queries are the 50
CMU clips of ``bench.cmu`` (1–4 s, seed 1), as features.  The exact
reference is not run on the grown library (it has no frames, only
landmarks): its time is *extrapolated* from its measured cost per motion
sample on the real CMU set, times the grown library's frame count / 4.
"""
from __future__ import annotations

import resource
import time

import numpy as np

import smofinder
from smofinder.query.reference import FrameLibrary, reference_search
from smofinder.core.constants import DEFAULT_FPS, DEFAULT_SHARD_LANDMARKS
from smofinder.feature.kinds import default_warp_penalty
from smofinder.index.shard import MotionRecord
from smofinder.pipeline.lifecycle import build_from_records

from .cmu import _clips
from .common import DATA, Timer, all_features, append_results, cmu, scratch, warped_copy, weights

SHARD = DEFAULT_SHARD_LANDMARKS  # the default: the grown index is what a user would build


def _grown_records(index, size: int, seed: int = 1) -> list[MotionRecord]:
    """Motions of grown landmarks (unscaled features), about ``size`` landmarks in all."""
    rng = np.random.default_rng(seed)
    motions = [(sh.features[a:a + n].astype(np.float64), sh.span[a:a + n])
               for sh in index.shards for a, n in zip(sh.motions["lm_start"], sh.motions["lm_count"])]
    spread = np.concatenate([m for m, _ in motions]).std(axis=0)
    records, total = [], 0
    while total < size:
        feats, spans = motions[rng.integers(len(motions))]
        warped, t, factor = warped_copy(rng, feats, spread)
        span = np.maximum(1, np.rint(spans[np.rint(t).astype(int)] * factor)).astype(np.int64)
        frames = np.concatenate(([0], np.cumsum(span)[:-1]))
        records.append(MotionRecord(f"grown_{len(records)}", f"/grown/{len(records):07d}.amc", "", "", int(span.sum()), 1,
                                    DEFAULT_FPS, warped.astype(np.float32), frames, span))
        total += len(warped)
    return records


def run(quick: bool = False) -> None:
    size = 250_000 if quick else 2_500_000
    trials = cmu()
    base = scratch("bench-scale-base-")
    real = smofinder.Index.build(DATA / "cmu", base, jobs=2)
    records = _grown_records(real, size)
    shards = scratch("bench-scale-")
    t0 = time.perf_counter()
    build_from_records(records, shards, real.shards[0].spec, shard_landmarks=SHARD)
    build = time.perf_counter() - t0
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    index = smofinder.Index.open(shards)
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    kind = real.feature
    feats = all_features(trials, kind)
    clips = _clips(trials, feats, 12 if quick else 50, (1, 4), seed=1, labelled=False)
    index.query_features(feats[clips[0][0]][clips[0][1]:clips[0][2]])
    times, phases = [], []
    for i, a, b in clips:
        timings: dict = {}
        with Timer() as t:
            index.query_features(feats[i][a:b], k=10, timings=timings)
        times.append(t.seconds)
        phases.append([timings.get(p, 0.0) for p in ("search", "candidates", "dtw")])
    # the exact reference's cost per motion sample, measured on the real set
    w = weights(trials[0], kind)
    library = FrameLibrary.from_features([t.name for t in trials], feats, w)
    with Timer() as t:
        for i, a, b in clips[:10]:
            reference_search(library, feats[i][a:b], w, k=10, warp_penalty=default_warp_penalty(kind))
    per_sample = t.seconds / 10 / len(library.samples)
    grown_samples = sum(r.n_frames for r in records) / 4
    ms = 1000 * np.array(times)
    stats = index.stats()
    ref_ms = 1000 * per_sample * grown_samples
    body = (__doc__.split("\n\n", 1)[1].strip() + "\n\n"
            f"Grown index: {stats['landmarks']:,} landmarks in {stats['shards']} shards ({stats['bytes'] / 1e6:.0f} MB), "
            f"written in {build:.0f} s; peak RSS {rss0:.0f} MB before opening, {rss1:.0f} MB after.\n\n"
            f"Query path, warm: p50 **{np.median(ms):.1f} ms**, p95 {np.percentile(ms, 95):.1f} ms; phases (median ms): "
            f"search {1000 * np.median([p[0] for p in phases]):.1f}, candidates {1000 * np.median([p[1] for p in phases]):.1f}, "
            f"DTW {1000 * np.median([p[2] for p in phases]):.1f}.\n\n"
            f"Exact reference, extrapolated: {per_sample * 1e6:.2f} µs per motion sample (measured on CMU) × "
            f"{grown_samples:,.0f} samples = {ref_ms / 1000:.0f} s per query, **{ref_ms / np.median(ms):.0f}×** the query path's p50.")
    append_results(f"Scale: {stats['landmarks']:,} landmarks", body, quick)
    index.close()
    real.close()


if __name__ == "__main__":
    import sys
    run(quick="--quick" in sys.argv)
