"""Resident shards on a Dask cluster: every worker opens the shards it is
given once and keeps them, and a query ships only the clip (its landmarks'
points, its frames) and gets candidates back.

The shards are *assigned*: :class:`ResidentShards` gives each live worker
of the client's cluster an equal share (by count, in the manifest's order)
and starts one :class:`ShardHost` actor on it, which opens its shards
(:func:`~smofinder.index.shard.shared_shard`: memory-mapped, checked, once
per process).  A query (:meth:`ResidentShards.run_query`, what
:meth:`smofinder.Index.query_features` calls on the ``dask`` backend) is the
query path of :mod:`smofinder.query.coordinator`, step by step, with each
step's per-shard work on the hosts and the steps that join the shards on
the coordinator, so that the answer is the local path's:

1. **search**: each host finds, in each of its shards, the landmarks nearest
   to the clip's first and last landmark within ``ε + δ``; the coordinator
   keeps the ``n_candidates`` nearest over all shards (as
   :func:`~smofinder.query.coordinator.search` does shard after shard).
2. **anchors**: each host makes its shards' anchors and their distance tables
   (:func:`~smofinder.query.scoring.scorer`, kept by the host for the query)
   and returns the anchors (a few arrays).
3. **scoring**: :func:`~smofinder.query.scoring.score_open_end` runs on the
   coordinator; a batch's anchors go to the hosts of their shards (one call
   a host), which score them with the query's k-th cost so far and return
   passages and costs.
4. **refine**: :func:`~smofinder.query.coordinator.second_stage` runs on the
   coordinator; its scoring of the shortlist's passages on the shards' frame
   samples goes to the hosts of their shards.

A query costs the hosts' round trips (one per step, one per scoring batch)
and the clip's samples; no shard and no distance table travels.  When a
host's worker is lost (its process killed, its machine gone), the query
that meets it fails inside, the shards of every lost worker are opened on
the live workers (fewest shards first), and the query runs again from the
start; only when no worker is left does the error reach the caller.
Figures: ``bench/scale.py --dask`` and ``docs/scale.md``.
"""
from __future__ import annotations

import os
import time
import uuid
from collections import OrderedDict
from dataclasses import replace

import numpy as np

from smofinder.core.constants import REFERENCE_FPS
from smofinder.index.shard import Shard, shared_shard
from smofinder.query.coordinator import clip_landmarks, run_query
from smofinder.query.refine import Candidate
from smofinder.query.scoring import Anchors, find_anchors, score_fixed, score_open_end, scorer
from smofinder.query.select import Match
from smofinder.query.settings import QuerySettings

CALL_TIMEOUT = 300  #: seconds a host's answer may take before its worker counts as lost
KEPT_QUERIES = 8  #: a host keeps the scorers of this many queries at most (a query that failed never says it is done)


