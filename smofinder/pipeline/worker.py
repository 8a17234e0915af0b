"""The ingest worker: one motion file in, its landmarks out.

:func:`process_motion` reads one motion file (AMC with its ASF, or BVH),
computes its features, segments them into landmarks and returns the
:class:`~smofinder.index.shard.MotionRecord` a shard stores;
:func:`process_safely` is the form the parallel workers run, which never
raises for bad input; :func:`process_files` fans the files of a run out to
them (step 4 of :mod:`smofinder.pipeline.lifecycle`).
"""
from __future__ import annotations

import hashlib
import time
from pathlib import Path
from typing import Callable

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
    """Parse and segment ``todo`` in parallel, sorted by path; bad files go to ``report.failures``."""
    records = []
    if len(todo) > 1:
        from joblib import delayed

        results = backend.parallel(return_as="generator")(
            delayed(process_safely)(f.path, f.skeleton, feature, delta, fps, bvh) for f in todo)
    else:  # starting workers would take longer than the file
        results = (process_safely(f.path, f.skeleton, feature, delta, fps, bvh) for f in todo)
    for done, (record, error) in enumerate(results, 1):
        f = todo[done - 1]
        if error:
            report.failures.append(error)
        else:
            record.skeleton_sha256 = f.key[2]
            records.append(record)
        if progress:
            progress(done, len(todo))
    return sorted(records, key=lambda r: r.path)
