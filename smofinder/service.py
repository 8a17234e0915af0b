"""The one API that the command line, the web app and the benchmarks call:
:func:`open_index` returns an :class:`Index`, whose :meth:`Index.query`
answers clip queries (:mod:`smofinder.query.coordinator`).
"""
from __future__ import annotations

import hashlib
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from smofinder.constants import REFERENCE_FPS
from smofinder.feature.kinds import context_frames, default_warp_penalty, features
from smofinder.formats.bvh import BVHOptions
from smofinder.formats.library import file_of, resolved
from smofinder.index.reader import open_shards
from smofinder.load import AnyMotion, AnySkeleton, read_clip, read_indexed
from smofinder.pipeline.backend import Backend
from smofinder.query.coordinator import DEFAULTS, Match, QuerySettings, run_query
from smofinder.query.dtw import dtw_path
from smofinder.errors import QueryError

if TYPE_CHECKING:
    from smofinder.export import Exported

ALIGN_STEP = 4  #: :meth:`Index.alignment` samples both passages every 4th frame at 120 fps (30 Hz), for drawing


class Index:
    """An opened index: every live shard opened (memory-mapped, checked: :mod:`smofinder.index.shard`).

    Open with :func:`open_index`; query with :meth:`query` (an AMC file and
    a frame range) or :meth:`query_features` (feature vectors).  A shard that
    is missing or damaged is left out and named in ``damaged`` (one message
    each); the others answer.  ``backend`` runs the query's fan-out (default:
    ``jobs`` threads; on Dask the shards resident on its workers:
    :mod:`smofinder.pipeline.resident`)."""

    def __init__(self, directory: str | Path, jobs: int = 2, backend: Backend | None = None):
        self.directory = Path(directory)
        self.manifest, self.shards, self.damaged = open_shards(self.directory)
        self.jobs = jobs
        specs = [s.spec for s in self.shards]
        self.spec = specs[0] if specs else None
        # Threads by default, not joblib: the compiled DTW and M-tree kernels release
        # the GIL, and joblib's threading backend costs about 10 ms a call (measured).
        backend = backend or Backend("threading", jobs=jobs)
        self._resident = backend.resident(self.shards) if self.shards else None  # Dask: shards kept on its workers
        self._pool = None if self._resident is not None else backend.executor()

    def close(self) -> None:
        """Stop the query thread pool (the shards' memory maps go with the object)."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
        if self._resident is not None:
            self._resident.close()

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
        read = {Path(sh.path).name for sh in self.shards}
        return {
            "motions": sum(sh.n_motions for sh in self.shards),
            "formats": {f: formats.count(f) for f in ("amc", "bvh", "gltf", "fbx") if f in ("amc", "bvh") or f in formats},
            "frames": int(sum(sh.motions["n_frames"].sum() for sh in self.shards)),
            "landmarks": sum(sh.n_landmarks for sh in self.shards),
            "shards": len(self.shards),
            "bytes": sum({e.file: e.bytes for e in self.manifest.shards if e.file in read}.values()),
            "delta": self.delta,
            "feature": self.feature,
            "generation": self.manifest.generation,
        }

    def indexed(self, path: str | Path) -> dict | None:
        """The motion-table row of an indexed motion (a file, or a take ``FILE:TAKE``), if it is indexed."""
        path = resolved(path)
        for sh in self.shards:
            hit = np.flatnonzero(sh.motions["path"] == path)
            if hit.size:
                return {k: v[hit[0]] for k, v in sh.motions.items()}
        return None

    def read_clip(self, path: str | Path, asf: str | Path | None = None, fps: float | None = None,
                  bvh: BVHOptions | None = None) -> tuple[AnySkeleton, AnyMotion]:
        """Skeleton and motion of a clip's file, read as the index read it if it
        is indexed (:func:`smofinder.load.read_clip`)."""
        if not Path(file_of(path)).is_file():
            raise QueryError(f"no such motion file: {path}")
        return read_clip(str(path), self.indexed(path), asf, fps, bvh)

    def clip_features(self, path: str | Path, start: int, end: int, asf: str | Path | None = None, *,
                      fps: float | None = None, bvh: BVHOptions | None = None) -> np.ndarray:
        """Features ``(end - start + 1, D)`` of frames ``start..end`` (the
        file's numbers, 1-based, inclusive; a BVH file's rows) of ``path``, an
        AMC or BVH file (``asf``, ``fps``, ``bvh``: see :meth:`read_clip`)."""
        return self._clip(path, start, end, asf, fps, bvh)[0]

    def _clip(self, path: str | Path, start: int, end: int, asf, fps, bvh) -> tuple[np.ndarray, float]:
        """The clip's features and its frame rate."""
        skeleton, motion = self.read_clip(path, asf, fps, bvh)
        return self.motion_features(skeleton, motion, start, end), motion.fps

    def motion_features(self, skeleton: AnySkeleton, motion: AnyMotion, start: int, end: int) -> np.ndarray:
        """Features ``(end - start + 1, D)`` of frames ``start..end`` (file
        numbers) of a motion read already, in the index's feature;
        :class:`QueryError` if the range is not the motion's or the skeleton's
        feature bones are not the index's."""
        if self.spec is not None and skeleton.feature_bones != self.spec.feature_bones:
            raise QueryError(
                f"{skeleton.path}: the skeleton's bones do not match the index's feature bones "
                f"({len(skeleton.feature_bones)} vs {len(self.spec.feature_bones)}: "
                f"{', '.join(sorted(set(skeleton.feature_bones) ^ set(self.spec.feature_bones))) or 'other order'})")
        last = motion.first_frame + motion.n_frames - 1
        if start > end:
            raise QueryError(f"frame range {start}:{end} is reversed")
        if start < motion.first_frame or end > last:
            raise QueryError(f"frame range {start}:{end} is outside {Path(motion.path).name}'s frames {motion.first_frame}..{last}")
        a, b = start - motion.first_frame, end - motion.first_frame + 1
        around = context_frames(self.feature, motion.fps)  # frames a feature reads either side
        lo, hi = max(0, a - around), min(motion.n_frames, b + around)
        return features(skeleton, motion.slice(lo, hi), self.feature)[a - lo:b - lo]

    def query(self, path: str | Path, start: int, end: int, k: int = DEFAULTS.k, asf: str | Path | None = None,
              epsilon: float | None = None, dtw: str = DEFAULTS.dtw, *, fps: float | None = None,
              bvh: BVHOptions | None = None, per_motion: int | None = None, exclude_motion: bool = False,
              **settings) -> list[Match]:
        """The ``k`` passages most like frames ``start..end`` of ``path``, an AMC
        or BVH file (see :mod:`smofinder.query.coordinator`; ``fps``, ``bvh``:
        :meth:`read_clip`).  At most ``per_motion`` passages of one motion;
        when ``path`` is indexed, no result but the self-match overlaps the
        clip's frames, and ``exclude_motion`` leaves its motion out."""
        feats, rate = self._clip(path, start, end, asf, fps, bvh)
        own = self.indexed(path)
        source = (int(own["id"]), start, end) if own is not None else None
        return self.query_features(feats, k=k, epsilon=epsilon, dtw=dtw, clip_fps=rate, source=source,
                                   per_motion=per_motion, exclude_motion=exclude_motion, **settings)

    def query_features(self, clip_features: np.ndarray, k: int = DEFAULTS.k, epsilon: float | None = None,
                       dtw: str = DEFAULTS.dtw, exclude=None, timings: dict | None = None,
                       clip_fps: float = REFERENCE_FPS, source: tuple[int, int, int] | None = None,
                       exclude_motion: bool = False, **settings) -> list[Match]:
        """As :meth:`query`, for a clip given as feature vectors ``(n_frames, D)``
        at ``clip_fps``; ``source`` ``(motion_id, start, end)`` is where it was
        cut from, if from an indexed motion (``exclude``, ``timings``, ``source``:
        see :func:`smofinder.query.coordinator.run_query`)."""
        if not self.shards:
            if self.damaged:
                more = f" (and {len(self.damaged) - 1} more)" if len(self.damaged) > 1 else ""
                raise QueryError(f"no shard of the index could be read: {self.damaged[0]}{more}")
            return []  # an empty index
        if settings.get("warp_penalty") is None:  # the feature's
            settings["warp_penalty"] = default_warp_penalty(self.feature)
        s = QuerySettings(k=k, epsilon=DEFAULTS.epsilon if epsilon is None else epsilon, dtw=dtw,
                          jobs=self.jobs, **settings)
        check_clip(np.asarray(clip_features), clip_fps, s.step)
        run = run_query if self._resident is None else self._resident.run_query  # the same path, on the workers
        return run(self.shards, clip_features, self.delta, self.spec.weights, s, exclude=exclude,
                         pool=self._pool, timings=timings, clip_fps=clip_fps, source=source,
                         exclude_motion=exclude_motion)

    @cached_property
    def _motions_by_id(self) -> dict[int, dict]:
        return {m["id"]: m for m in self.motions()}

    def motion(self, motion_id: int) -> dict:
        """The :meth:`motions` entry of ``motion_id`` (``KeyError`` if no such motion is indexed)."""
        return self._motions_by_id[motion_id]

    def load_motion(self, motion_id: int) -> tuple[AnySkeleton, AnyMotion]:
        """Skeleton and motion of an indexed motion, read from the files it was
        indexed from (:class:`QueryError` if they are gone or have changed since)."""
        self.motion_bytes(motion_id)
        return read_indexed(self.motion(motion_id))

    def motion_bytes(self, motion_id: int) -> bytes:
        """The bytes of an indexed motion's file, as it was indexed
        (:class:`QueryError` if it is gone or has changed since)."""
        rec = self.motion(motion_id)
        try:
            data = Path(file_of(rec["path"])).read_bytes()
        except OSError as e:
            raise QueryError(f"{rec['path']}: cannot read the indexed motion ({e.strerror or e})") from None
        if hashlib.sha256(data).hexdigest() != rec["sha256"]:
            raise QueryError(f"{rec['path']} has changed since it was indexed; rebuild the index")
        return data

    def export(self, motion_id: int, start: int | None, end: int | None, out: str | Path, *,
               force: bool = False) -> Exported:
        """Write frames ``start..end`` (file numbers; ``None``: the first, the
        last) of an indexed motion, read as it was indexed, to ``out``
        (``.amc`` with ``OUT.asf`` beside it, or ``.bvh``: :mod:`smofinder.export`);
        :class:`QueryError` if there is no such motion or its file is gone or has changed since."""
        try:
            rec = self.motion(motion_id)
        except KeyError:
            raise QueryError(f"no motion {motion_id} in the index") from None
        data = self.motion_bytes(motion_id)
        skeleton, motion = read_indexed(rec)
        asf_data = None
        if rec["format"] == "amc":
            try:
                asf_data = Path(rec["skeleton"]).read_bytes()
            except OSError as e:
                raise QueryError(f"{rec['skeleton']}: cannot read the indexed skeleton ({e.strerror or e})") from None
        from smofinder.export import export_motion  # its writers and converters are needed here only

        return export_motion(skeleton, motion, start, end, out, force=force, data=data, asf_data=asf_data)

    def alignment(self, clip_features: np.ndarray, motion_id: int, start: int, end: int,
                  step: int = ALIGN_STEP, clip_fps: float = REFERENCE_FPS) -> np.ndarray:
        """For every frame of a clip (its features ``(n, D)`` at ``clip_fps``),
        the frame of the passage ``start..end`` (file numbers) of ``motion_id``
        that exact DTW matches it with: ``(n,)`` file frame numbers.  Both are
        sampled in time: every ``step`` frames at
        :data:`~smofinder.query.coordinator.REFERENCE_FPS` (every ``step · fps / 120``-th
        frame of each), so motions of different frame rates match in seconds."""
        skeleton, motion = self.load_motion(motion_id)
        passage = self.motion_features(skeleton, motion, start, end)  # as the index and the clip have them
        clip_rows = np.arange(0, len(clip_features), step * clip_fps / REFERENCE_FPS).astype(np.int64)
        passage_rows = np.arange(0, len(passage), step * motion.fps / REFERENCE_FPS).astype(np.int64)
        sqrt_w = np.sqrt(self.spec.weights)
        path, _ = dtw_path(clip_features[clip_rows] * sqrt_w, passage[passage_rows] * sqrt_w, DEFAULTS.band,
                           default_warp_penalty(self.feature))
        rows, inverse = np.unique(path[:, 0], return_inverse=True)
        matched = np.bincount(inverse, weights=passage_rows[path[:, 1]]) / np.bincount(inverse)
        frames = np.interp(np.arange(len(clip_features)), clip_rows[rows], matched)
        return start + np.minimum(np.rint(frames).astype(np.int64), end - start)


def min_clip_frames(clip_fps: float, step: int) -> int:
    """The fewest frames at ``clip_fps`` a query clip may have: two samples of the first
    stage (``step`` frames at 120 Hz apart) and two frames more (8 at 120 Hz, step 6),
    below which a clip finds its own passage first only at some starts (1 frame: 5 of 40)."""
    return int(np.ceil(step * clip_fps / REFERENCE_FPS - 1e-9)) + 2


def check_clip(clip_features: np.ndarray, clip_fps: float, step: int) -> None:
    """:class:`QueryError` for a clip shorter than :func:`min_clip_frames` or with features not finite."""
    n, need = len(clip_features), min_clip_frames(clip_fps, step)
    if n < need:
        raise QueryError(f"a clip of {n} frame(s) at {clip_fps:g} Hz is too short: a query needs at least {need} "
                         f"({need / clip_fps:.3g} s)")
    if not np.isfinite(clip_features).all():
        raise QueryError("the clip's features are not finite")


def open_index(directory: str | Path = "shards", jobs: int = 2, backend: Backend | None = None) -> Index:
    """Open the index in ``directory`` (raises :class:`ManifestError` if there is none)."""
    return Index(directory, jobs=jobs, backend=backend)
