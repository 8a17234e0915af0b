"""Scale (issue 10, item 9; issue 30, item 5): an AMASS-sized library on one machine.

``python -m bench.scale --x N``: the CMU set's motions replicated ``N``
times as real AMC files (each copy time-warped by a random factor in
[0.7, 1.4], by repeating or dropping frames, with a per-copy offset of
σ = 1° and per-frame noise of σ = 0.1° on every rotation channel; written with
4 decimals, next to a link to its skeleton), indexed by the normal ingest
(``smofinder.build_index``, 2 workers, default shards), opened with
:func:`smofinder.open_index` and queried with the 50 CMU clips of ``bench.cmu``
(1–4 s, seed 1) as features.  Reported: ingest seconds and MB/s with the
load, index bytes, query p50 / p95 (warm), the resident memory of this
process, and recall@10 against the exact reference
(:mod:`smofinder.query.reference`, every 4th frame of every grown motion,
computed from the same values the files were written from) on the first
``--recall`` clips; and the same with the first stage on the landmarks, as
before 2026-12-25 (:func:`bench.query_path.first_stage_on_landmarks`), each
clip queried both ways in turn.  ``--x 64`` is about 12M frames and 9.4 GB of AMC.

``python -m bench.scale --dask [--shards 8]``: the per-query cost of resident
Dask shards against the local path (:func:`resident`).
"""
from __future__ import annotations

import os
import resource
import sys
import time
import zlib
from pathlib import Path

import numpy as np
from joblib import Parallel, delayed

import smofinder
from smofinder.core.constants import DEFAULT_FEATURE, DEFAULT_FPS
from smofinder.feature.kinds import default_warp_penalty
from smofinder.query.reference import FrameLibrary, reference_search

from .cmu import _clips, _overlap
from .common import DATA, Timer, all_features, append_results, cmu, scratch, table, weights
from .query_path import first_stage_on_landmarks


def _rss_mb() -> float:
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _grow_trial(amc: Path, asf: Path, out: Path, copies: range, kind: str, seed: int) -> list[tuple[str, np.ndarray]]:
    """Write the copies of one trial (``out/copy-C/SUBJECT/TRIAL.amc``, its ASF
    linked beside it); return each copy's path and its features every 4th frame (float32)."""
    from smofinder.formats.amc import read_amc
    from smofinder.motions.load import load_skeleton

    sk = load_skeleton(asf)
    motion = read_amc(amc, sk)
    names = list(motion.values)
    rotation = np.concatenate([[not (b == "root" and c.startswith("t")) for c in ch]
                               for b, ch in sk.joint_channels if b in motion.values])
    table = np.concatenate([motion.values[b] for b in names], axis=1)
    widths = [motion.values[b].shape[1] for b in names]
    line = "\n".join(f"{b}" + " %.4f" * w for b, w in zip(names, widths))
    out_list = []
    for c in copies:
        rng = np.random.default_rng((seed, c, zlib.crc32(amc.name.encode())))
        factor = rng.uniform(0.7, 1.4)
        src = np.rint(np.linspace(0, motion.n_frames - 1, max(2, int(motion.n_frames * factor)))).astype(np.int64)
        values = table[src].copy()
        values[:, rotation] += rng.normal(0, 1.0, rotation.sum()) + rng.normal(0, 0.1, (len(src), rotation.sum()))
        values = np.round(values, 4)
        path = out / f"copy-{c}" / amc.parent.name / amc.name
        path.parent.mkdir(parents=True, exist_ok=True)
        link = path.parent / asf.name
        if not link.exists():
            try:
                os.link(asf, link)
            except FileExistsError:
                pass
            except OSError:
                link.write_bytes(asf.read_bytes())
        text = [":FULLY-SPECIFIED", f":{'DEGREES' if motion.angle_unit == 'deg' else 'RADIANS'}"]
        text += [f"{j + 1}\n{line % tuple(row)}" for j, row in enumerate(values)]
        path.write_text("\n".join(text) + "\n")
        grown = type(motion)(str(path), {b: v for b, v in zip(names, np.split(values, np.cumsum(widths)[:-1], axis=1))},
                             motion.angle_unit, 1, DEFAULT_FPS)
        out_list.append((str(path.resolve()), smofinder.features(sk, grown, kind)[::4].astype(np.float32)))
    return out_list


def grow(x: int, kind: str, jobs: int = 2, seed: int = 1) -> tuple[Path, list[tuple[str, np.ndarray]]]:
    """The grown library's folder and every grown motion's (path, features every 4th frame)."""
    root = scratch("bench-scale-lib-")
    trials = cmu()
    done = Parallel(n_jobs=jobs)(delayed(_grow_trial)(t.amc, t.asf, root, range(x), kind, seed) for t in trials)
    return root, [m for ms in done for m in ms]


