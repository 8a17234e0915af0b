"""The ingest worker: one motion file in, its landmarks out.

:func:`process_motion` reads one motion file (AMC with its ASF, or BVH),
computes its features, segments them into landmarks and returns the
:class:`~smofinder.index.shard.MotionRecord` a shard stores;
:func:`process_safely` is the form the parallel workers of
:mod:`smofinder.pipeline.lifecycle` run, which never raises for bad input.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from smofinder.errors import FormatError, SkeletonMismatch
from smofinder.feature.kinds import features
from smofinder.feature.segment import segment
from smofinder.feature.weights import feature_columns, feature_weights
from smofinder.formats.bvh import BVHOptions
from smofinder.formats.library import relative_name
from smofinder.index.shard import FeatureSpec, MotionRecord
from smofinder.load import AnySkeleton, read_motion, stored_fields


def feature_spec(skeleton: AnySkeleton, feature: str, delta: float) -> FeatureSpec:
    return FeatureSpec(feature, float(delta), skeleton.feature_bones,
                       feature_columns(skeleton, feature), feature_weights(skeleton, feature))


def process_motion(amc: str, asf: str, feature: str, delta: float, fps: float,
                   bvh: BVHOptions | None = None) -> MotionRecord:
    """Parse one motion file and segment it: the worker of :mod:`smofinder.pipeline.lifecycle`.
    ``amc`` is an AMC file with its skeleton ``asf`` read at ``fps``, or a BVH
    file (``asf`` the same file) read with ``bvh``."""
    data = Path(amc).read_bytes()
    skeleton, motion = read_motion(amc, asf, fps, bvh, data=data)
    spec = feature_spec(skeleton, feature, delta)
    feats = features(skeleton, motion, feature)
    frames, spans = segment(feats, spec.weights, delta)
    return MotionRecord(
        name=relative_name(amc), path=str(Path(amc).resolve()), skeleton=str(Path(asf).resolve()),
        sha256=hashlib.sha256(data).hexdigest(), n_frames=motion.n_frames, first_frame=motion.first_frame,
        fps=float(motion.fps), features=feats[frames].astype(np.float32), frames=frames, spans=spans,
        **stored_fields(skeleton),
    )


def process_safely(amc: str, asf: str | None, feature: str, delta: float, fps: float,
                    bvh: BVHOptions | None = None):
    """``(record, None)`` or ``(None, "file:line: reason")``; never raises for bad input."""
    try:
        if asf is None:
            raise FormatError(amc, None, "missing skeleton")
        return process_motion(amc, asf, feature, delta, fps, bvh), None
    except (FormatError, SkeletonMismatch, OSError) as e:
        return None, str(e)
    except ValueError as e:
        return None, f"{amc}: {e}"
    except Exception as e:  # one strange file must not stop a whole library
        return None, f"{amc}: cannot index it ({type(e).__name__}: {e})"