class ShardHost:
    """The actor on one worker: its shards (by their position in the
    coordinator's list) and the per-query state of the queries running."""

    def __init__(self):
        self.shards: dict[int, Shard] = {}
        self.queries: OrderedDict[str, dict] = OrderedDict()

    def open(self, entries: dict[int, tuple[str, str | None]]) -> dict[int, float]:
        """Open the shards ``{position: (path, checksum)}``; the seconds each took."""
        took = {}
        for i, (path, checksum) in entries.items():
            t0 = time.perf_counter()
            self.shards[i] = shared_shard(path, checksum)
            took[i] = time.perf_counter() - t0
        return took

    def held(self) -> list[int]:
        return sorted(self.shards)

    def pid(self) -> int:
        return os.getpid()

    def search(self, points: list[np.ndarray], radius: float, n: int) -> dict[int, list[tuple[np.ndarray, np.ndarray]]]:
        """Step 1: each shard's ``n`` nearest landmarks to each point within ``radius``, as ``(rows, distances)``."""
        return {i: [sh.tree.knn_query(q, n, max_radius=radius) for q in points] for i, sh in self.shards.items()}

    def anchors(self, qid: str, found: dict, cut: tuple[int, int], single: bool, settings: QuerySettings,
                clip_fps: float, clip_scaled: np.ndarray, n_clip: int, own: tuple[int, int] | None) -> dict[int, tuple]:
        """Step 2: each shard's anchors (without the motion ``own`` ``(shard, row)``),
        and for exact DTW their scorers, kept for :meth:`score`; for the other
        DTWs the anchors scored already.  Returns the anchors' arrays."""
        state, out = {}, {}
        for i, f in found.items():
            sh = self.shards[i]
            a = find_anchors(sh, f, cut, single, settings, clip_fps, n_clip)
            if own is not None and own[0] == i:
                a = a.take(a.motion != own[1])
            if settings.dtw == "exact":
                state[i] = scorer(sh, a, clip_scaled, clip_fps, settings) if len(a.motion) else None
            else:
                score_fixed(sh, a, clip_scaled, clip_fps, settings, None)
            out[i] = (a.motion, a.frame, a.forward, a.dist, a.step, a.start, a.stop, a.cost)
        self.queries[qid] = state
        while len(self.queries) > KEPT_QUERIES:
            self.queries.popitem(last=False)
        return out

    def score(self, qid: str, shard: int, js: np.ndarray, limit: float) -> tuple:
        """Step 3: the ``score`` of the query's scorer of ``shard``."""
        return self.queries[qid][shard].score(js, limit)

    def score_many(self, qid: str, jobs: list[tuple[int, np.ndarray, float]]) -> list[tuple]:
        """:meth:`score` of every ``(shard, js, limit)`` of a batch."""
        return [self.score(qid, shard, js, limit) for shard, js, limit in jobs]

    def refine(self, candidates: list[Candidate], clip_scaled: np.ndarray, clip_fps: float,
               settings: QuerySettings, source) -> list[Candidate]:
        """Step 4: :func:`~smofinder.query.refine.refine` of candidates of this host's shards."""
        from smofinder.query.refine import refine

        return refine(self.shards, candidates, clip_scaled, clip_fps, settings, lambda fn, xs: [fn(x) for x in xs],
                      source)

    def done(self, qid: str) -> None:
        self.queries.pop(qid, None)


class _Remote:
    """The coordinator's stand-in for one shard's scorer: scores on its host,
    at once, or, inside :class:`_Batches`' ``map``, with the batch's other
    shards of that host in one call."""

    def __init__(self, host, qid: str, shard: int, batches: "_Batches"):
        self.host, self.qid, self.shard, self.batches = host, qid, shard, batches

    def score(self, js: np.ndarray, limit: float):
        if self.batches.asked is not None:
            self.batches.asked.append((self, js, limit))
            return len(self.batches.asked) - 1  # a ticket: map returns the answer in its place
        return self.host.score(self.qid, self.shard, js, limit).result(timeout=CALL_TIMEOUT)


class _Batches:
    """The ``pool`` :func:`~smofinder.query.scoring.score_open_end` is given:
    its ``map(fn, jobs)`` collects the batch's scorer calls, sends each host
    its shards' in one call (the hosts at once) and returns the answers in
    order, so a batch costs one round trip per host, not one per shard."""

    def __init__(self):
        self.asked: list | None = None

    def map(self, fn, items):
        self.asked = []
        try:
            tickets = [fn(x) for x in items]
            asked = self.asked
        finally:
            self.asked = None
        by_host: dict[int, list[int]] = {}
        for t, (remote, _, _) in enumerate(asked):
            by_host.setdefault(id(remote.host), []).append(t)
        calls = {h: asked[ts[0]][0].host.score_many(asked[ts[0]][0].qid, [(asked[t][0].shard, asked[t][1], asked[t][2])
                                                                          for t in ts])
                 for h, ts in by_host.items()}
        answers: list = [None] * len(asked)
        for h, call in calls.items():
            for t, answer in zip(by_host[h], call.result(timeout=CALL_TIMEOUT)):
                answers[t] = answer
        return [answers[t] for t in tickets]