def run(quick: bool = False, x: int | None = None, n_recall: int | None = None) -> None:
    x = x or (1 if quick else 4)
    n_recall = n_recall if n_recall is not None else (2 if quick else 5)
    kind = DEFAULT_FEATURE
    trials = cmu()
    with Timer() as t_grow:
        lib, grown = grow(x, kind)
    amc_bytes = sum(p.stat().st_size for p in lib.rglob("*.amc"))
    shards = scratch("bench-scale-")
    load = os.getloadavg()[0]
    report = smofinder.build_index(lib, shards, jobs=2)
    assert not report.failures, report.failures[:3]
    rss0 = _rss_mb()
    with Timer() as t_open:
        index = smofinder.open_index(shards)
    rss1 = _rss_mb()
    stats = index.stats()
    feats = all_features(trials, kind)
    clips = _clips(trials, feats, 12 if quick else 50, (1, 4), seed=1, labelled=False)
    index.query_features(feats[clips[0][0]][clips[0][1]:clips[0][2]])
    with first_stage_on_landmarks():
        index.query_features(feats[clips[0][0]][clips[0][1]:clips[0][2]])
    times, approx, before, cpu = [], [], [], ([], [])  # before: the first stage on the landmarks, in turn with it
    for i, a, b in clips:
        c0 = time.process_time()
        with Timer() as t:
            approx.append(index.query_features(feats[i][a:b], k=10))
        cpu[0].append(time.process_time() - c0)
        times.append(t.seconds)
        with first_stage_on_landmarks():
            c0 = time.process_time()
            before.append(index.query_features(feats[i][a:b], k=10))
            cpu[1].append(time.process_time() - c0)
    rss2 = _rss_mb()
    ms = 1000 * np.array(times)
    # recall@10 against the exact reference on the grown motions (the values the files were written from)
    w = weights(trials[0], kind)
    sqrt_w = np.sqrt(w).astype(np.float32)
    paths = [p for p, _ in grown]
    samples = np.concatenate([f * sqrt_w for _, f in grown]).astype(np.float64)
    offsets = np.concatenate(([0], np.cumsum([len(f) for _, f in grown])))
    library = FrameLibrary([Path(p).stem for p in paths], samples, offsets, 4)
    by_path = {p: i for i, p in enumerate(paths)}
    recalls, recalls_before, ref_s = [], [], []
    for (i, a, b), found, found_before in list(zip(clips, approx, before))[:n_recall]:
        with Timer() as t:
            exact = reference_search(library, feats[i][a:b], w, k=10, warp_penalty=default_warp_penalty(kind))
        ref_s.append(t.seconds)
        for out, got in ((recalls, found), (recalls_before, found_before)):
            hit = [m for m in exact if any(by_path.get(f.path) == m.motion and _overlap((f.start - 1, f.end), (m.start, m.stop))
                                           for f in got)]
            out.append(len(hit) / max(1, len(exact)))
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    body = (f"`python -m bench.scale --x {x}`: the CMU set × {x} as time-warped, noisy AMC copies through the "
            f"normal ingest (the module's docstring says how).\n\n"
            f"| figure | value |\n|---|---|\n"
            f"| grown library | {stats['motions']:,} motions, {stats['frames']:,} frames, {amc_bytes / 1e9:.2f} GB of AMC "
            f"(written in {t_grow.seconds:.0f} s) |\n"
            f"| ingest, 2 workers (`smofinder.build_index`) | {report.seconds:.0f} s, {amc_bytes / 1e6 / report.seconds:.1f} MB/s, "
            f"{stats['frames'] / report.seconds:,.0f} frames/s; load (1 min) {load:.2f} before |\n"
            f"| index | {stats['landmarks']:,} landmarks in {stats['shards']} shards, {stats['bytes'] / 1e6:.0f} MB "
            f"(1/{amc_bytes / stats['bytes']:.0f} of the AMC) |\n"
            f"| open (`open_index`) | {t_open.seconds:.2f} s; RSS {rss0:.0f} MB before, {rss1:.0f} MB after |\n"
            f"| query path, warm, {len(clips)} clips (k = 10) | p50 **{np.median(ms):.1f} ms**, p95 {np.percentile(ms, 95):.1f} ms; "
            f"RSS {rss2:.0f} MB after |\n"
            f"| recall@10 against the exact reference, {len(recalls)} clips | {np.mean(recalls):.3f} "
            f"({', '.join(f'{r:.1f}' for r in recalls)}); the reference {np.median(ref_s):.1f} s a clip |\n"
            f"| the first stage on the landmarks instead (`bench.query_path.first_stage_on_landmarks`, in turn with "
            f"the above on each clip) | recall@10 {np.mean(recalls_before):.3f} "
            f"({', '.join(f'{r:.1f}' for r in recalls_before)}); CPU p50 {1000 * np.median(cpu[1]):.1f} ms against "
            f"{1000 * np.median(cpu[0]):.1f} ms ({np.median(cpu[0]) / np.median(cpu[1]):.2f}x) |\n"
            f"| peak RSS of the benchmark (the reference's samples included) | {peak:.0f} MB |\n\n"
            f"Load (1 min) at the end: {os.getloadavg()[0]:.2f}.")
    append_results(f"Scale: CMU × {x}, {stats['frames']:,} frames", body, quick)
    index.close()


