"""CMU: labelled-clip quality, approximation recall and query speed (issue 10, items 2–4).

* Quality: 2–4 s clips (seeded) of labelled trials; precision over the first
  ``N`` distinct *other* trials returned, ``N = min(10, class size − 1)``.
* Approximation: 50 seeded clips of 1–4 s; recall@10 of the default query
  path against the exact reference's top 10 (a result is found when it
  overlaps an exact result of the same motion by at least half of the
  shorter of the two).
* Self-match: the same 50 clips, each queried as a clip of its indexed
  motion: is that motion first, how much of the clip its passage covers,
  how far its ends are from the clip's and its distance — with the second
  stage (the default) and with the first stage alone.
* What the user sees: P@5 of the labelled clips' result lists as returned
  (other motions of the clip's class among the first five), by default,
  with ``per_motion=1`` and with ``exclude_motion``.
* Speed: the same 50 clips; warm latency (index open, one warm-up query)
  split into landmark search, candidate generation and DTW; cold latency
  (a new :class:`Index` per query: manifest and shards read, OS file cache
  warm); the exact reference's latency; their ratio.
"""
from __future__ import annotations

from collections import Counter

import numpy as np

import smofinder
from smofinder.core.constants import DEFAULT_FEATURE, FEATURE_KINDS
from smofinder.feature.kinds import default_warp_penalty
from smofinder.query.reference import FrameLibrary, reference_search
from smofinder.query.select import overlap_excess

from .common import DATA, Timer, all_features, append_results, cmu, scratch, table, weights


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


def class_sizes(trials) -> dict[str, int]:
    """Trials per label (labelled trials only)."""
    return dict(Counter(t.label for t in trials if t.label))


def recall_at(exact: list, approx: list, by_name: dict[str, int]) -> float:
    """Share of the exact reference's results that ``approx`` finds (the same motion, overlapping by half)."""
    found = [m for m in exact if any(by_name[x.motion] == m.motion and _overlap((x.start - 1, x.end), (m.start, m.stop))
                                     for x in approx)]
    return len(found) / max(1, len(exact))


def seeded_clips(trials, feats, w, kind: str, n_recall: int, n_labelled: int) -> tuple[list, list, list]:
    """The bench's seeded clips: ``n_recall`` of 1–4 s (seed 1) with the exact
    reference's top 10 of each (features ``feats`` of ``kind``, weights ``w``), and
    ``n_labelled`` labelled ones of 2–4 s (seed 2)."""
    library = FrameLibrary.from_features([t.name for t in trials], feats, w)
    clips = _clips(trials, feats, n_recall, (1, 4), seed=1, labelled=False)
    exacts = [reference_search(library, feats[i][a:b], w, k=10, warp_penalty=default_warp_penalty(kind)) for i, a, b in clips]
    return clips, exacts, _clips(trials, feats, n_labelled, (2, 4), seed=2, labelled=True)


def _overlap(a: tuple[int, int], b: tuple[int, int]) -> bool:
    """Whether two passages share at least half of the shorter (an approximate result 'finds' an exact one)."""
    return overlap_excess(a, b) >= 0


