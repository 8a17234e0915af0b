"""Retrieval quality on HDM05 (SPEC §9): leave-one-out over the 288 cut clips.

Each clip, whole, is the query; its own clip is excluded from the results (and
for the cross-actor figures, every clip of its actor).  A result is relevant
when its clip has the query's class.  Results are ranked by distance and
reduced to distinct clips; P@k counts relevant clips among the first k, AP
averages the precision at each relevant clip over the class size − 1 (a
relevant clip not returned counts as missed).

Methods: the default query path over an index of the clips (with FastDTW
scoring too, on every 24th query, except in the quick run); the exact
subsequence reference of SPEC §7 (``smofinder.query.reference``); and exact
whole-clip DTW (every 4th frame, slanted 25 % band: the setting of the
figures quoted in SPEC §3b).
"""
from __future__ import annotations

from collections import defaultdict

import numpy as np

import smofinder
from smofinder.core.constants import DEFAULT_FEATURE, FEATURE_KINDS
from smofinder.query.dtw import dtw_batch
from smofinder.feature.kinds import default_delta, default_warp_penalty
from smofinder.query.reference import FrameLibrary, reference_search

from .common import DATA, Timer, all_features, append_results, hdm05, scratch, table, weights

K = 60  # results asked for: more than the largest class (52 squats)


def metrics(ranked: list[int], labels: list[str], query: int, candidates: set[int]) -> tuple[float, float, float, float]:
    """P@1, P@5, P@10 and AP of one query's ranked distinct clips."""
    relevant = {i for i in candidates if labels[i] == labels[query]}
    hits = [labels[i] == labels[query] for i in ranked]
    p = [sum(hits[:k]) / k for k in (1, 5, 10)]
    ap, found = 0.0, 0
    for rank, hit in enumerate(hits, 1):
        if hit:
            found += 1
            ap += found / rank
    return (*p, ap / max(1, len(relevant)))


def _distinct(order: list[int]) -> list[int]:
    seen, out = set(), []
    for i in order:
        if i not in seen:
            seen.add(i)
            out.append(i)
    return out


def evaluate(rank_fn, clips, queries, cross_actor: bool) -> dict:
    labels = [c.label for c in clips]
    per_class = defaultdict(list)
    for q in queries:
        excluded = {i for i, c in enumerate(clips) if i == q or (cross_actor and c.actor == clips[q].actor)}
        ranked = [i for i in _distinct(rank_fn(q, excluded)) if i not in excluded]
        per_class[labels[q]].append(metrics(ranked, labels, q, set(range(len(clips))) - excluded))
    allm = np.array([m for ms in per_class.values() for m in ms])
    return {"overall": allm.mean(0), "per_class": {c: np.array(ms).mean(0) for c, ms in sorted(per_class.items())}}


def query_path(clips, feats, kind: str, delta: float, **settings):
    """rank_fn of the default query path over an index of all clips."""
    tmp = scratch("bench-hdm05-")
    index = smofinder.Index.build(DATA / "hdm05", tmp, feature=kind, delta=delta, jobs=2)
    by_name = {c.name: i for i, c in enumerate(clips)}
    shard_names = [[by_name[n] for n in sh.motions["name"]] for sh in index.shards]

    def rank(q, excluded):
        def exclude(shard, rows):
            return np.array([shard_names[shard][r] in excluded for r in rows], dtype=bool)
        matches = index.query_features(feats[q], k=K, exclude=exclude, **settings)
        return [by_name[m.motion] for m in matches]
    return rank, index.stats()


def whole_clip(feats, w, step=4, band=0.25):
    sqrt_w = np.sqrt(w)
    samples = [f[::step] * sqrt_w for f in feats]
    frames = np.concatenate(samples)
    offsets = np.concatenate(([0], np.cumsum([len(s) for s in samples])))
    rows = np.arange(len(frames))
    cost = np.array([dtw_batch(samples[q], frames, rows, offsets, band) for q in range(len(samples))])

    def rank(q, excluded):
        return [int(i) for i in np.argsort(cost[q], kind="stable") if i not in excluded][:K]
    return rank


def subsequence_reference(clips, feats, w, warp_penalty: float):
    lib = FrameLibrary.from_features([c.name for c in clips], feats, w)

    def rank(q, excluded):
        return [m.motion for m in reference_search(lib, feats[q], w, k=K, exclude=excluded, warp_penalty=warp_penalty)]
    return rank


def run(quick: bool = False) -> None:
    clips = hdm05()
    queries = list(range(0, len(clips), 6 if quick else 1))
    rows, classes = [], {}
    kinds = tuple(dict.fromkeys((DEFAULT_FEATURE, *FEATURE_KINDS)))
    feats_of = {kind: all_features(clips, kind) for kind in kinds}
    configs = [(kind, default_delta(kind)) for kind in kinds]
    if not quick:  # δ either side of the default feature's
        configs += [(DEFAULT_FEATURE, default_delta(DEFAULT_FEATURE) * f) for f in (0.5, 2.0)]
    for kind, delta in configs:
        feats, w = feats_of[kind], weights(clips[0], kind)
        rank, stats = query_path(clips, feats, kind, delta)
        for cross in (False, True) if delta == default_delta(kind) else (False,):
            with Timer() as t:
                r = evaluate(rank, clips, queries, cross)
            rows.append(["query path", kind, delta, "cross-actor" if cross else "all", *r["overall"],
                         f"{1000 * t.seconds / len(queries):.0f} ms", f"{stats['frames'] / stats['landmarks']:.1f}"])
            if delta == default_delta(kind) and not cross:
                classes[f"query path {kind}"] = r["per_class"]
        if delta == default_delta(kind) and not quick and kind in (DEFAULT_FEATURE, "angles28"):  # seconds a query
            fq = queries[::24]
            with Timer() as t:
                r = evaluate(query_path(clips, feats, kind, delta, dtw="fastdtw")[0], clips, fq, False)
            rows.append(["query path, fastdtw", kind, delta, f"all ({len(fq)} queries)", *r["overall"],
                         f"{1000 * t.seconds / len(fq):.0f} ms", ""])
    for kind in kinds:
        feats, w = feats_of[kind], weights(clips[0], kind)
        for name, rank in (("exact whole-clip DTW", whole_clip(feats, w)),
                           ("exact subsequence reference", subsequence_reference(clips, feats, w, default_warp_penalty(kind)))):
            for cross in (False, True):
                with Timer() as t:
                    r = evaluate(rank, clips, queries, cross)
                rows.append([name, kind, "-", "cross-actor" if cross else "all", *r["overall"],
                             f"{1000 * t.seconds / len(queries):.0f} ms", ""])
                if not cross:
                    classes[f"{name} {kind}"] = r["per_class"]
    body = (f"{len(queries)} of {len(clips)} clips as queries, k = {K}.\n\n"
            + table(["method", "feature", "δ", "results", "P@1", "P@5", "P@10", "mAP", "time/query", "frames/landmark"], rows)
            + "\n\nmAP per class:\n\n"
            + table(["class"] + list(classes), [[c] + [float(classes[m][c][3]) for m in classes]
                                                 for c in next(iter(classes.values()))]))
    append_results("Retrieval quality, HDM05 leave-one-out", body, quick)


if __name__ == "__main__":
    import sys
    run(quick="--quick" in sys.argv)