def resident(quick: bool = False, n_shards: int = 8) -> None:
    """``python -m bench.scale --dask``: the query's cost on resident Dask
    shards (:mod:`smofinder.pipeline.resident`) against the local path, on the
    CMU set in ``n_shards`` shards and a LocalCluster of 2 worker processes:
    the clips of ``bench.cmu`` queried in turn on the local path (2 threads),
    on the resident shards and on the Dask executor of before (every step a
    task, the scorers pickled to and fro); per-shard bytes and open time."""
    import distributed

    from smofinder.index.shard import Shard
    from smofinder.core.backend import Backend

    trials = cmu()
    kind = DEFAULT_FEATURE
    landmarks = smofinder.build_index(DATA / "cmu", scratch("bench-resident-probe-"), jobs=2).landmarks
    shards = scratch("bench-resident-")
    smofinder.build_index(DATA / "cmu", shards, jobs=2, shard_landmarks=int(np.ceil(landmarks / n_shards * 1.05)))
    feats = all_features(trials, kind)
    clips = _clips(trials, feats, 10 if quick else 30, (1, 4), seed=1, labelled=False)
    load = os.getloadavg()[0]
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c, \
            distributed.Client(c), Backend("dask", scheduler=c.scheduler_address) as backend:
        local = smofinder.open_index(shards)
        with Timer() as t_open:
            remote = smofinder.open_index(shards, backend=backend)
        old = smofinder.open_index(shards)
        old._pool.shutdown()
        old._pool = backend.executor()  # the fan-out of before: pool_map's steps as Dask tasks
        ways = {"local (2 threads)": local, "resident Dask shards": remote, "Dask executor (before)": old}
        for index in ways.values():  # warm: kernels, caches, the workers' first shards
            index.query_features(feats[clips[0][0]][clips[0][1]:clips[0][2]], k=10)
        times = {w: [] for w in ways}
        equal = 0
        for i, a, b in clips:
            got = {}
            for w, index in ways.items():
                with Timer() as t:
                    got[w] = [(m.path, m.start, m.end, m.distance) for m in index.query_features(feats[i][a:b], k=10)]
                times[w].append(1000 * t.seconds)
            equal += got["resident Dask shards"] == got["local (2 threads)"]
        entries = remote.manifest.shards
        opened = remote._resident.open_seconds
        local_open = []
        for e in entries:
            with Timer() as t:
                Shard(shards / e.file, e.checksum)
            local_open.append(t.seconds)
        for index in ways.values():
            index.close()
    base = np.array(times["local (2 threads)"])
    rows = [[w, f"{np.median(v):.1f}", f"{np.percentile(v, 95):.1f}", f"{np.median(np.array(v) - base):+.1f}"]
            for w, v in times.items()]
    body = (f"{' '.join(resident.__doc__.split(chr(10) + chr(10))[0].split())}\n\n"
            f"CMU in {len(entries)} shards ({landmarks:,} landmarks; per shard {np.median([e.bytes for e in entries]) / 1e6:.2f} MB, "
            f"{int(np.median([e.landmarks for e in entries])):,} landmarks, median); {len(clips)} clips of 1–4 s, k = 10, "
            f"the three ways in turn; load (1 min) {load:.2f} before, {os.getloadavg()[0]:.2f} after. "
            f"Resident answers equal to the local path's: **{equal} / {len(clips)}**.\n\n"
            + table(["path", "p50 ms", "p95 ms", "per query against local, median ms"], rows)
            + f"\n\nOpening: the resident index {t_open.seconds:.2f} s (the coordinator's own open and the hosts'); "
            f"a shard on its host {1000 * np.median(list(opened.values())):.1f} ms median "
            f"(max {1000 * max(opened.values()):.1f}), here {1000 * np.median(local_open):.1f} ms.")
    append_results(f"Resident Dask shards: CMU in {len(entries)} shards", body, quick)


def _arg(name: str) -> int | None:
    return int(sys.argv[sys.argv.index(name) + 1]) if name in sys.argv else None


if __name__ == "__main__":
    if "--dask" in sys.argv:
        resident(quick="--quick" in sys.argv, n_shards=_arg("--shards") or 8)
    else:
        run(quick="--quick" in sys.argv, x=_arg("--x"), n_recall=_arg("--recall"))