def run(quick: bool = False) -> None:
    trials = cmu()
    kind = DEFAULT_FEATURE
    feats = all_features(trials, kind)
    w = weights(trials[0], kind)
    shards = scratch("bench-cmu-")
    index = smofinder.Index.build(DATA / "cmu", shards, jobs=2)
    report = index.report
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
        phases.append([timings.get(p, 0.0) for p in ("search", "candidates", "dtw", "refine")])
        with Timer() as t:
            exact = reference_search(library, clip, w, k=10, warp_penalty=default_warp_penalty(kind))
        ref_times.append(t.seconds)
        recalls.append(recall_at(exact, approx, by_name))
    ids = {m["name"]: m["id"] for m in index.motions()}
    self_match = _self_match(index, trials, feats, clips, ids)
    speed = _speed(shards, feats, clips, warm, ref_times)
    quality, precision, seen, names = _labelled(index, trials, feats, library, kind, ids, by_name, quick)
    phase_ms = 1000 * np.median(np.array(phases), axis=0)
    warm_ms, ref_ms = 1000 * np.array(warm), 1000 * np.array(ref_times)
    stats = index.stats()
    body = (f"Index: {stats['motions']} motions, {stats['landmarks']} landmarks, feature {kind}, δ {stats['delta']}; "
            f"{len(clips)} clips of 1–4 s (seed 1).\n\n"
            f"Recall@10 of the query path against the exact reference: **{np.mean(recalls):.3f}** "
            f"(min {np.min(recalls):.2f}).\n\n{speed}\n\n"
            f"Warm query phases (median ms): landmark search {phase_ms[0]:.1f}, candidates {phase_ms[1]:.1f}, "
            f"DTW and selection {phase_ms[2]:.1f}, second stage {phase_ms[3]:.1f}. Exact reference / query path (p50): "
            f"**{np.median(ref_ms) / np.median(warm_ms):.0f}×**.\n\n"
            f"Labelled clips (2–4 s, seed 2, {len(precision[(names[0], False)])} clips; "
            f"{len(precision[(names[0], True)])} with a class-mate of another subject): precision over the "
            f"distinct other trials returned (the first min(10, class-mates)); cross-subject: other subjects' "
            f"trials only:\n\n{quality}\n\n"
            f"Index build: {report.seconds:.1f} s.\n\n"
            f"Self-match ({len(clips)} clips of 1–4 s, seed 1, each a clip of its indexed motion):\n\n{self_match}\n\n"
            f"What the user sees: P@5 of the labelled clips' result lists as returned (other motions of the "
            f"clip's class among the first five):\n\n"
            + table(["result list", "P@5"], [[k, float(np.mean(v))] for k, v in seen.items()]))
    append_results("CMU: quality, approximation, speed", body, quick)
    index.close()




def _self_match(index, trials, feats, clips, ids) -> str:
    """The table of the clips' own passages, with and without the second stage, and what the second stage costs."""
    # self-match: the clip's own passage, with and without the second stage ------------
    self_rows, stage_ms = [], {}
    for refine in (True, False):
        found, times = [], []
        for i, a, b in clips:
            with Timer() as t:
                top = index.query_features(feats[i][a:b], k=10, source=(ids[trials[i].name], a + 1, b),
                                           refine=refine)[0]
            times.append(t.seconds)
            shared = max(0, min(top.end, b) - max(top.start, a + 1) + 1)
            found.append((top.motion == trials[i].name, shared / (b - a), abs(top.start - (a + 1)), abs(top.end - b),
                          top.distance))
        f = np.array(found, dtype=float)
        stage_ms[refine] = 1000 * float(np.median(times))
        self_rows.append(["both stages (default)" if refine else "first stage alone", float(f[:, 0].mean()),
                          float(np.mean(f[:, 1] >= 0.9)), f"{np.percentile(f[:, 2], 50):.0f} / {np.percentile(f[:, 2], 90):.0f}",
                          f"{np.percentile(f[:, 3], 50):.0f} / {np.percentile(f[:, 3], 90):.0f}",
                          f"{np.median(f[:, 4]):.5f} / {f[:, 4].max():.5f}", stage_ms[refine]])
    frames_bytes = sum(sh.samples.codes.nbytes for sh in index.shards
                       if sh.samples is not None)
    raw_bytes = sum(t.amc.stat().st_size for t in trials)
    self_match = table(["query path", "own motion first", "overlap ≥ 90 %", "start error p50 / p90 (frames)",
                        "end error p50 / p90 (frames)", "distance p50 / max", "warm p50 ms"], self_rows)
    self_match += (f"\n\nThe second stage costs {stage_ms[True] - stage_ms[False]:.1f} ms a query at p50 "
                   f"({stage_ms[True] / stage_ms[False]:.2f}× the first stage alone) and "
                   f"{frames_bytes / 1e6:.2f} MB of frame samples in the shards; the index is "
                   f"{index.stats()['bytes'] / 1e6:.2f} MB, 1/{raw_bytes / index.stats()['bytes']:.0f} of the raw AMC.")
    return self_match


