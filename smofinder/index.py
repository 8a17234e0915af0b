"""Processing motions for an index, opening an index, and querying it.

:func:`process_motion` parses and segments one motion file, AMC or BVH (the
worker of :mod:`smofinder.lifecycle`, which builds and updates indexes).
:func:`open_index` returns an :class:`Index` whose :meth:`Index.query`
answers clip queries (:mod:`smofinder.query`).
"""
from __future__ import annotations

import hashlib
import os
from dataclasses import asdict, replace
from functools import cached_property, lru_cache
from pathlib import Path

import numpy as np

from .amc import Motion, read_amc
from .asf import Skeleton, read_asf
from .bvh import BVHMotion, BVHOptions, BVHSkeleton, read_bvh, read_bvh_header
from .dtw import dtw_path
from .errors import FormatError, SkeletonMismatch
from .features import feature_columns, feature_weights, features
from .backend import Backend
from .library import SkeletonFinder, motion_format, relative_name
from .mapping import SHIPPED
from .manifest import Manifest, ShardEntry, read_manifest
from .query import DEFAULTS, REFERENCE_FPS, Match, QuerySettings, run_query
from .segment import segment
from .shard import FeatureSpec, MotionRecord, Shard, ShardError

DEFAULT_DELTA = 0.1  # δ of angles28 (radians, weighted); see default_delta
# δ by feature: posH93 counts in leg lengths, and 0.05 measured better there
# on HDM05 and CMU alike (bench/RESULTS.md); posH93rel shares its units.
FEATURE_DELTAS = {"angles28": DEFAULT_DELTA, "posH93": 0.05, "posH93rel": 0.05}
DEFAULT_FEATURE = "angles28"
DEFAULT_FPS = 120.0
DEFAULT_SHARD_LANDMARKS = 100_000


def default_delta(feature: str) -> float:
    """The δ a new index of ``feature`` gets unless told otherwise."""
    return FEATURE_DELTAS[feature]


class QueryError(ValueError):
    """A query that cannot be answered as asked (bad range, wrong skeleton …)."""


@lru_cache(maxsize=64)
def _skeleton(path: str, mtime: float) -> Skeleton | BVHSkeleton:
    return read_bvh_header(path)[0] if motion_format(path) == "bvh" else read_asf(path)


def load_skeleton(path: str | Path) -> Skeleton | BVHSkeleton:
    """``read_asf`` (for a BVH file: its hierarchy) with a per-process cache
    keyed by path and modification time."""
    path = str(path)
    return _skeleton(path, os.path.getmtime(path))


def read_motion(path: str | Path, skeleton: str | Path | None, fps: float = DEFAULT_FPS,
                bvh: BVHOptions | None = None, data: bytes | None = None) -> tuple[Skeleton | BVHSkeleton, Motion | BVHMotion]:
    """Skeleton and motion of an AMC file (``skeleton``: its ASF file; read at
    ``fps``; ``data``: its bytes, if read already) or of a BVH file (read with
    ``bvh``, default :class:`BVHOptions`)."""
    if motion_format(path) == "bvh":
        return read_bvh(path, **asdict(bvh or BVHOptions()))
    if skeleton is None:
        raise FormatError(path, None, "missing skeleton")
    sk = load_skeleton(skeleton)
    return sk, read_amc(path, sk, fps=fps, data=data)


def motion_fps(path: str | Path, fps: float, bvh: BVHOptions | None = None) -> float:
    """The frame rate a motion file is indexed at: ``fps`` for AMC; for BVH
    the ``fps`` of ``bvh`` if set, else its ``Frame Time`` header's (NaN if
    the header cannot be read: reading the file then says why)."""
    if motion_format(path) != "bvh":
        return float(fps)
    if bvh is not None and bvh.fps is not None:
        return float(bvh.fps)
    try:
        return read_bvh_header(path)[1]
    except FormatError:
        return float("nan")


def indexed_bvh_options(row: dict) -> BVHOptions:
    """The options that read a BVH motion as it was indexed, from its motion-table row."""
    return BVHOptions(fps=float(row["fps"]), tpose="drop" if int(row["first_frame"]) == 2 else "keep", up=row["up"],
                      mapping_file=None if row["mapping"] in SHIPPED else row["mapping"])


def feature_spec(skeleton: Skeleton | BVHSkeleton, feature: str, delta: float) -> FeatureSpec:
    return FeatureSpec(feature, float(delta), skeleton.feature_bones,
                       feature_columns(skeleton, feature), feature_weights(skeleton, feature))


