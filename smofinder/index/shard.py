"""HDF5 shards: a set of whole motions, their landmarks and their M-tree.

A shard is written once (:func:`write_shard`, under a temporary name,
flushed, then renamed) and opened by :class:`Shard`, which memory-maps its
large arrays (the M-tree's points and tables, the landmarks' columns) and
reads the rest.  The layout, format version 4 (documented in docs/storage.md,
which a test keeps in step; versions 1, without the projection tables, 2,
without ``/frames``, and 3, with the unscaled ``/landmarks/features``
instead of ``/mtree/points``, are still read):

Root attributes
    ``format`` = ``"smofinder-shard"``, ``format_version`` = 4 (int),
    ``delta`` (float64), ``feature`` (str), ``feature_bones`` (str array),
    ``feature_columns`` (str array), ``weights`` (float64 ``(D,)``),
    ``smofinder_version`` (str), ``created`` (ISO 8601 UTC str).
``/motions`` — one row per motion, every dataset ``(n_motions,)``
    ``id`` int64 (index-wide id), ``name`` str (e.g. ``16_01``), ``path`` str
    (source AMC, absolute), ``skeleton`` str (ASF path), ``sha256`` str (of
    the AMC bytes), ``skeleton_sha256`` str (of the ASF bytes; absent in
    shards written before it existed, read as ``""``), ``n_frames`` int64, ``first_frame`` int64 (file number of
    row 0, 1 for CMU), ``fps`` float64, ``lm_start`` int64 (first row in
    ``/landmarks``), ``lm_count`` int64; ``format`` str (``amc`` or ``bvh``),
    ``mapping`` str (of a BVH motion: the skeleton mapping, a shipped name or
    a mapping file's path; ``""`` for AMC), ``up`` str (the file's up axis,
    ``+y``, ``+z`` …) — these three absent in older shards, read as ``amc``,
    ``""``, ``+y``.  For a BVH motion ``path`` and ``skeleton`` are both the
    BVH file, ``first_frame`` is 2 when its T-pose row 1 was dropped.
``/landmarks`` — in motion order, so a motion's landmarks are one slice
    ``motion`` int64 (row in ``/motions``), ``frame`` int64 (0-based frame of
    the motion), ``span`` int64 (frames the landmark stands for); up to
    version 3 also ``features`` float32 ``(n_landmarks, D)`` (unscaled).
``/mtree``
    the datasets of :meth:`MTree.to_arrays` and of :meth:`MTree.tables` (the
    projection tables its search prunes with; version 2 on), and (version 4)
    ``points`` float32 ``(E, D)``: every entry's object, the landmark's
    *point* ``features · sqrt(weights)`` rounded to float32
    (:func:`landmark_points`), entry after entry — the one stored copy of the
    landmarks' features, read by the search and DTW where it lies.
``/frames`` (version 3) — every motion's frame features sampled every
    ``stride`` frames (0, stride, 2·stride …), for the query's second stage
    (:mod:`smofinder.query.refine`): ``values`` uint16 ``(n_samples, D)``,
    feature ``offset + scale · value`` with the motion's ``offset`` and
    ``scale`` float64 ``(n_motions, D)``; per motion ``start`` (first row in ``values``),
    ``count`` and ``stride`` int64 ``(n_motions,)``; ``stride`` is
    :data:`~smofinder.core.constants.SAMPLE_STEP` frames at 120 Hz in the motion's
    frames (at least 1).

Opening a shard of version 4 computes nothing the build could store: it
checks the file's checksum, reads the motion table's numbers and paths, maps
the large arrays and checks them (:func:`~smofinder.index.reader.check_shard`);
the other string columns are read when first asked for.  A shard of an older
version is read whole and its points made as version 4 makes them, so both
answer alike.

Shard files are immutable and uniquely named, so a :class:`Shard` pickles as
a reference to its file: a worker process (loky, Dask) that receives one reads
the file itself, once (:func:`shared_shard`).
"""
from __future__ import annotations

import datetime as _dt
import io
import json
import math
import mmap
import os
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cached_property, lru_cache
from pathlib import Path
from typing import Iterator, Sequence

import h5py
import numpy as np