def _speed(shards, feats, clips, warm, ref_times) -> str:
    """The warm, cold (open + query) and exact reference times' table."""
    cold = []
    for i, a, b in clips[:10]:
        with Timer() as t:
            fresh = smofinder.Index.open(shards, jobs=2)
            fresh.query_features(feats[i][a:b], k=10)
        fresh.close()
        cold.append(t.seconds)
    warm_ms, cold_ms, ref_ms = (1000 * np.array(x) for x in (warm, cold, ref_times))
    speed = table(["path", "p50 ms", "p95 ms"], [
        ["query path, warm", float(np.median(warm_ms)), float(np.percentile(warm_ms, 95))],
        ["query path, cold (open + query)", float(np.median(cold_ms)), float(np.percentile(cold_ms, 95))],
        ["exact reference", float(np.median(ref_ms)), float(np.percentile(ref_ms, 95))],
    ])
    return speed


def _labelled(index, trials, feats, library, kind, ids, by_name, quick) -> tuple[str, dict, dict, list]:
    """The table of the labelled clips' precision for every feature (query path and exact reference,
    all subjects and others only), the precisions, P@5 of the result lists as returned, the methods' names."""
    # --- labelled quality, both features --------------------------------------------------
    sizes = class_sizes(trials)
    precision: dict[str, list[float]] = {}
    seen: dict[str, list[float]] = {}
    for i, a, b in _clips(trials, feats, 20 if quick else 60, (2, 4), seed=2, labelled=True):
        label = trials[i].label
        if sizes[label] < 2:
            continue
        for name, rules in (("default", {}), ("per_motion=1", {"per_motion": 1}), ("exclude_motion", {"exclude_motion": True})):
            listed = index.query_features(feats[i][a:b], k=5, source=(ids[trials[i].name], a + 1, b), **rules)
            seen.setdefault(name, []).append(sum(by_name[m.motion] != i and trials[by_name[m.motion]].label == label
                                                 for m in listed) / 5)
    for kind_q in dict.fromkeys((kind, *FEATURE_KINDS)):
        feats_q = feats if kind_q == kind else all_features(trials, kind_q)
        w_q = weights(trials[0], kind_q)
        lib_q = library if kind_q == kind else FrameLibrary.from_features([t.name for t in trials], feats_q, w_q)
        if kind_q == kind:
            index_q = index
        else:
            shards_q = scratch("bench-cmu-")
            index_q = smofinder.Index.build(DATA / "cmu", shards_q, jobs=2, feature=kind_q)
        for i, a, b in _clips(trials, feats, 20 if quick else 60, (2, 4), seed=2, labelled=True):
            label = trials[i].label
            clip = feats_q[i][a:b]
            approx = [by_name[m.motion] for m in index_q.query_features(clip, k=40)]
            exact = [m.motion for m in reference_search(lib_q, clip, w_q, k=40, warp_penalty=default_warp_penalty(kind_q))]
            for cross in (False, True):
                pool = [j for j, t in enumerate(trials) if j != i and t.label and (not cross or t.actor != trials[i].actor)]
                n = min(10, sum(trials[j].label == label for j in pool))
                if n < 1:
                    continue
                for name, ranked in ((f"query path, {kind_q}", approx), (f"exact reference, {kind_q}", exact)):
                    others = [j for j in dict.fromkeys(ranked) if j != i and (not cross or trials[j].actor != trials[i].actor)][:n]
                    precision.setdefault((name, cross), []).append(sum(trials[j].label == label for j in others) / n)
    names = list(dict.fromkeys(name for name, _ in precision))
    quality = table(["method", "precision", "cross-subject precision"],
                    [[name, float(np.mean(precision[(name, False)])), float(np.mean(precision[(name, True)]))]
                     for name in names])
    return quality, precision, seen, names


if __name__ == "__main__":
    import sys
    run(quick="--quick" in sys.argv)
