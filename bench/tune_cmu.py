"""Query-path settings against recall@10, labelled precision and latency on CMU
(how the defaults were chosen; not part of ``make bench``).

    python -m bench.tune_cmu FEATURE DELTA EPSILON,N_CANDIDATES,MAX_CANDIDATES ...
    e.g. python -m bench.tune_cmu angles28 0.1 0.2,200,600 0.4,1000,2000
"""
import sys, time, numpy as np, smofinder
from bench.cmu import _clips, _overlap
from bench.common import DATA, cmu, all_features, weights
from smofinder.reference import FrameLibrary, reference_search
kind = sys.argv[1]
trials = cmu(); feats = all_features(trials, kind); w = weights(trials[0], kind)
import tempfile
shards = tempfile.mkdtemp(); smofinder.build_index(DATA / 'cmu', shards, jobs=2, feature=kind, delta=float(sys.argv[2]))
index = smofinder.open_index(shards)
by_name = {t.name: i for i, t in enumerate(trials)}
library = FrameLibrary.from_features([t.name for t in trials], feats, w)
clips = _clips(trials, feats, 30, (1, 4), seed=1, labelled=False)
exacts = [reference_search(library, feats[i][a:b], w, k=10) for i, a, b in clips]
lab = _clips(trials, feats, 40, (2, 4), seed=2, labelled=True)
sizes = {}
for t in trials:
    if t.label: sizes[t.label] = sizes.get(t.label, 0) + 1
for cfg in sys.argv[3:]:
    eps, nc, mc = float(cfg.split(",")[0]), int(cfg.split(",")[1]), int(cfg.split(",")[2])
    rec=[]; ts=[]; prec=[]
    for (i, a, b), exact in zip(clips, exacts):
        t=time.perf_counter(); approx = index.query_features(feats[i][a:b], k=10, epsilon=eps, n_candidates=nc, max_candidates=mc); ts.append(time.perf_counter()-t)
        found = [m for m in exact if any(by_name[x.motion] == m.motion and _overlap((x.start - 1, x.end), (m.start, m.stop)) for x in approx)]
        rec.append(len(found)/len(exact))
    for i, a, b in lab:
        n = min(10, sizes[trials[i].label] - 1)
        if n < 1: continue
        ranked = [by_name[m.motion] for m in index.query_features(feats[i][a:b], k=40, epsilon=eps, n_candidates=nc, max_candidates=mc)]
        others = list(dict.fromkeys(j for j in ranked if j != i))[:n]
        prec.append(sum(trials[j].label == trials[i].label for j in others) / n)
    print(kind, sys.argv[2], cfg, 'recall', round(np.mean(rec),3), 'precision', round(np.mean(prec),3), 'p50', round(1000*np.median(ts),1), 'p95', round(1000*np.percentile(ts,95),1), flush=True)
