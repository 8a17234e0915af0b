"""SMoFinder: find similar passages in motion-capture libraries.

The public API, imported lazily: ``import smofinder`` loads none of numpy,
h5py or numba until a name that needs them is first used, so that the
command line's ``--help`` is instant.  The data flow, one subpackage a step:
:mod:`smofinder.formats` (files → plain data) → :mod:`smofinder.kinematics`
→ :mod:`smofinder.feature` (features, distance, landmarks) →
:mod:`smofinder.index` (shards, M-tree) → :mod:`smofinder.query` →
:mod:`smofinder.pipeline` (ingest, lifecycle) → :mod:`smofinder.service`
(:class:`Index`) → :mod:`smofinder.cli` and :mod:`smofinder.web`.

The API is :class:`Index` (``Index.build``, ``Index.open``, ``ingest``, ``reindex``,
``verify``, ``query``, ``export``: docs/python-api.md); ``build_index``, ``ingest``,
``reindex``, ``verify_index`` and ``open_index`` are its older names, kept working.
"""
from __future__ import annotations

from importlib import import_module

from smofinder.core.constants import VERSION as __version__

_WHERE = {
    "read_amc": "smofinder.formats.amc", "Motion": "smofinder.formats.amc",
    "read_asf": "smofinder.formats.asf", "Bone": "smofinder.formats.asf", "Skeleton": "smofinder.formats.asf",
    "BVHMotion": "smofinder.formats.bvh", "BVHOptions": "smofinder.formats.bvh", "BVHSkeleton": "smofinder.formats.bvh",
    "read_bvh": "smofinder.motions.load", "positions": "smofinder.motions.load",
    "FormatError": "smofinder.core.errors", "SkeletonMismatch": "smofinder.core.errors",
    "global_rotations": "smofinder.kinematics.asf",
    "features": "smofinder.feature.kinds",
    "FEATURE_KINDS": "smofinder.feature.weights", "chain_weights": "smofinder.feature.weights",
    "feature_columns": "smofinder.feature.weights", "feature_weights": "smofinder.feature.weights",
    "distance": "smofinder.feature.distance", "segment": "smofinder.feature.segment",
    "Index": "smofinder.service",
    # the older names of Index.open, Index.build, Index.ingest, Index.reindex and Index.verify
    "open_index": "smofinder.service", "build_index": "smofinder.pipeline.lifecycle",
    "ingest": "smofinder.pipeline.lifecycle", "reindex": "smofinder.pipeline.lifecycle",
    "verify_index": "smofinder.pipeline.lifecycle",
    "Match": "smofinder.query.select",
    "export_passage": "smofinder.motions.export",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    if name in _WHERE:
        value = getattr(import_module(_WHERE[name]), name)
        globals()[name] = value  # found once, then an ordinary attribute
        return value
    raise AttributeError(f"module 'smofinder' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))
