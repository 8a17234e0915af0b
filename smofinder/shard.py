"""HDF5 shards: a set of whole motions, their landmarks and their M-tree.

A shard is written once (:func:`write_shard`, under a temporary name,
flushed, then renamed) and read whole into memory (:class:`Shard`).  The
layout, format version 1 (also documented in the README):

Root attributes
    ``format`` = ``"smofinder-shard"``, ``format_version`` = 1 (int),
    ``delta`` (float64), ``feature`` (str), ``feature_bones`` (str array),
    ``feature_columns`` (str array), ``weights`` (float64 ``(D,)``),
    ``smofinder_version`` (str), ``created`` (ISO 8601 UTC str).
``/motions`` — one row per motion, every dataset ``(n_motions,)``
    ``id`` int64 (index-wide id), ``name`` str (e.g. ``16_01``), ``path`` str
    (source AMC, absolute), ``skeleton`` str (ASF path), ``sha256`` str (of
    the AMC bytes), ``n_frames`` int64, ``first_frame`` int64 (file number of
    row 0, 1 for CMU), ``fps`` float64, ``lm_start`` int64 (first row in
    ``/landmarks``), ``lm_count`` int64.
``/landmarks`` — in motion order, so a motion's landmarks are one slice
    ``features`` float32 ``(n_landmarks, D)`` (unscaled feature vectors),
    ``motion`` int64 (row in ``/motions``), ``frame`` int64 (0-based frame of
    the motion), ``span`` int64 (frames the landmark stands for).
``/mtree``
    the datasets of :meth:`MTree.to_arrays` over ``features · sqrt(weights)``
    (see :mod:`smofinder.mtree`).
"""
from __future__ import annotations

import datetime as _dt
import os
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from .mtree import MTree

FORMAT = "smofinder-shard"
FORMAT_VERSION = 1
MOTION_FIELDS = {
    "id": np.int64, "name": str, "path": str, "skeleton": str, "sha256": str,
    "n_frames": np.int64, "first_frame": np.int64, "fps": np.float64,
    "lm_start": np.int64, "lm_count": np.int64,
}


class ShardError(RuntimeError):
    """A shard file that is missing, damaged or of another format."""


@dataclass
class MotionRecord:
    """One processed motion, ready to be written: its table row and landmarks
    (``features`` ``(n_landmarks, D)``, ``frames`` and ``spans`` ``(n_landmarks,)``)."""

    name: str
    path: str
    skeleton: str
    sha256: str
    n_frames: int
    first_frame: int
    fps: float
    features: np.ndarray
    frames: np.ndarray
    spans: np.ndarray


@dataclass(frozen=True)
class FeatureSpec:
    """What a shard's landmarks are: feature kind, δ, columns and weights."""

    feature: str
    delta: float
    feature_bones: tuple[str, ...]
    feature_columns: tuple[str, ...]
    weights: np.ndarray

    def compatible(self, other: "FeatureSpec") -> bool:
        return (self.feature == other.feature and self.delta == other.delta
                and self.feature_columns == other.feature_columns
                and np.allclose(self.weights, other.weights))