from smofinder.core.constants import FEATURE_REVISION, REFERENCE_FPS, SAMPLE_STEP, VERSION
from smofinder.core.faults import crash_point
from smofinder.feature.distance import code_distances
from smofinder.index.manifest import checksum_algorithm, checksum_of, file_checksum
from smofinder.index.mtree import MTree
from smofinder.core.errors import ShardError, one_line, writing

FORMAT = "smofinder-shard"
FORMAT_VERSION = 4  # 2: /mtree holds the projection tables; 3: /frames; 4: /mtree/points; 1-3 are still read (docs/storage.md)
READABLE_VERSIONS = (1, 2, 3, 4)
SHARED_CACHE = 256  # shards a worker process keeps in memory
ALIGNMENT = 64  # bytes: every dataset starts at a multiple of it, so that arrays mapped on the file are aligned
MOTION_FIELDS = {
    "id": np.int64, "name": str, "path": str, "skeleton": str, "sha256": str, "skeleton_sha256": str,
    "n_frames": np.int64, "first_frame": np.int64, "fps": np.float64,
    "lm_start": np.int64, "lm_count": np.int64, "format": str, "mapping": str, "up": str,
}
ADDED_FIELDS = {"skeleton_sha256": "", "format": "amc", "mapping": "", "up": "+y"}  # value in older shards
EAGER_FIELDS = ("path",)  # string columns read at open (the checks need them), stored fixed-length; the others when asked for


@dataclass
class MotionRecord:
    """One processed motion, ready to be written: its table row, landmarks
    (``features`` ``(n_landmarks, D)``, ``frames`` and ``spans``
    ``(n_landmarks,)``) and ``samples``, the features of frames 0, s, 2s …
    (``s`` = :func:`sample_stride`), ``(n_samples, D)`` float32 (``None``:
    not known, from a shard older than format 3).  ``points``: the landmarks'
    points as a shard stores them (:func:`landmark_points`), when the record
    was read from one, so that a rewritten shard holds the same bits."""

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
    skeleton_sha256: str = ""
    format: str = "amc"
    mapping: str = ""
    up: str = "+y"
    samples: np.ndarray | None = None
    points: np.ndarray | None = None


