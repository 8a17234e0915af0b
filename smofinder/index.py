"""Building an index from a library folder, and querying it.

:func:`build_index` finds every AMC file below a folder, pairs it with its
skeleton (:mod:`smofinder.library`), computes features and landmarks in
parallel worker processes (joblib), writes the shards and publishes them with
one atomic manifest swap.  :func:`open_index` returns an :class:`Index` whose
:meth:`Index.query` answers clip queries (:mod:`smofinder.query`).
"""
from __future__ import annotations

import hashlib
import os
import time
import uuid
from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from pathlib import Path
from typing import Callable

from concurrent.futures import ThreadPoolExecutor

import numpy as np
from joblib import Parallel, delayed

from .amc import Motion, read_amc
from .asf import Skeleton, read_asf
from .dtw import dtw_path
from .errors import FormatError, SkeletonMismatch
from .features import feature_columns, feature_weights, features
from .library import SkeletonFinder, find_amc_files, relative_name
from .manifest import Manifest, ShardEntry, file_sha256, read_manifest, write_manifest
from .query import DEFAULTS, Match, QuerySettings, run_query
from .segment import segment
from .shard import FeatureSpec, MotionRecord, Shard, write_shard

DEFAULT_DELTA = 0.1
DEFAULT_FEATURE = "angles28"
DEFAULT_FPS = 120.0
DEFAULT_SHARD_LANDMARKS = 100_000


class QueryError(ValueError):
    """A query that cannot be answered as asked (bad range, wrong skeleton …)."""


@lru_cache(maxsize=64)
def _skeleton(path: str, mtime: float) -> Skeleton:
    return read_asf(path)


def load_skeleton(path: str | Path) -> Skeleton:
    """``read_asf`` with a per-process cache keyed by path and modification time."""
    path = str(path)
    return _skeleton(path, os.path.getmtime(path))


def feature_spec(skeleton: Skeleton, feature: str, delta: float) -> FeatureSpec:
    return FeatureSpec(feature, float(delta), skeleton.feature_bones,
                       feature_columns(skeleton, feature), feature_weights(skeleton, feature))


def process_motion(amc: str, asf: str, feature: str, delta: float, fps: float) -> MotionRecord:
    """Parse one AMC file and segment it: the worker of :func:`build_index`."""
    data = Path(amc).read_bytes()
    skeleton = load_skeleton(asf)
    motion = read_amc(amc, skeleton, fps=fps)
    spec = feature_spec(skeleton, feature, delta)
    feats = features(skeleton, motion, feature)
    frames, spans = segment(feats, spec.weights, delta)
    return MotionRecord(
        name=relative_name(amc), path=str(Path(amc).resolve()), skeleton=str(Path(asf).resolve()),
        sha256=hashlib.sha256(data).hexdigest(), n_frames=motion.n_frames, first_frame=motion.first_frame,
        fps=float(fps), features=feats[frames].astype(np.float32), frames=frames, spans=spans,
    )


def _process_safely(amc: str, asf: str | None, feature: str, delta: float, fps: float):
    """``(record, None)`` or ``(None, "file:line: reason")``; never raises for bad input."""
    try:
        if asf is None:
            raise FormatError(amc, None, "missing skeleton")
        return process_motion(amc, asf, feature, delta, fps), None
    except (FormatError, SkeletonMismatch, OSError) as e:
        return None, str(e)
    except ValueError as e:
        return None, f"{amc}: {e}"


@dataclass
class BuildReport:
    """What :func:`build_index` did."""

    motions: int = 0
    frames: int = 0
    landmarks: int = 0
    shards: int = 0
    bytes: int = 0
    seconds: float = 0.0
    failures: list[str] = field(default_factory=list)


