"""The ingest worker: one motion file in, its landmarks out.

:func:`process_motion` reads one motion file (AMC with its ASF, or BVH),
computes its features, segments them into landmarks and returns the
:class:`~smofinder.index.shard.MotionRecord` a shard stores;
:func:`process_safely` is the form the parallel workers run, which never
raises for bad input; :func:`process_files` fans the files of a run out to
them, this process among them (step 4 of :mod:`smofinder.pipeline.lifecycle`).
"""
from __future__ import annotations

import hashlib
import os
import sys
import time
from collections import deque
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from smofinder.core.clock import Clock
from smofinder.core.errors import FormatError, SkeletonMismatch
from smofinder.feature.kinds import checked_features
from smofinder.feature.segment import segment
from smofinder.feature.weights import feature_columns, feature_weights
from smofinder.formats.bvh import BVHOptions
from smofinder.formats.library import file_of, relative_name, resolved
from smofinder.index.shard import FeatureSpec, MotionRecord, sample_stride
from smofinder.motions.load import AnySkeleton, read_motion, require_finite, stored_fields
from smofinder.core.backend import Backend
from smofinder.pipeline.options import BuildReport


def feature_spec(skeleton: AnySkeleton, feature: str, delta: float) -> FeatureSpec:
    return FeatureSpec(feature, float(delta), skeleton.feature_bones,
                       feature_columns(skeleton, feature), feature_weights(skeleton, feature))


def process_motion(path: str, skeleton: str, feature: str, delta: float, fps: float,
                   bvh: BVHOptions | None = None, timings: dict | None = None) -> MotionRecord:
    """Parse one motion file and segment it: ``path`` is an AMC file with its
    ASF file ``skeleton``, read at ``fps``, or a BVH file (``skeleton`` the same
    file) read with ``bvh``.  ``timings``, if given, receives the CPU seconds
    of ``read`` (the bytes and their SHA-256), ``parse``, ``features`` and ``segment``.
    Features that are not finite are the file's error (:func:`checked_features`), never a record."""
    clock = Clock(timings, time.process_time)
    data = Path(file_of(path)).read_bytes()
    sha256 = hashlib.sha256(data).hexdigest()
    clock.lap("read")
    sk, motion = read_motion(path, skeleton, fps, bvh, data=data)
    clock.lap("parse")
    spec = feature_spec(sk, feature, delta)
    feats = checked_features(sk, motion, feature)  # finite, or the file's error
    clock.lap("features")
    frames, spans = segment(feats, spec.weights, delta)
    landmarks = feats[frames].astype(np.float32)
    require_finite(landmarks, motion, "landmark features (float32)", rows=frames)  # what the shard stores
    clock.lap("segment")
    return MotionRecord(
        name=relative_name(path), path=resolved(path), skeleton=resolved(skeleton),
        sha256=sha256, n_frames=motion.n_frames, first_frame=motion.first_frame,
        fps=float(motion.fps), features=landmarks, frames=frames, spans=spans, **stored_fields(sk),
        samples=feats[::sample_stride(motion.fps)].astype(np.float32),
    )


def process_safely(path: str, skeleton: str | None, feature: str, delta: float, fps: float,
                   bvh: BVHOptions | None = None):
    """``(record, None)`` or ``(None, "file:line: reason")``; never raises for bad input."""
    try:
        if skeleton is None:
            raise FormatError(path, None, "missing skeleton")
        return process_motion(path, skeleton, feature, delta, fps, bvh), None
    except (FormatError, SkeletonMismatch, OSError) as e:
        return None, str(e)
    except ValueError as e:
        return None, f"{path}: {e}"
    except Exception as e:  # one strange file must not stop a whole library
        return None, f"{path}: cannot index it ({type(e).__name__}: {e})"


