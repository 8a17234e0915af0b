"""Query-path settings against recall@10, labelled precision and latency on CMU
(how the defaults were chosen; not part of ``make bench``).

    python -m bench.tune_cmu FEATURE DELTA EPSILON,N_CANDIDATES ...
    e.g. python -m bench.tune_cmu angles28 0.1 0.4,300 0.4,600 0.4,1000

The clips, the recall rule and the precision rule are those of
:mod:`bench.cmu` (30 recall clips, 40 labelled clips).
"""
from __future__ import annotations

import sys
import time

import numpy as np

import smofinder

from .cmu import class_sizes, recall_at, seeded_clips
from .common import DATA, all_features, cmu, scratch, weights


def main(kind: str, delta: float, configs: list[str]) -> None:
    trials = cmu()
    feats, w = all_features(trials, kind), weights(trials[0], kind)
    shards = scratch("bench-tune-")
    index = smofinder.Index.build(DATA / "cmu", shards, jobs=2, feature=kind, delta=delta)
    by_name = {t.name: i for i, t in enumerate(trials)}
    clips, exacts, labelled = seeded_clips(trials, feats, w, kind, 30, 40)
    sizes = class_sizes(trials)
    for config in configs:
        epsilon, n_candidates = float(config.split(",")[0]), int(config.split(",")[1])
        settings = dict(epsilon=epsilon, n_candidates=n_candidates)
        recall, seconds, precision = [], [], []
        for (i, a, b), exact in zip(clips, exacts):
            t0 = time.perf_counter()
            approx = index.query_features(feats[i][a:b], k=10, **settings)
            seconds.append(time.perf_counter() - t0)
            recall.append(recall_at(exact, approx, by_name))
        for i, a, b in labelled:
            n = min(10, sizes[trials[i].label] - 1)
            if n < 1:
                continue
            ranked = [by_name[m.motion] for m in index.query_features(feats[i][a:b], k=40, **settings)]
            others = list(dict.fromkeys(j for j in ranked if j != i))[:n]
            precision.append(sum(trials[j].label == trials[i].label for j in others) / n)
        ms = 1000 * np.array(seconds)
        print(f"{kind} δ {delta} ε {epsilon} n_candidates {n_candidates}: recall {np.mean(recall):.3f}, "
              f"precision {np.mean(precision):.3f}, p50 {np.median(ms):.1f} ms, p95 {np.percentile(ms, 95):.1f} ms",
              flush=True)


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]), sys.argv[3:])
