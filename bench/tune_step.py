"""The first stage's sampling step against quality and speed on both sets
(how the default ``step`` was chosen; not part of ``make bench``).

    python -m bench.tune_step cmu|hdm05|both STEP ...
    e.g. python -m bench.tune_step both 4 6 8
    python -m bench.tune_step costs 4 6   # the second stage's costs of the same passages, step 6 against 4

CMU: the clips and rules of :mod:`bench.cmu` (recall@10 against the exact
reference and self-match on 50 clips of 1–4 s, labelled precision and P@5 on
60 of 2–4 s); HDM05: the leave-one-out of :mod:`bench.quality_hdm05` (288
queries, k = 60), with the kick class's mAP.
"""
from __future__ import annotations

import sys
import time

import numpy as np

import smofinder
from smofinder.core.constants import DEFAULT_FEATURE
from smofinder.feature.kinds import default_delta

from .cmu import _clips, class_sizes, recall_at, seeded_clips
from .common import DATA, all_features, cmu, hdm05, scratch, weights
from .quality_hdm05 import evaluate, query_path


def hdm05_rows(steps: list[int]) -> None:
    clips = hdm05()
    feats = all_features(clips, DEFAULT_FEATURE)
    for step in steps:
        rank, _ = query_path(clips, feats, DEFAULT_FEATURE, default_delta(DEFAULT_FEATURE), step=step)
        for cross in (False, True):
            t = time.perf_counter()
            r = evaluate(rank, clips, range(len(clips)), cross)
            ms = 1000 * (time.perf_counter() - t) / len(clips)
            p1, p5, p10, mean_ap = r["overall"]
            kick = r["per_class"]["kickLFront1Reps"][3]
            print(f"HDM05 step {step} {'cross-actor' if cross else 'all'}: P@1 {p1:.3f} P@5 {p5:.3f} P@10 {p10:.3f} "
                  f"mAP {mean_ap:.3f} kick mAP {kick:.3f}, {ms:.0f} ms a query", flush=True)


def cmu_rows(steps: list[int]) -> None:
    trials = cmu()
    feats, w = all_features(trials, DEFAULT_FEATURE), weights(trials[0], DEFAULT_FEATURE)
    shards = scratch("bench-step-")
    index = smofinder.Index.build(DATA / "cmu", shards, jobs=2)
    by_name = {t.name: i for i, t in enumerate(trials)}
    ids = {m["name"]: m["id"] for m in index.motions()}
    clips, exacts, labelled = seeded_clips(trials, feats, w, DEFAULT_FEATURE, 50, 60)
    sizes = class_sizes(trials)
    for step in steps:
        index.query_features(feats[clips[0][0]][clips[0][1]:clips[0][2]], step=step)  # warm-up
        recall, ms, own = [], [], []
        for (i, a, b), exact in zip(clips, exacts):
            t = time.perf_counter()
            approx = index.query_features(feats[i][a:b], k=10, step=step)
            ms.append(1000 * (time.perf_counter() - t))
            recall.append(recall_at(exact, approx, by_name))
            top = index.query_features(feats[i][a:b], k=10, source=(ids[trials[i].name], a + 1, b), step=step)[0]
            shared = max(0, min(top.end, b) - max(top.start, a + 1) + 1)
            own.append((top.motion == trials[i].name, shared / (b - a) >= 0.9, abs(top.start - (a + 1)), abs(top.end - b),
                        top.distance))
        precision: dict[bool, list[float]] = {False: [], True: []}
        p5 = []
        for i, a, b in labelled:
            label = trials[i].label
            if sizes[label] < 2:
                continue
            ranked = [by_name[m.motion] for m in index.query_features(feats[i][a:b], k=40, step=step)]
            for cross in (False, True):
                pool = [j for j, t in enumerate(trials) if j != i and t.label and (not cross or t.actor != trials[i].actor)]
                n = min(10, sum(trials[j].label == label for j in pool))
                if n < 1:
                    continue
                others = [j for j in dict.fromkeys(ranked) if j != i and (not cross or trials[j].actor != trials[i].actor)][:n]
                precision[cross].append(sum(trials[j].label == label for j in others) / n)
            listed = index.query_features(feats[i][a:b], k=5, source=(ids[trials[i].name], a + 1, b), step=step)
            p5.append(sum(by_name[m.motion] != i and trials[by_name[m.motion]].label == label for m in listed) / 5)
        f = np.array(own, dtype=float)
        print(f"CMU step {step}: recall@10 {np.mean(recall):.3f}, precision {np.mean(precision[False]):.3f} "
              f"(cross-subject {np.mean(precision[True]):.3f}), P@5 {np.mean(p5):.3f}; self-match: own motion first "
              f"{f[:, 0].mean():.2f}, overlap >= 90 % {f[:, 1].mean():.2f}, start/end error p90 "
              f"{np.percentile(f[:, 2], 90):.0f}/{np.percentile(f[:, 3], 90):.0f}, distance max {f[:, 4].max():.5f}; "
              f"warm p50 {np.median(ms):.1f} ms", flush=True)


def cost_rows(steps: list[int]) -> None:
    """Of the results both steps return on CMU's 110 bench clips (the same motion, overlapping by
    half), how often the second step's (refined) distance is the same, higher or lower."""
    trials = cmu()
    feats = all_features(trials, DEFAULT_FEATURE)
    shards = scratch("bench-step-")
    index = smofinder.Index.build(DATA / "cmu", shards, jobs=2)
    clips = _clips(trials, feats, 50, (1, 4), seed=1, labelled=False) + _clips(trials, feats, 60, (2, 4), seed=2, labelled=True)
    diffs = []
    for i, a, b in clips:
        first = {m.motion: m for m in index.query_features(feats[i][a:b], k=10, step=steps[0])}
        for m in index.query_features(feats[i][a:b], k=10, step=steps[1]):
            o = first.get(m.motion)
            if o is not None and min(o.end, m.end) - max(o.start, m.start) >= 0.5 * min(o.n_frames, m.n_frames):
                diffs.append(m.distance - o.distance)
    d = np.array(diffs)
    print(f"CMU, step {steps[1]} against {steps[0]}, {len(d)} passages both return: the same distance {np.sum(np.abs(d) <= 1e-9)}, "
          f"higher {np.sum(d > 1e-9)}, lower {np.sum(d < -1e-9)}; mean difference {d.mean():+.5f}, "
          f"largest {d.max():+.4f} / {d.min():+.4f}", flush=True)


if __name__ == "__main__":
    which, steps = sys.argv[1], [int(x) for x in sys.argv[2:]]
    if which in ("cmu", "both"):
        cmu_rows(steps)
    if which in ("hdm05", "both"):
        hdm05_rows(steps)
    if which == "costs":
        cost_rows(steps)