def process_files(todo: list, feature: str, delta: float, fps: float, backend: Backend,
             progress: Callable[[int, int], None] | None, report: BuildReport, bvh: BVHOptions) -> list[MotionRecord]:
    """Parse and segment ``todo`` in parallel, sorted by path; bad files go to ``report.failures``.

    On ``loky`` with ``jobs`` ≥ 2 this process is one of the workers
    (:func:`alongside`): it starts on the files at once, while ``jobs − 1``
    helper processes start, and has its numba kernels loaded already for the
    write that follows; other backends run every file through ``joblib``."""
    records = []
    args = lambda f: (f.path, f.skeleton, feature, delta, fps, bvh)  # noqa: E731
    if len(todo) < 2 or (backend.name == "loky" and backend.jobs < 2):  # starting workers would cost more
        results = ((f, process_safely(*args(f))) for f in todo)
    elif backend.name == "loky":
        results = alongside(todo, args, backend.jobs - 1)
    else:
        from joblib import delayed

        order = largest_first(todo)
        results = zip(order, backend.parallel(return_as="generator")(delayed(process_safely)(*args(f)) for f in order))
    for done, (f, (record, error)) in enumerate(results, 1):
        if error:
            report.failures.append(error)
        else:
            record.skeleton_sha256 = f.key[2]
            records.append(record)
        if progress:
            progress(done, len(todo))
    return sorted(records, key=lambda r: r.path)


def largest_first(todo: list) -> list:
    """``todo`` by file size, largest first, so that no long file is left for
    the end while the other workers wait (a take counts its file's size)."""
    def size(f) -> int:
        try:
            return os.stat(file_of(f.path)).st_size
        except OSError:
            return 0
    return sorted(todo, key=size, reverse=True)


def alongside(todo: list, args: Callable, helpers: int, ahead: int = 2) -> Iterator[tuple]:
    """``(file, process_safely(*args(file)))`` for every file of ``todo``, as
    they finish: ``helpers`` processes (:func:`_helpers`) take the largest
    files first, at most ``ahead`` each queued, and this process takes the
    smallest in between, so that it returns soon to queue more.

    Why (``bench/ingest.py``): a fresh worker process costs 0.8 s of CPU
    before its first file (starting Python, importing SMoFinder, loading
    numba's cached kernels) and 1.5–2.7 s of wall time on a loaded machine,
    while the parent of a joblib run only waits; two joblib workers indexed
    CMU slower than this process alone."""
    from concurrent.futures import FIRST_COMPLETED, wait

    pending = deque(largest_first(todo))
    if pending:  # the smallest file first, here: its kernels are loaded before any helper forks
        f = pending.pop()
        yield f, process_safely(*args(f))
    executor, own = _helpers(helpers)
    running: dict = {}
    try:
        while pending or running:
            while pending and len(running) < ahead * helpers:
                f = pending.popleft()
                running[executor.submit(process_safely, *args(f))] = f
            if pending:
                f = pending.pop()
                yield f, process_safely(*args(f))
                finished = [x for x in running if x.done()]
            else:
                finished = wait(running, return_when=FIRST_COMPLETED).done
            for x in finished:
                yield running.pop(x), x.result()
    finally:
        if own:
            executor.shutdown(wait=True, cancel_futures=True)


def _helpers(n: int):
    """``(executor, whether to shut it down after)``: ``n`` processes forked
    from this one, which has imported SMoFinder and loaded the kernels already
    (a helper's first file 1.07 s into a run before, when it started Python
    and loaded them itself), or, where forking is unsafe (a thread besides this
    one: the web app's, a caller's) or impossible, joblib's reusable loky
    executor, which a long-lived caller starts once."""
    import threading

    if threading.active_count() == 1 and sys.platform.startswith("linux"):
        return forked_helpers(n), True
    from joblib.executor import get_memmapping_executor  # joblib's own reusable executor: loky's would replace it

    return get_memmapping_executor(n), False


def forked_helpers(n: int):
    """A pool of ``n`` processes forked from this one (Linux), each started by :func:`_forked`."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    return ProcessPoolExecutor(n, mp_context=multiprocessing.get_context("fork"), initializer=_forked,
                               initargs=(os.getpid(),))


def _forked(writer: int) -> None:
    """A forked helper's start: it dies with this process (``kill -9`` of the
    writer included: Linux's parent-death signal) and closes the writer lock it
    inherited, so that the lock is the writer's alone (:mod:`~smofinder.pipeline.lock`)."""
    import ctypes
    import signal

    from smofinder.pipeline.lock import close_in_child

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass
    if os.getppid() != writer:  # the writer died before the signal was set
        os._exit(1)
    close_in_child()