def process_motion(amc: str, asf: str, feature: str, delta: float, fps: float,
                   bvh: BVHOptions | None = None) -> MotionRecord:
    """Parse one motion file and segment it: the worker of :mod:`smofinder.lifecycle`.
    ``amc`` is an AMC file with its skeleton ``asf`` read at ``fps``, or a BVH
    file (``asf`` the same file) read with ``bvh``."""
    data = Path(amc).read_bytes()
    skeleton, motion = read_motion(amc, asf, fps, bvh, data=data)
    spec = feature_spec(skeleton, feature, delta)
    feats = features(skeleton, motion, feature)
    frames, spans = segment(feats, spec.weights, delta)
    is_bvh = isinstance(skeleton, BVHSkeleton)
    return MotionRecord(
        name=relative_name(amc), path=str(Path(amc).resolve()), skeleton=str(Path(asf).resolve()),
        sha256=hashlib.sha256(data).hexdigest(), n_frames=motion.n_frames, first_frame=motion.first_frame,
        fps=float(motion.fps), features=feats[frames].astype(np.float32), frames=frames, spans=spans,
        format=motion_format(amc), mapping=skeleton.mapping.name if is_bvh else "", up=skeleton.up if is_bvh else "+y",
    )


def _process_safely(amc: str, asf: str | None, feature: str, delta: float, fps: float,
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


def load_entry(directory: Path, entry: ShardEntry) -> Shard:
    """The shard a manifest entry names, checked against it (checksum, counts);
    :class:`ShardError` naming the file if it is missing or damaged."""
    shard = Shard(directory / entry.file, entry.sha256)
    if (shard.n_motions, shard.n_landmarks) != (entry.motions, entry.landmarks):
        raise ShardError(f"{shard.path}: damaged shard: it holds {shard.n_motions} motions and {shard.n_landmarks} "
                         f"landmarks, the manifest says {entry.motions} and {entry.landmarks}")
    return shard


def open_shards(directory: Path, attempts: int = 5) -> tuple[Manifest, list[Shard], list[str]]:
    """The manifest, its readable shards, and one message per shard that could
    not be read (missing or damaged), all of one generation: if a shard is
    missing because a writer published a newer manifest meanwhile, the newer
    one is read instead."""
    for _ in range(attempts):
        manifest = read_manifest(directory)
        shards, damaged = [], []
        for entry in manifest.shards:
            try:
                shards.append(load_entry(directory, entry))
            except ShardError as e:
                damaged.append(str(e))
        if not damaged or [s.file for s in read_manifest(directory).shards] == [s.file for s in manifest.shards]:
            break
    return manifest, shards, damaged


class Index:
    """An opened index: every live shard read into memory.

    Open with :func:`open_index`; query with :meth:`query` (an AMC file and
    a frame range) or :meth:`query_features` (feature vectors).  A shard that
    is missing or damaged is left out and named in ``damaged`` (one message
    each); the others answer.  ``backend`` runs the query's fan-out (default:
    ``jobs`` threads)."""

    def __init__(self, directory: str | Path, jobs: int = 2, backend: Backend | None = None):
        self.directory = Path(directory)
        self.manifest, self.shards, self.damaged = open_shards(self.directory)
        self.jobs = jobs
        specs = [s.spec for s in self.shards]
        self.spec = specs[0] if specs else None
        # Threads by default, not joblib: the compiled DTW and M-tree kernels release
        # the GIL, and joblib's threading backend costs about 10 ms a call (measured).
        self._pool = (backend or Backend("threading", jobs=jobs)).executor()

    def close(self) -> None:
        """Stop the query thread pool (the shards are plain memory)."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None

    def __enter__(self) -> "Index":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def delta(self) -> float:
        return self.manifest.delta

    @property
    def feature(self) -> str:
        return self.manifest.feature

    def motions(self) -> list[dict]:
        """One dict per indexed motion (the fields of the shards' motion tables)."""
        out = []
        for sh in self.shards:
            for i in range(sh.n_motions):
                out.append({k: (v[i].item() if hasattr(v[i], "item") else v[i]) for k, v in sh.motions.items()})
        return out

    def stats(self) -> dict:
        """Counts and sizes: motions (and per file format), frames, landmarks, shards, bytes, delta, feature."""
        formats = [f for sh in self.shards for f in sh.motions["format"]]
        return {
            "motions": sum(sh.n_motions for sh in self.shards),
            "formats": {f: formats.count(f) for f in ("amc", "bvh")},
            "frames": int(sum(sh.motions["n_frames"].sum() for sh in self.shards)),
            "landmarks": sum(sh.n_landmarks for sh in self.shards),
            "shards": len(self.shards),
            "bytes": sum(s.bytes for s in self.manifest.shards),
            "delta": self.delta,
            "feature": self.feature,
            "generation": self.manifest.generation,
        }

    def indexed(self, path: str | Path) -> dict | None:
        """The motion-table row of an indexed motion file, if it is indexed."""
        path = str(Path(path).resolve())
        for sh in self.shards:
            hit = np.flatnonzero(sh.motions["path"] == path)
            if hit.size:
                return {k: v[hit[0]] for k, v in sh.motions.items()}
        return None

    def skeleton_for(self, amc: str | Path) -> Path | None:
        """The skeleton an indexed AMC file was indexed with, if it is indexed."""
        row = self.indexed(amc)
        return Path(row["skeleton"]) if row else None

    def read_clip(self, path: str | Path, asf: str | Path | None = None, fps: float | None = None,
                  bvh: BVHOptions | None = None) -> tuple[Skeleton | BVHSkeleton, Motion | BVHMotion]:
        """Skeleton and motion of a clip's file, read as the index read it if it
        is indexed.  AMC: with ``asf`` (default: its indexed skeleton, else the
        one beside it) at ``fps`` (default: its indexed rate, else 120).  BVH:
        with ``bvh`` (default: its indexed options, else :class:`BVHOptions`),
        ``fps`` replacing the rate."""
        path = Path(path)
        if not path.is_file():
            raise QueryError(f"no such motion file: {path}")
        row = self.indexed(path)
        if motion_format(path) == "bvh":
            options = bvh or (indexed_bvh_options(row) if row and row["format"] == "bvh" else BVHOptions())
            return read_motion(path, path, bvh=options if fps is None else replace(options, fps=fps))
        if asf is None:
            asf = Path(row["skeleton"]) if row else SkeletonFinder(None, None)(path)
        return read_motion(path, asf, fps if fps is not None else float(row["fps"]) if row else DEFAULT_FPS)

    def clip_features(self, amc: str | Path, start: int, end: int, asf: str | Path | None = None, *,
                      fps: float | None = None, bvh: BVHOptions | None = None) -> np.ndarray:
        """Features ``(end - start + 1, D)`` of frames ``start..end`` (the
        file's numbers, 1-based, inclusive; a BVH file's rows) of ``amc``, an
        AMC or BVH file (``asf``, ``fps``, ``bvh``: see :meth:`read_clip`)."""
        return self._clip(amc, start, end, asf, fps, bvh)[0]

    def _clip(self, path: str | Path, start: int, end: int, asf, fps, bvh) -> tuple[np.ndarray, float]:
        """The clip's features and its frame rate."""
        skeleton, motion = self.read_clip(path, asf, fps, bvh)
        if self.spec is not None and skeleton.feature_bones != self.spec.feature_bones:
            raise QueryError(
                f"{skeleton.path}: the skeleton's bones do not match the index's feature bones "
                f"({len(skeleton.feature_bones)} vs {len(self.spec.feature_bones)}: "
                f"{', '.join(sorted(set(skeleton.feature_bones) ^ set(self.spec.feature_bones))) or 'other order'})")
        last = motion.first_frame + motion.n_frames - 1
        if start > end:
            raise QueryError(f"frame range {start}:{end} is reversed")
        if start < motion.first_frame or end > last:
            raise QueryError(f"frame range {start}:{end} is outside {Path(path).name}'s frames {motion.first_frame}..{last}")
        clip = motion.slice(start - motion.first_frame, end - motion.first_frame + 1)
        return features(skeleton, clip, self.feature), motion.fps

    def query(self, amc: str | Path, start: int, end: int, k: int = DEFAULTS.k, asf: str | Path | None = None,
              epsilon: float | None = None, dtw: str = DEFAULTS.dtw, *, fps: float | None = None,
              bvh: BVHOptions | None = None, **settings) -> list[Match]:
        """The ``k`` passages most like frames ``start..end`` of ``amc``, an AMC
        or BVH file (see :mod:`smofinder.query`; ``fps``, ``bvh``: :meth:`read_clip`)."""
        feats, rate = self._clip(amc, start, end, asf, fps, bvh)
        return self.query_features(feats, k=k, epsilon=epsilon, dtw=dtw, clip_fps=rate, **settings)

    def query_features(self, clip_features: np.ndarray, k: int = DEFAULTS.k, epsilon: float | None = None,
                       dtw: str = DEFAULTS.dtw, exclude=None, timings: dict | None = None,
                       clip_fps: float = REFERENCE_FPS, **settings) -> list[Match]:
        """As :meth:`query`, for a clip given as feature vectors ``(n_frames, D)``
        at ``clip_fps`` (``exclude`` and ``timings``: see :func:`smofinder.query.run_query`)."""
        if not self.shards:
            return []
        s = QuerySettings(k=k, epsilon=DEFAULTS.epsilon if epsilon is None else epsilon, dtw=dtw,
                          jobs=self.jobs, **settings)
        return run_query(self.shards, clip_features, self.delta, self.spec.weights, s, exclude=exclude,
                         pool=self._pool, timings=timings, clip_fps=clip_fps)

    @cached_property
    def _motions_by_id(self) -> dict[int, dict]:
        return {m["id"]: m for m in self.motions()}

    def motion(self, motion_id: int) -> dict:
        """The :meth:`motions` entry of ``motion_id`` (``KeyError`` if no such motion is indexed)."""
        return self._motions_by_id[motion_id]

    def load_motion(self, motion_id: int) -> tuple[Skeleton | BVHSkeleton, Motion | BVHMotion]:
        """Skeleton and motion of an indexed motion, read from the files it was
        indexed from (:class:`QueryError` if they are gone or have changed since)."""
        rec = self.motion(motion_id)
        try:
            data = Path(rec["path"]).read_bytes()
        except OSError as e:
            raise QueryError(f"{rec['path']}: cannot read the indexed motion ({e.strerror or e})") from None
        if hashlib.sha256(data).hexdigest() != rec["sha256"]:
            raise QueryError(f"{rec['path']} has changed since it was indexed; rebuild the index")
        if rec["format"] == "bvh":
            return read_motion(rec["path"], rec["path"], bvh=indexed_bvh_options(rec))
        return read_motion(rec["path"], rec["skeleton"], rec["fps"])

    def alignment(self, clip_features: np.ndarray, motion_id: int, start: int, end: int,
                  step: int = DEFAULTS.step, clip_fps: float = REFERENCE_FPS) -> np.ndarray:
        """For every frame of a clip (its features ``(n, D)`` at ``clip_fps``),
        the frame of the passage ``start..end`` (file numbers) of ``motion_id``
        that exact DTW matches it with: ``(n,)`` file frame numbers.  Both are
        sampled in time, as the query samples them: every ``step`` frames at
        :data:`~smofinder.query.REFERENCE_FPS` (every ``step · fps / 120``-th
        frame of each), so motions of different frame rates match in seconds."""
        skeleton, motion = self.load_motion(motion_id)
        first = motion.first_frame
        if not first <= start <= end <= first + motion.n_frames - 1:
            raise QueryError(f"frames {start}:{end} are outside motion {motion_id}'s frames "
                             f"{first}..{first + motion.n_frames - 1}")
        passage = features(skeleton, motion.slice(start - first, end - first + 1), self.feature)
        clip_rows = np.arange(0, len(clip_features), step * clip_fps / REFERENCE_FPS).astype(np.int64)
        passage_rows = np.arange(0, len(passage), step * motion.fps / REFERENCE_FPS).astype(np.int64)
        sqrt_w = np.sqrt(self.spec.weights)
        path, _ = dtw_path(clip_features[clip_rows] * sqrt_w, passage[passage_rows] * sqrt_w, DEFAULTS.band)
        rows, inverse = np.unique(path[:, 0], return_inverse=True)
        matched = np.bincount(inverse, weights=passage_rows[path[:, 1]]) / np.bincount(inverse)
        frames = np.interp(np.arange(len(clip_features)), clip_rows[rows], matched)
        return start + np.minimum(np.rint(frames).astype(np.int64), end - start)


def open_index(directory: str | Path = "shards", jobs: int = 2, backend: Backend | None = None) -> Index:
    """Open the index in ``directory`` (raises :class:`ManifestError` if there is none)."""
    return Index(directory, jobs=jobs, backend=backend)