def write_shard(path: str | Path, records: list[MotionRecord], spec: FeatureSpec,
                first_id: int, capacity: int = 32) -> None:
    """Write ``records`` as one shard at ``path``, atomically (temp file, fsync, rename)."""
    from . import __version__

    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    n_lm = [len(r.frames) for r in records]
    lm_start = np.concatenate(([0], np.cumsum(n_lm)[:-1])).astype(np.int64) if records else np.zeros(0, np.int64)
    dim = len(spec.feature_columns)
    feats = np.concatenate([r.features for r in records]).astype(np.float32) if records else np.zeros((0, dim), np.float32)
    tree = MTree.build(feats * np.sqrt(spec.weights), capacity=capacity)
    str_dt = h5py.string_dtype()
    try:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["delta"] = float(spec.delta)
            f.attrs["feature"] = spec.feature
            f.attrs["feature_bones"] = np.array(spec.feature_bones, dtype=str_dt)
            f.attrs["feature_columns"] = np.array(spec.feature_columns, dtype=str_dt)
            f.attrs["weights"] = np.asarray(spec.weights, dtype=np.float64)
            f.attrs["smofinder_version"] = __version__
            f.attrs["created"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
            m = f.create_group("motions")
            columns = {
                "id": np.arange(first_id, first_id + len(records)),
                "lm_start": lm_start, "lm_count": np.array(n_lm, dtype=np.int64),
            }
            for field, dtype in MOTION_FIELDS.items():
                data = columns.get(field)
                if data is None:
                    data = [getattr(r, field) for r in records]
                if dtype is str:
                    m.create_dataset(field, data=np.array(data, dtype=object), dtype=str_dt)
                else:
                    m.create_dataset(field, data=np.array(data, dtype=dtype).reshape(-1))
            lm = f.create_group("landmarks")
            lm.create_dataset("features", data=feats)
            lm.create_dataset("motion", data=np.repeat(np.arange(len(records)), n_lm).astype(np.int64))
            lm.create_dataset("frame", data=np.concatenate([r.frames for r in records]).astype(np.int64) if records else np.zeros(0, np.int64))
            lm.create_dataset("span", data=np.concatenate([r.spans for r in records]).astype(np.int64) if records else np.zeros(0, np.int64))
            t = f.create_group("mtree")
            for name, arr in tree.to_arrays().items():
                t.create_dataset(name, data=arr)
            f.flush()
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


class Shard:
    """A shard read into memory.

    ``motions`` maps each ``/motions`` field to its array; ``features``
    ``(n_landmarks, D)`` float32, ``motion``, ``frame``, ``span``
    ``(n_landmarks,)``; ``tree`` the M-tree over ``scaled``
    (= ``features · sqrt(weights)``)."""

    def __init__(self, path: str | Path):
        self.path = str(path)
        try:
            with h5py.File(self.path, "r") as f:
                if f.attrs.get("format") != FORMAT:
                    raise ShardError(f"{self.path}: not a SMoFinder shard")
                version = int(f.attrs.get("format_version", -1))
                if version != FORMAT_VERSION:
                    raise ShardError(f"{self.path}: shard format version {version}, this SMoFinder reads {FORMAT_VERSION}")
                self.spec = FeatureSpec(
                    feature=str(f.attrs["feature"]), delta=float(f.attrs["delta"]),
                    feature_bones=tuple(str(s) for s in f.attrs["feature_bones"]),
                    feature_columns=tuple(str(s) for s in f.attrs["feature_columns"]),
                    weights=np.asarray(f.attrs["weights"], dtype=np.float64),
                )
                self.motions = {k: _read_column(f["motions"][k]) for k in MOTION_FIELDS}
                lm = f["landmarks"]
                self.features = lm["features"][...]
                self.motion = lm["motion"][...]
                self.frame = lm["frame"][...]
                self.span = lm["span"][...]
                arrays = {k: v[...] for k, v in f["mtree"].items()}
        except (OSError, KeyError) as e:
            raise ShardError(f"{self.path}: cannot read shard ({e})") from None
        self.scaled = self.features.astype(np.float64) * np.sqrt(self.spec.weights)
        self.tree = MTree.from_arrays(self.scaled, arrays)
        self.order_key = self.key(self.motion, self.frame)  # increasing: landmarks are in motion order

    @staticmethod
    def key(motion, frame):
        """One sortable int64 per (motion row, frame): landmark rows by frame are a searchsorted away."""
        return np.asarray(motion, dtype=np.int64) << 32 | np.asarray(frame, dtype=np.int64)

    @property
    def n_motions(self) -> int:
        return len(self.motions["id"])

    @property
    def n_landmarks(self) -> int:
        return len(self.frame)


def _read_column(ds: h5py.Dataset) -> np.ndarray:
    if h5py.check_string_dtype(ds.dtype) is not None:
        return np.array(ds.asstr()[...], dtype=object)
    return ds[...]