def build_index(data_dir: str | Path, shards_dir: str | Path, *, delta: float = DEFAULT_DELTA,
                feature: str = DEFAULT_FEATURE, fps: float = DEFAULT_FPS, jobs: int = 1,
                asf_dir: str | Path | None = None, shard_landmarks: int = DEFAULT_SHARD_LANDMARKS,
                capacity: int = 32, progress: Callable[[int, int], None] | None = None) -> BuildReport:
    """Index every AMC file below ``data_dir`` into ``shards_dir``.

    Bad files are skipped and listed in the report's ``failures``
    (``file:line: reason``).  The new index replaces any index in
    ``shards_dir`` by one atomic manifest swap; ``progress(done, total)`` is
    called as motions finish."""
    t0 = time.perf_counter()
    if delta <= 0:
        raise ValueError(f"delta must be positive, got {delta}")
    amcs = find_amc_files(data_dir)
    finder = SkeletonFinder(data_dir if Path(data_dir).is_dir() else None, asf_dir)
    report = BuildReport()
    tasks = []
    for amc in amcs:
        try:
            tasks.append((str(amc), str(finder(amc))))
        except FormatError as e:
            report.failures.append(str(e))
    records: list[MotionRecord] = []
    results = Parallel(n_jobs=jobs, return_as="generator")(
        delayed(_process_safely)(amc, asf, feature, delta, fps) for amc, asf in tasks)
    for done, (record, error) in enumerate(results, 1):
        if error:
            report.failures.append(error)
        else:
            records.append(record)
        if progress:
            progress(done, len(tasks))
    records.sort(key=lambda r: r.path)
    spec = _common_spec(records, feature, delta, report)
    shards_dir = Path(shards_dir)
    shards_dir.mkdir(parents=True, exist_ok=True)
    old = _read_manifest_or_none(shards_dir)
    manifest = Manifest(feature=feature, delta=float(delta), generation=(old.generation + 1) if old else 1)
    for group in _pack(records, shard_landmarks):
        manifest.shards.append(_write(shards_dir, group, spec, manifest.next_motion_id, capacity))
        manifest.next_motion_id += len(group)
    write_manifest(shards_dir, manifest)
    if old:
        live = {s.file for s in manifest.shards}
        for s in old.shards:
            if s.file not in live:
                (shards_dir / s.file).unlink(missing_ok=True)
    report.motions = len(records)
    report.frames = sum(r.n_frames for r in records)
    report.landmarks = sum(len(r.frames) for r in records)
    report.shards = len(manifest.shards)
    report.bytes = sum(s.bytes for s in manifest.shards)
    report.seconds = time.perf_counter() - t0
    return report


def _common_spec(records: list[MotionRecord], feature: str, delta: float, report: BuildReport) -> FeatureSpec:
    """The feature columns all records share; motions of another skeleton layout are refused."""
    specs = {}
    for r in records:
        specs.setdefault(r.skeleton, feature_spec(load_skeleton(r.skeleton), feature, delta))
    if not specs:
        return FeatureSpec(feature, float(delta), (), (), np.zeros(0))
    first = records[0]
    spec = specs[first.skeleton]
    kept = []
    for r in records:
        if specs[r.skeleton].compatible(spec):
            kept.append(r)
        else:
            report.failures.append(f"{r.path}: skeleton {r.skeleton} has other feature bones than {first.skeleton}")
    records[:] = kept
    return spec


def _pack(records: list[MotionRecord], shard_landmarks: int) -> list[list[MotionRecord]]:
    """Split the motions into groups of at most ``shard_landmarks`` landmarks (a motion is never split)."""
    groups: list[list[MotionRecord]] = []
    size = 0
    for r in records:
        if not groups or size + len(r.frames) > shard_landmarks:
            groups.append([])
            size = 0
        groups[-1].append(r)
        size += len(r.frames)
    return groups


def _write(shards_dir: Path, group: list[MotionRecord], spec: FeatureSpec, first_id: int, capacity: int) -> ShardEntry:
    name = f"shard-{uuid.uuid4().hex[:12]}.h5"
    path = shards_dir / name
    write_shard(path, group, spec, first_id, capacity)
    return ShardEntry(file=name, sha256=file_sha256(path), bytes=path.stat().st_size,
                      motions=len(group), landmarks=sum(len(r.frames) for r in group))


def _read_manifest_or_none(shards_dir: Path) -> Manifest | None:
    try:
        return read_manifest(shards_dir)
    except Exception:
        return None