class ResidentShards:
    """The shards of an opened index (``shards``: the coordinator's own,
    which answer the steps that join shards: the motion tables, the
    selection), resident on the workers of ``client`` (a
    ``distributed.Client``).  ``placed[i]`` is the worker address holding
    shard ``i``; ``open_seconds[i]`` how long its host took to open it."""

    def __init__(self, client, shards: list[Shard]):
        self.client, self.shards = client, shards
        self.hosts: dict[str, object] = {}
        self._futures: dict[str, object] = {}
        self.placed: dict[int, str] = {}
        self.open_seconds: dict[int, float] = {}
        self.recoveries = 0
        self._place(list(range(len(shards))))

    def close(self) -> None:
        self.hosts.clear()
        for future in self._futures.values():
            future.release()
        self._futures.clear()

    # -- placement ---------------------------------------------------------------------------------------
    def _live(self) -> list[str]:
        return sorted(self.client.scheduler_info()["workers"])

    def _place(self, ids: list[int], lost: tuple[str, ...] = ()) -> None:
        """Open shards ``ids`` on the live workers (not those ``lost``), each on the one holding fewest."""
        workers = [w for w in self._live() if w not in lost]
        if not workers:
            raise RuntimeError("no Dask worker is left to hold the index's shards")
        load = {w: sum(1 for a in self.placed.values() if a == w) for w in workers}
        give: dict[str, dict[int, tuple]] = {}
        for i in ids:
            w = min(workers, key=lambda w: (load[w], w))
            load[w] += 1
            give.setdefault(w, {})[i] = (str(self.shards[i].path), self.shards[i].checksum)
        for w in give:
            if w not in self.hosts:
                future = self.client.submit(ShardHost, actor=True, workers=[w], allow_other_workers=False,
                                            key=f"smofinder-shard-host-{uuid.uuid4().hex[:8]}")
                host = future.result(timeout=CALL_TIMEOUT)
                # A lost worker's calls fail at once (OSError), rather than wait for the scheduler to make the
                # actor again on the worker it is bound to, which never comes back; the actor lives while
                # its future does.
                host._future = None
                self.hosts[w], self._futures[w] = host, future
        calls = {w: self.hosts[w].open(entries) for w, entries in give.items()}
        for w, call in calls.items():
            self.open_seconds.update(call.result(timeout=CALL_TIMEOUT))
            self.placed.update({i: w for i in give[w]})

    def _recover(self) -> bool:
        """Move the shards of lost workers to live ones; whether any moved."""
        lost = []
        for w, host in list(self.hosts.items()):
            try:
                host.held().result(timeout=10)
            except Exception:  # its worker is gone (or stuck): its shards go elsewhere
                lost.append(w)
        if not lost:
            return False
        for w in lost:
            del self.hosts[w]
            self._futures.pop(w).release()
        orphans = [i for i, w in self.placed.items() if w in lost]
        for i in orphans:
            del self.placed[i]
        deadline = time.monotonic() + 30
        while not set(self._live()) - set(lost) and time.monotonic() < deadline:  # a nanny restarting its worker
            time.sleep(0.2)
        self._place(orphans, tuple(lost))
        self.recoveries += 1
        return True

    def _each(self, call) -> dict[str, object]:
        """``call(host, shard positions)`` on every host at once; the results by address."""
        mine: dict[str, list[int]] = {}
        for i, w in sorted(self.placed.items()):
            mine.setdefault(w, []).append(i)
        futures = {w: call(self.hosts[w], ids) for w, ids in mine.items()}
        return {w: f.result(timeout=CALL_TIMEOUT) for w, f in futures.items()}

    # -- the query ---------------------------------------------------------------------------------------
    def run_query(self, shards: list[Shard], clip_features: np.ndarray, delta: float, weights: np.ndarray,
                  settings: QuerySettings, exclude=None, pool=None, timings: dict | None = None,
                  clip_fps: float = REFERENCE_FPS, source: tuple[int, int, int] | None = None,
                  exclude_motion: bool = False) -> list[Match]:
        """:func:`~smofinder.query.coordinator.run_query` (same arguments and
        answer) with its first stage and its second stage's scoring on the
        resident shards; ``exclude`` (a callable on the coordinator) runs the
        local path instead."""
        remote = exclude is None and shards is self.shards
        for attempt in range(3):
            try:
                return run_query(shards, clip_features, delta, weights, settings, exclude=exclude, pool=None,
                                 timings=timings, clip_fps=clip_fps, source=source, exclude_motion=exclude_motion,
                                 first=self._first_stage if remote else None, refiner=self._refine if remote else None)
            except Exception:
                if not remote or attempt == 2 or not self._recover():
                    raise
        raise AssertionError("unreachable")

    def _first_stage(self, shards, clip_features, delta, weights, settings, keep, clip_fps, pool, clock,
                     exclude=None, left_out=None, held=None) -> list[Anchors]:
        """:func:`~smofinder.query.coordinator.first_stage` (same arguments and answer; ``pool``
        and ``exclude`` unused), each step's per-shard work on the hosts."""
        qid = uuid.uuid4().hex
        n = len(clip_features)
        points, cut, single, radius = clip_landmarks(clip_features, delta, weights, settings)
        # 1. search: every shard's nearest, then the n nearest over all shards (coordinator.search's rule)
        near: dict[int, list] = {}
        for got in self._each(lambda h, ids: h.search(points, radius, settings.anchors)).values():
            near.update(got)
        found = _nearest_over_shards([near[i] for i in range(len(shards))], settings.anchors)
        if single:
            found = [[f[0], (f[0][0][:0], f[0][1][:0])] for f in found]
        clock.lap("search")
        clip_scaled = clip_features * np.sqrt(weights)
        dropped = (left_out.shard, left_out.motion) if left_out is not None else None
        try:
            # 2. anchors (and their scorers, kept on the hosts)
            arrays: dict[int, tuple] = {}
            for got in self._each(lambda h, ids: h.anchors(qid, {i: found[i] for i in ids}, cut, single, settings,
                                                           clip_fps, clip_scaled, n, dropped)).values():
                arrays.update(got)
            anchors = []
            for i in range(len(shards)):
                motion, frame, forward, dist, step, start, stop, cost = arrays[i]
                a = Anchors(motion, frame, forward, dist, step)
                a.start, a.stop, a.cost = start, stop, cost
                anchors.append(a)
            clock.lap("candidates")
            if settings.dtw == "exact":
                # 3. scoring: batches on the coordinator, each anchor scored on its shard's host
                batches = _Batches()
                scorers = [_Remote(self.hosts[self.placed[i]], qid, i, batches) if len(a.motion) else None
                           for i, a in enumerate(anchors)]
                # jobs=1: a shard's part of a batch is not split (which answers the same); one call a host
                score_open_end(anchors, scorers, replace(settings, k=keep, jobs=1), batches, held)
        finally:
            for host in self.hosts.values():
                host.done(qid)
        return anchors

    def _refine(self, candidates: list[Candidate], clip_scaled, clip_fps, settings, own) -> list[Candidate]:
        """The candidates refined on their shards' hosts, in the order :func:`~smofinder.query.refine.refine`
        gives them (the shards as they first come in ``candidates``)."""
        where: dict[str, list[Candidate]] = {}
        for c in candidates:
            where.setdefault(self.placed[c.shard], []).append(c)
        calls = {w: self.hosts[w].refine(cs, clip_scaled, clip_fps, settings, own) for w, cs in where.items()}
        by_shard: dict[int, list[Candidate]] = {}
        for call in calls.values():
            for c in call.result(timeout=CALL_TIMEOUT):
                by_shard.setdefault(c.shard, []).append(c)
        return [c for shard in dict.fromkeys(c.shard for c in candidates) for c in by_shard.get(shard, [])]

def _nearest_over_shards(near: list[list[tuple[np.ndarray, np.ndarray]]], n: int) -> list[list[tuple]]:
    """Of every shard's ``(rows, distances)`` per point (each shard's ``n``
    nearest within the radius), those among the ``n`` nearest over all shards
    (ties kept): what :func:`~smofinder.query.coordinator.search` keeps."""
    out = [[] for _ in near]
    for p in range(len(near[0]) if near else 0):
        dist = np.concatenate([shard[p][1] for shard in near])
        bound = np.inf if len(dist) < n else float(np.partition(dist, n - 1)[n - 1])
        for i, shard in enumerate(near):
            rows, d = shard[p]
            out[i].append((rows[d <= bound], d[d <= bound]))
    return out