def landmark_points(features: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Landmark features ``(n, D)`` as the M-tree and DTW read them:
    ``features · sqrt(weights)``, computed in float64 and rounded to float32."""
    return (np.asarray(features, dtype=np.float64) * np.sqrt(weights)).astype(np.float32)


def landmark_features(points: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """The inverse of :func:`landmark_points`: ``points / sqrt(weights)`` ``(n, D)`` float32,
    within float32 rounding of the features the points were made from."""
    return (np.asarray(points, dtype=np.float64) / np.sqrt(weights)).astype(np.float32)


def sample_stride(fps: float) -> int:
    """Frames between two stored samples of a motion at ``fps``: :data:`SAMPLE_STEP` at 120 Hz."""
    return max(1, round(SAMPLE_STEP * fps / REFERENCE_FPS))


@dataclass(frozen=True)
class FeatureSpec:
    """What a shard's landmarks are: feature kind, δ, columns and weights."""

    feature: str
    delta: float
    feature_bones: tuple[str, ...]
    feature_columns: tuple[str, ...]
    weights: np.ndarray
    revision: int = FEATURE_REVISION

    def compatible(self, other: "FeatureSpec") -> bool:
        return (self.feature == other.feature and self.delta == other.delta
                and self.feature_columns == other.feature_columns and self.revision == other.revision
                and np.allclose(self.weights, other.weights))


def write_shard(path: str | Path, records: list[MotionRecord], spec: FeatureSpec,
                ids: Sequence[int], capacity: int = 32) -> None:
    """Write ``records`` (with motion ids ``ids``, one each) as one shard at
    ``path``, atomically (temp file, fsync, rename)."""
    if len(ids) != len(records):
        raise ValueError(f"{len(ids)} motion ids for {len(records)} motions")
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    n_lm = [len(r.frames) for r in records]
    lm_start = np.concatenate(([0], np.cumsum(n_lm)[:-1])).astype(np.int64) if records else np.zeros(0, np.int64)
    dim = len(spec.feature_columns)
    points = (np.concatenate([r.points if r.points is not None else landmark_points(r.features, spec.weights)
                              for r in records]) if records else np.zeros((0, dim), np.float32))
    tree = MTree.build(points, capacity=capacity)
    str_dt = h5py.string_dtype()
    image = io.BytesIO()  # built in memory, written by plain writes: a full disk is an OSError, not an h5py crash
    try:
        with h5py.File(image, "w", alignment_threshold=1, alignment_interval=ALIGNMENT) as f:
            f.attrs["format"] = FORMAT
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["delta"] = float(spec.delta)
            f.attrs["feature"] = spec.feature
            f.attrs["feature_bones"] = np.array(spec.feature_bones, dtype=str_dt)
            f.attrs["feature_columns"] = np.array(spec.feature_columns, dtype=str_dt)
            f.attrs["weights"] = np.asarray(spec.weights, dtype=np.float64)
            f.attrs["feature_revision"] = int(spec.revision)
            f.attrs["smofinder_version"] = VERSION
            f.attrs["created"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
            m = f.create_group("motions")
            columns = {
                "id": np.asarray(ids, dtype=np.int64),
                "lm_start": lm_start, "lm_count": np.array(n_lm, dtype=np.int64),
            }
            for field, dtype in MOTION_FIELDS.items():
                data = columns.get(field)
                if data is None:
                    data = [getattr(r, field) for r in records]
                if field in EAGER_FIELDS:  # fixed-length UTF-8, read at open as one array
                    raw = [v.encode("utf-8") for v in data]
                    width = max(map(len, raw), default=0) or 1
                    m.create_dataset(field, data=np.array(raw, dtype=h5py.string_dtype("utf-8", width)))
                elif dtype is str:
                    m.create_dataset(field, data=np.array(data, dtype=object), dtype=str_dt)
                else:
                    m.create_dataset(field, data=np.array(data, dtype=dtype).reshape(-1))
            lm = f.create_group("landmarks")
            lm.create_dataset("motion", data=np.repeat(np.arange(len(records)), n_lm).astype(np.int64))
            lm.create_dataset("frame", data=np.concatenate([r.frames for r in records]).astype(np.int64) if records else np.zeros(0, np.int64))
            lm.create_dataset("span", data=np.concatenate([r.spans for r in records]).astype(np.int64) if records else np.zeros(0, np.int64))
            t = f.create_group("mtree")
            for name, arr in {**tree.to_arrays(), **tree.tables()}.items():
                t.create_dataset(name, data=arr)
            t.create_dataset("points", data=tree.entry_points)
            if all(r.samples is not None for r in records):
                _write_frames(f.create_group("frames"), records, dim)
            f.attrs["layout"] = shard_layout(f)
        with writing(path), open(tmp, "wb") as fh:
            fh.write(image.getbuffer())
            fh.flush()
            os.fsync(fh.fileno())
        crash_point("shard-temp")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def shard_layout(f: h5py.File) -> str:
    """The ``layout`` attribute: JSON, dataset path -> ``[byte offset, dtype, shape]`` of its
    values in the file (offset and dtype ``null`` where they are not stored as one block of
    fixed-size values), so that a reader maps them without opening each dataset."""
    layout = {}

    def note(name: str, obj) -> None:
        if isinstance(obj, h5py.Dataset):
            offset, dtype = obj.id.get_offset(), obj.dtype
            block = offset is not None and dtype.kind in "biufS"
            layout[name] = [int(offset) if block else None, dtype.str if block else None, list(obj.shape)]

    f.visititems(note)
    return json.dumps(layout, separators=(",", ":"))


def _write_frames(g: h5py.Group, records: list[MotionRecord], dim: int) -> None:
    """``/frames``: the records' samples, quantized to uint16 per motion and column
    (so that a motion's samples do not depend on the shard it is in)."""
    offset, scale, codes = np.zeros((len(records), dim)), np.ones((len(records), dim)), []
    for i, r in enumerate(records):
        values = np.asarray(r.samples, dtype=np.float64)
        if len(values):
            offset[i] = values.min(axis=0)
            span = values.max(axis=0) - offset[i]
            scale[i] = np.where(span > 0, span / 65535.0, 1.0)
        codes.append(np.rint((values - offset[i]) / scale[i]).astype(np.uint16))
    g.create_dataset("values", data=np.concatenate(codes) if codes else np.zeros((0, dim), np.uint16))
    g.create_dataset("offset", data=offset)
    g.create_dataset("scale", data=scale)
    count = np.array([len(r.samples) for r in records], dtype=np.int64)
    g.create_dataset("start", data=np.concatenate(([0], np.cumsum(count)[:-1])).astype(np.int64))
    g.create_dataset("count", data=count)
    g.create_dataset("stride", data=np.array([sample_stride(r.fps) for r in records], dtype=np.int64))


@dataclass
class FramesIndex:
    """What of ``/frames`` is read at opening, so that the shard check can hold it
    to the motion table: per motion row ``start``, ``count``, ``stride``,
    ``offset`` and ``scale`` ``(n_motions, D)``, and the shape of ``values``
    (the samples themselves are read at a process's first query)."""

    start: np.ndarray
    count: np.ndarray
    stride: np.ndarray
    offset: np.ndarray
    scale: np.ndarray
    values_shape: tuple[int, ...]

    @classmethod
    def read(cls, g: h5py.Group, view: "_FileMap") -> "FramesIndex":
        return cls(*(view.array(g, k) for k in ("start", "count", "stride", "offset", "scale")), view.shape(g, "values"))


@dataclass
class Samples:
    """A shard's ``/frames``, converted where and when they are read: ``codes``
    ``(n_samples, D)`` uint16 as stored (on the file's memory map), per motion
    row ``offset`` and ``scale`` ``(n_motions, D)`` that make them features
    (scaled by ``sqrt(weights)`` for :attr:`Shard.samples`), ``start``,
    ``count`` and ``stride`` (frames between samples)."""

    codes: np.ndarray
    offset: np.ndarray
    scale: np.ndarray
    start: np.ndarray
    count: np.ndarray
    stride: np.ndarray

    def motion_of(self, rows: np.ndarray) -> np.ndarray:
        """The motion row of each sample row ``rows`` (a motion without samples shares its start)."""
        return np.searchsorted(self.start, rows, side="right") - 1

    def take(self, rows: np.ndarray) -> np.ndarray:
        """The values ``(…, D)`` float64 of sample rows ``rows`` (any shape), converted from their codes."""
        rows = np.asarray(rows, dtype=np.int64)
        motion = self.motion_of(rows)
        return self.offset[motion] + self.scale[motion] * self.codes[rows]

    def distances(self, a: np.ndarray, rows: np.ndarray, motion: np.ndarray | None = None) -> np.ndarray:
        """The L2 distances ``(n, len(rows))`` of every row of ``a`` ``(n, D)`` to
        sample rows ``rows`` (of motion rows ``motion``, when the caller knows them):
        ``frame_distances(a, take(rows))``, converting one row at a time
        (:func:`~smofinder.feature.distance.code_distances`)."""
        rows = np.ascontiguousarray(rows, dtype=np.int64)
        motion = self.motion_of(rows) if motion is None else np.ascontiguousarray(motion, dtype=np.int64)
        return code_distances(np.ascontiguousarray(a, dtype=np.float64), self.codes, self.offset, self.scale,
                              motion, rows)

    @property
    def values(self) -> np.ndarray:
        """Every sample's values ``(n_samples, D)`` float64 (all converted: for copying a shard, not for queries)."""
        return self.take(np.arange(len(self.codes)))


class Shard:
    """An opened shard.

    ``motions`` maps each ``/motions`` field to its array (a string column
    other than ``path`` is read when first asked for); ``motion``, ``frame``,
    ``span`` ``(n_landmarks,)``; ``tree`` the M-tree over the landmarks'
    points (:func:`landmark_points`), which it holds in entry order
    (:attr:`MTree.entry_points`, float32, memory-mapped from the file).
    With ``checksum`` (the manifest's ``ALGORITHM:HEX``), the file's bytes
    are checked first (``mapped``: the file as :func:`map_shard` mapped and
    checked it already); any damage raises :class:`ShardError` naming the file."""

    def __init__(self, path: str | Path, checksum: str | None = None, mapped: "_FileMap | None" = None):
        self.path = str(path)
        self.checksum = checksum
        self._map = view = mapped if mapped is not None else map_shard(self.path, checksum)
        try:
            with h5py.File(self.path, "r") as f:
                self.format_version = _check_format(f, self.path)
                if "layout" in f.attrs:  # (format 4; without it, each dataset is found with h5py)
                    view.layout = _parse_layout(f.attrs["layout"], len(view.map) if view.map is not None else 0)
                self.spec = _read_spec(f)
                self.motions = MotionTable(self.path, f["motions"], view, self._file)
                lm = f["landmarks"]
                self.motion, self.frame, self.span = (view.array(lm, k) for k in ("motion", "frame", "span"))
                g = f["mtree"]
                arrays = {k: view.array(g, k) for k in g if k != "points"}
                if self.format_version >= 4:
                    arrays["entry_points"] = view.array(g, "points")
                    self.tree = MTree.from_arrays(None, arrays, finite_tables=False)  # check_shard's
                else:  # the points made as version 4 stores them
                    self.tree = MTree.from_arrays(landmark_points(lm["features"][...], self.spec.weights), arrays)
                self.frames_index = FramesIndex.read(f["frames"], view) if "frames" in f else None
        except (OSError, KeyError, ValueError, IndexError, TypeError) as e:
            raise ShardError(f"{self.path}: damaged shard, cannot read it ({e})") from None

    def _file(self) -> h5py.File:
        """The shard file, opened again for what is read after the opening: on its
        memory map, so that it reads as it was opened even if it is deleted since."""
        return h5py.File(self._map.map if self._map.map is not None else self.path, "r")

    @property
    def features(self) -> np.ndarray:
        """The landmarks' feature vectors ``(n_landmarks, D)`` float32, from their points
        (:func:`landmark_features`)."""
        return landmark_features(self.scaled, self.spec.weights)

    @cached_property
    def samples(self) -> Samples | None:
        """The motions' frame samples (``/frames``) scaled by ``sqrt(weights)``, read
        when first asked for; ``None`` in a shard before format 3."""
        raw = self._read_frames()
        if raw is not None:
            sqrt_w = np.sqrt(self.spec.weights)
            raw.offset, raw.scale = raw.offset * sqrt_w, raw.scale * sqrt_w
        return raw

    def _read_frames(self) -> Samples | None:
        """``/frames`` as written (unscaled features), or ``None``."""
        fi = self.frames_index
        if fi is None:
            return None
        try:
            with self._file() as f:
                codes = self._map.array(f["frames"], "values")
            return Samples(codes, np.asarray(fi.offset, np.float64), np.asarray(fi.scale, np.float64),
                           fi.start, fi.count, fi.stride)
        except (OSError, KeyError, ValueError) as e:
            raise ShardError(f"{self.path}: damaged shard, cannot read it ({e})") from None

    @property
    def scaled(self) -> np.ndarray:
        """The landmarks' points ``(n_landmarks, D)`` float32 in landmark order, those of the
        M-tree and of DTW (a copy made on each access: the query path reads
        :attr:`MTree.entry_points` through :attr:`MTree.row_entry` instead)."""
        return self.tree.entry_points[self.tree.row_entry]

    @cached_property
    def order_key(self) -> np.ndarray:
        """:meth:`key` of every landmark ``(n_landmarks,)``, increasing (landmarks are in motion
        order); made when a query first asks for it, not at open."""
        return self.key(self.motion, self.frame)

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

    def records(self) -> list[MotionRecord]:
        """The shard's motions as :class:`MotionRecord` s (to write them into another shard)."""
        m, samples = self.motions, self._read_frames()
        points = self.scaled
        features = landmark_features(points, self.spec.weights)
        out = []
        for i in range(self.n_motions):
            lo = int(m["lm_start"][i])
            hi = lo + int(m["lm_count"][i])
            if samples is not None:
                a = int(samples.start[i])
                own = samples.take(np.arange(a, a + int(samples.count[i]))).astype(np.float32)
            out.append(MotionRecord(
                name=m["name"][i], path=m["path"][i], skeleton=m["skeleton"][i], sha256=m["sha256"][i],
                n_frames=int(m["n_frames"][i]), first_frame=int(m["first_frame"][i]), fps=float(m["fps"][i]),
                features=features[lo:hi], frames=self.frame[lo:hi], spans=self.span[lo:hi],
                skeleton_sha256=m["skeleton_sha256"][i], format=m["format"][i], mapping=m["mapping"][i],
                up=m["up"][i], samples=own if samples is not None else None, points=points[lo:hi]))
        return out

    def __reduce__(self):
        return shared_shard, (self.path, self.checksum)


@lru_cache(maxsize=SHARED_CACHE)
def shared_shard(path: str, checksum: str | None) -> Shard:
    """The :class:`Shard` at ``path``, read once per process (shard files never change)."""
    return Shard(path, checksum)


def map_shard(path: str | Path, checksum: str | None = None) -> "_FileMap":
    """The shard file mapped into memory, its bytes checked against ``checksum`` if given
    (on the map, whose pages the arrays on it then read without faulting them in again);
    :class:`ShardError` naming the file if it is missing, unreadable or damaged."""
    try:
        view = _FileMap(str(path))
    except OSError as e:
        raise ShardError(f"{path}: shard file missing or unreadable ({e.strerror or e})") from None
    if checksum is not None:
        check_checksum(path, checksum, view.map if view.map is not None else b"")
    return view


def check_checksum(path: str | Path, checksum: str, data=None) -> None:
    """Raise :class:`ShardError` if the file at ``path`` (whose bytes are ``data``, a buffer,
    if given) is missing or its bytes do not have ``checksum`` (``ALGORITHM:HEX``, see
    :mod:`smofinder.index.manifest`)."""
    algorithm = checksum_algorithm(checksum) or "sha256"
    try:
        actual = file_checksum(path, algorithm) if data is None else checksum_of(data, algorithm)
    except OSError as e:
        raise ShardError(f"{path}: shard file missing or unreadable ({e.strerror or e})") from None
    if actual != checksum:
        raise ShardError(f"{path}: damaged shard: its checksum is {actual[:25]}…, the manifest says {checksum[:25]}…")


class _FileMap:
    """A shard file mapped into memory (copy on write, so arrays on it are writable like
    any other; nothing is ever written back), whose contiguous datasets :meth:`array`
    returns as arrays on the map, read only when touched."""

    def __init__(self, path: str):
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            self.map = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_COPY) if size else None
        self.layout: dict[str, tuple] = {}  # the shard's ``layout`` (format 4), set once it is read

    def array(self, group: h5py.Group, name: str) -> np.ndarray:
        """The values of dataset ``name`` of ``group``: an array on the map if the layout
        gives it as one block, aligned, in native byte order, else read with h5py (also for a
        shard before format 4, which has no layout)."""
        found = self._found(group, name)
        if found is None or found[0] is None or self.map is None:
            return _read_column(group[name])
        offset, dtype, shape = found
        values = np.frombuffer(self.map, dtype=dtype, count=math.prod(shape), offset=offset).reshape(shape)
        if dtype.kind == "S":  # fixed-length strings (UTF-8, padded with NULs, which tolist drops)
            return np.array(list(map(bytes.decode, values.reshape(-1).tolist())), dtype=object).reshape(shape)
        return values

    def _found(self, group: h5py.Group, name: str) -> tuple | None:
        """The layout's ``(offset, dtype, shape)`` of dataset ``name`` of ``group`` (``None``: not in it)."""
        return self.layout.get(f"{group.name.strip('/')}/{name}")

    def shape(self, group: h5py.Group, name: str) -> tuple[int, ...]:
        """The shape of dataset ``name`` of ``group``, without reading it."""
        found = self._found(group, name)
        return tuple(found[2] if found is not None else group[name].shape)

    def length(self, group: h5py.Group, name: str) -> int:
        """The first dimension of dataset ``name`` of ``group``, without reading it."""
        shape = self.shape(group, name)
        return shape[0] if shape else 0


def _parse_layout(text, size: int) -> dict[str, tuple]:
    """The ``layout`` attribute as dataset path -> ``(offset, np.dtype, shape)`` (offset and
    dtype ``None`` for a dataset to read with h5py); ``ValueError`` unless every block it
    gives is of fixed-size values in native byte order, aligned, within the file's ``size`` bytes."""
    try:
        raw = json.loads(text)
        out = {}
        for name, (offset, dtype, shape) in raw.items():
            shape = tuple(int(n) for n in shape)
            if offset is None:
                out[str(name)] = (None, None, shape)
                continue
            dtype = np.dtype(dtype)
            end = int(offset) + math.prod(shape) * dtype.itemsize
            if (dtype.kind not in "biufS" or not dtype.isnative or int(offset) < 0 or int(offset) % dtype.alignment
                    or min(shape, default=0) < 0 or end > size):
                raise ValueError(f"{name}: {offset}, {dtype}, {shape}")
            out[str(name)] = (int(offset), dtype, shape)
        return out
    except (TypeError, ValueError, KeyError) as e:
        raise ValueError(f"its layout attribute is not one this version reads ({one_line(e)})") from None


class MotionTable(Mapping):
    """The ``/motions`` columns of a shard, field -> array ``(n_motions,)``: the numbers and
    :data:`EAGER_FIELDS` read at open, the other string columns when first asked for
    (the fields of :data:`ADDED_FIELDS` absent in older shards read as their value there)."""

    def __init__(self, path: str, group: h5py.Group, view: _FileMap, opener):
        self.path, self._open = path, opener  # opener(): the shard file, as h5py.File
        stored = set(group)
        self._columns = {k: view.array(group, k) for k in MOTION_FIELDS
                         if k in stored and (MOTION_FIELDS[k] is not str or k in EAGER_FIELDS)}
        self.lengths = {k: len(self._columns[k]) if k in self._columns else view.length(group, k)
                        for k in MOTION_FIELDS if k in stored}  # rows of every column, read or not
        n = self.lengths.get("id", 0)
        for k in ADDED_FIELDS:
            if k not in stored:
                self.lengths[k] = n
                self._columns[k] = np.full(n, ADDED_FIELDS[k], dtype=object)
        missing = [k for k in MOTION_FIELDS if k not in self.lengths]
        if missing:
            raise KeyError(f"no /motions/{missing[0]}")

    def __getitem__(self, field: str) -> np.ndarray:
        if field not in self._columns:
            if field not in MOTION_FIELDS:
                raise KeyError(field)
            try:
                with self._open() as f:
                    column = _read_column(f["motions"][field])
            except (OSError, KeyError, ValueError) as e:
                raise ShardError(f"{self.path}: damaged shard, cannot read it ({e})") from None
            if len(column) != self.lengths[field]:
                raise ShardError(f"{self.path}: damaged shard: /motions/{field} has changed since it was opened")
            self._columns[field] = column
        return self._columns[field]

    def __iter__(self) -> Iterator[str]:
        return iter(MOTION_FIELDS)

    def __len__(self) -> int:
        return len(MOTION_FIELDS)


def _check_format(f: h5py.File, path: str | Path) -> int:
    """The shard's format version; :class:`ShardError` if it is not a shard this version reads."""
    if f.attrs.get("format") != FORMAT:
        raise ShardError(f"{path}: not a SMoFinder shard")
    version = int(f.attrs.get("format_version", -1))
    if version not in READABLE_VERSIONS:
        raise ShardError(f"{path}: shard format version {version}, this SMoFinder reads "
                         f"{' and '.join(map(str, READABLE_VERSIONS))}")
    return version


def _read_spec(f: h5py.File) -> FeatureSpec:
    return FeatureSpec(
        feature=str(f.attrs["feature"]), delta=float(f.attrs["delta"]),
        feature_bones=tuple(str(s) for s in f.attrs["feature_bones"]),
        feature_columns=tuple(str(s) for s in f.attrs["feature_columns"]),
        weights=np.asarray(f.attrs["weights"], dtype=np.float64),
        revision=int(f.attrs.get("feature_revision", 1)),
    )


def _read_column(ds: h5py.Dataset) -> np.ndarray:
    if h5py.check_string_dtype(ds.dtype) is not None:
        return np.array(ds.asstr()[...], dtype=object)
    return ds[...]