class Index:
    """An opened index: every live shard read into memory.

    Open with :func:`open_index`; query with :meth:`query` (an AMC file and
    a frame range) or :meth:`query_features` (feature vectors)."""

    def __init__(self, directory: str | Path, jobs: int = 2):
        self.directory = Path(directory)
        self.manifest = read_manifest(self.directory)
        self.shards = [Shard(self.directory / s.file) for s in self.manifest.shards]
        self.jobs = jobs
        specs = [s.spec for s in self.shards]
        self.spec = specs[0] if specs else None
        # Threads, not joblib: the compiled DTW and M-tree kernels release the
        # GIL, and joblib's threading backend costs about 10 ms a call (measured).
        self._pool = ThreadPoolExecutor(max_workers=jobs) if jobs > 1 else None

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
        """Counts and sizes: motions, frames, landmarks, shards, bytes, delta, feature."""
        return {
            "motions": sum(sh.n_motions for sh in self.shards),
            "frames": int(sum(sh.motions["n_frames"].sum() for sh in self.shards)),
            "landmarks": sum(sh.n_landmarks for sh in self.shards),
            "shards": len(self.shards),
            "bytes": sum(s.bytes for s in self.manifest.shards),
            "delta": self.delta,
            "feature": self.feature,
            "generation": self.manifest.generation,
        }

    def skeleton_for(self, amc: str | Path) -> Path | None:
        """The skeleton an indexed AMC file was indexed with, if it is indexed."""
        path = str(Path(amc).resolve())
        for sh in self.shards:
            hit = np.flatnonzero(sh.motions["path"] == path)
            if hit.size:
                return Path(sh.motions["skeleton"][hit[0]])
        return None

    def clip_features(self, amc: str | Path, start: int, end: int, asf: str | Path | None = None) -> np.ndarray:
        """Features ``(end - start + 1, D)`` of frames ``start..end`` (the AMC
        file's numbers, 1-based, inclusive) of ``amc``."""
        amc = Path(amc)
        if not amc.is_file():
            raise QueryError(f"no such motion file: {amc}")
        if asf is None:
            asf = self.skeleton_for(amc) or SkeletonFinder(None, None)(amc)
        skeleton = load_skeleton(asf)
        if self.spec is not None and skeleton.feature_bones != self.spec.feature_bones:
            raise QueryError(
                f"{asf}: the skeleton's bones do not match the index's feature bones "
                f"({len(skeleton.feature_bones)} vs {len(self.spec.feature_bones)}: "
                f"{', '.join(sorted(set(skeleton.feature_bones) ^ set(self.spec.feature_bones))) or 'other order'})")
        motion = read_amc(amc, skeleton)
        last = motion.first_frame + motion.n_frames - 1
        if start > end:
            raise QueryError(f"frame range {start}:{end} is reversed")
        if start < motion.first_frame or end > last:
            raise QueryError(f"frame range {start}:{end} is outside {amc.name}'s frames {motion.first_frame}..{last}")
        clip = motion.slice(start - motion.first_frame, end - motion.first_frame + 1)
        return features(skeleton, clip, self.feature)

    def query(self, amc: str | Path, start: int, end: int, k: int = DEFAULTS.k, asf: str | Path | None = None,
              epsilon: float | None = None, dtw: str = DEFAULTS.dtw, **settings) -> list[Match]:
        """The ``k`` passages most like frames ``start..end`` of ``amc`` (see :mod:`smofinder.query`)."""
        feats = self.clip_features(amc, start, end, asf)
        return self.query_features(feats, k=k, epsilon=epsilon, dtw=dtw, **settings)

    def query_features(self, clip_features: np.ndarray, k: int = DEFAULTS.k, epsilon: float | None = None,
                       dtw: str = DEFAULTS.dtw, exclude=None, **settings) -> list[Match]:
        """As :meth:`query`, for a clip given as feature vectors ``(n_frames, D)``."""
        if not self.shards:
            return []
        s = QuerySettings(k=k, epsilon=DEFAULTS.epsilon if epsilon is None else epsilon, dtw=dtw,
                          jobs=self.jobs, **settings)
        return run_query(self.shards, clip_features, self.delta, self.spec.weights, s, exclude=exclude, pool=self._pool)

    @cached_property
    def _motions_by_id(self) -> dict[int, dict]:
        return {m["id"]: m for m in self.motions()}

    def motion(self, motion_id: int) -> dict:
        """The :meth:`motions` entry of ``motion_id`` (``KeyError`` if no such motion is indexed)."""
        return self._motions_by_id[motion_id]

    def load_motion(self, motion_id: int) -> tuple[Skeleton, Motion]:
        """Skeleton and motion of an indexed motion, read from the files it was
        indexed from (:class:`QueryError` if they are gone or have changed since)."""
        rec = self.motion(motion_id)
        try:
            data = Path(rec["path"]).read_bytes()
        except OSError as e:
            raise QueryError(f"{rec['path']}: cannot read the indexed motion ({e.strerror or e})") from None
        if hashlib.sha256(data).hexdigest() != rec["sha256"]:
            raise QueryError(f"{rec['path']} has changed since it was indexed; rebuild the index")
        skeleton = load_skeleton(rec["skeleton"])
        return skeleton, read_amc(rec["path"], skeleton, fps=rec["fps"])

    def alignment(self, clip_features: np.ndarray, motion_id: int, start: int, end: int,
                  step: int = DEFAULTS.step) -> np.ndarray:
        """For every frame of a clip (its features ``(n, D)``), the frame of the
        passage ``start..end`` (file numbers) of ``motion_id`` that exact DTW,
        on every ``step``-th frame, matches it with: ``(n,)`` file frame numbers."""
        skeleton, motion = self.load_motion(motion_id)
        first = motion.first_frame
        if not first <= start <= end <= first + motion.n_frames - 1:
            raise QueryError(f"frames {start}:{end} are outside motion {motion_id}'s frames "
                             f"{first}..{first + motion.n_frames - 1}")
        passage = features(skeleton, motion.slice(start - first, end - first + 1), self.feature)
        sqrt_w = np.sqrt(self.spec.weights)
        path, _ = dtw_path(clip_features[::step] * sqrt_w, passage[::step] * sqrt_w, DEFAULTS.band)
        rows, inverse = np.unique(path[:, 0], return_inverse=True)
        matched = np.bincount(inverse, weights=path[:, 1]) / np.bincount(inverse)
        frames = np.interp(np.arange(len(clip_features)), rows * step, matched * step)
        return start + np.minimum(np.rint(frames).astype(np.int64), end - start)


def open_index(directory: str | Path = "shards", jobs: int = 2) -> Index:
    """Open the index in ``directory`` (raises :class:`ManifestError` if there is none)."""
    return Index(directory, jobs=jobs)
