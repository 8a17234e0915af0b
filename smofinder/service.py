"""The one API that the command line, the web app and the benchmarks call: an
:class:`Index`, made by :meth:`Index.build` or opened by :meth:`Index.open`, kept
in step with its library by :meth:`Index.ingest` and :meth:`Index.reindex`,
checked by :meth:`Index.verify`, answering :meth:`Index.query` (the clip queries
of :mod:`smofinder.query.coordinator`) and writing passages with
:meth:`Index.export`.  Every option is a keyword argument of its method
(docs/python-api.md).
"""
from __future__ import annotations

import hashlib
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from smofinder.core.constants import DEFAULT_FPS, DEFAULT_GRACE, DEFAULT_SHARD_LANDMARKS, REFERENCE_FPS
from smofinder.feature.kinds import context_frames, default_warp_penalty, features
from smofinder.formats.bvh import BVHOptions
from smofinder.formats.library import file_of, resolved
from smofinder.index.reader import open_shards
from smofinder.motions.load import AnyMotion, AnySkeleton, read_clip, read_indexed
from smofinder.core.backend import Backend
from smofinder.pipeline.options import BuildReport, Options
from smofinder.query.coordinator import DEFAULTS, Match, QuerySettings, run_query
from smofinder.query.dtw import dtw_path
from smofinder.core.errors import QueryError

if TYPE_CHECKING:
    from smofinder.motions.export import Exported
    from smofinder.pipeline.verify import VerifyReport

ALIGN_STEP = 4  #: :meth:`Index.alignment` samples both passages every 4th frame at 120 fps (30 Hz), for drawing


class Index:
    """An opened index: every live shard opened (memory-mapped, checked: :mod:`smofinder.index.shard`).

    Make one with :meth:`build` or open one with :meth:`open`; query with
    :meth:`query` (a motion file and a frame range) or :meth:`query_features`
    (feature vectors).  A shard that is missing or damaged is left out and
    named in ``damaged`` (one message each); the others answer.  ``backend``
    runs the query's fan-out (default: ``jobs`` threads; on Dask the shards resident on its
    workers: :mod:`smofinder.pipeline.resident`).  ``report`` is what
    the last :meth:`build`, :meth:`ingest` or :meth:`reindex` of this object
    did (``None`` before any)."""

    def __init__(self, directory: str | Path, jobs: int = 2, backend: Backend | None = None):
        self.directory = Path(directory)
        self.jobs = jobs
        self.report: BuildReport | None = None
        # Threads by default, not joblib: the compiled DTW and M-tree kernels release
        # the GIL, and joblib's threading backend costs about 10 ms a call (measured).
        self._backend = backend or Backend("threading", jobs=jobs)
        self._resident = None
        self._pool = None if self._backend.name == "dask" else self._backend.executor()
        self._read_shards()

    def _read_shards(self) -> None:
        """(Re)read the manifest and open its live shards (on Dask: kept open on its workers)."""
        self.manifest, self.shards, self.damaged = open_shards(self.directory)
        specs = [s.spec for s in self.shards]
        self.spec = specs[0] if specs else None
        self.__dict__.pop("_motions_by_id", None)
        if self._resident is not None:
            self._resident.close()
            self._resident = None
        if self._backend.name == "dask" and self.shards:
            from smofinder.pipeline.resident import ResidentShards

            self._resident = ResidentShards(self._backend.client, self.shards)

    @classmethod
    def open(cls, directory: str | Path = "shards", *, jobs: int = 2, backend: Backend | None = None) -> "Index":
        """The index in ``directory`` (:class:`~smofinder.core.errors.ManifestError` if there is none);
        ``jobs`` threads (or ``backend``) run a query's fan-out."""
        return cls(directory, jobs=jobs, backend=backend)

    @classmethod
    def build(cls, data_dir: str | Path, directory: str | Path = "shards", *, delta: float | None = None,
              feature: str | None = None, fps: float = DEFAULT_FPS, asf_dir: str | Path | None = None,
              shard_landmarks: int = DEFAULT_SHARD_LANDMARKS, capacity: int = 32, jobs: int = 1,
              backend: Backend | None = None, wait: float | None = None, on_wait=None, grace: float = DEFAULT_GRACE,
              progress=None, bvh: BVHOptions | None = None, query_jobs: int = 2) -> "Index":
        """Index every motion file below ``data_dir`` into ``directory``, replacing what it held, and
        open it (``report``: what the build did; bad files are skipped and listed in its ``failures``).
        ``delta``, ``feature``: of the new index (default: ``angles28up`` and its δ); ``jobs``
        processes (or ``backend``) do the files; the other keywords are those of :meth:`ingest`;
        ``query_jobs`` threads run the opened index's queries."""
        from smofinder.pipeline import lifecycle  # the writers: not loaded by a process that only queries

        report = lifecycle.build_index(data_dir, directory, **vars(Options(
            delta=delta, feature=feature, fps=fps, asf_dir=asf_dir, shard_landmarks=shard_landmarks,
            capacity=capacity, jobs=jobs, backend=backend, wait=wait, on_wait=on_wait, grace=grace,
            progress=progress, bvh=bvh or BVHOptions())))
        index = cls(directory, jobs=query_jobs)
        index.report = report
        return index

    def ingest(self, paths, *, fps: float = DEFAULT_FPS, asf_dir: str | Path | None = None,
               shard_landmarks: int = DEFAULT_SHARD_LANDMARKS, capacity: int = 32, jobs: int = 1,
               backend: Backend | None = None, wait: float | None = None, on_wait=None, grace: float = DEFAULT_GRACE,
               progress=None, bvh: BVHOptions | None = None) -> BuildReport:
        """Add the motion files ``paths`` (files or folders) to this index: new files go into new
        shards, a file indexed with the same content is skipped, a changed one replaces its old
        version; then this object reads the new generation.  ``fps``: the frame rate of AMC files;
        ``asf_dir``: a folder of skeletons; ``shard_landmarks``, ``capacity``: shard size and M-tree
        node capacity; ``jobs`` processes (or ``backend``) do the files; ``wait``: seconds to wait
        for another writer (``None``: as long as it takes), ``on_wait(message)`` told when waiting
        starts; ``grace``: seconds a retired shard file is kept; ``progress(done, total)``;
        ``bvh``: how BVH files are read (docs/lifecycle.md)."""
        return self._write("ingest", list(paths), Options(
            fps=fps, asf_dir=asf_dir, shard_landmarks=shard_landmarks, capacity=capacity, jobs=jobs,
            backend=backend, wait=wait, on_wait=on_wait, grace=grace, progress=progress, bvh=bvh or BVHOptions()))

    def reindex(self, data_dir: str | Path, *, fps: float = DEFAULT_FPS, asf_dir: str | Path | None = None,
                shard_landmarks: int = DEFAULT_SHARD_LANDMARKS, capacity: int = 32, jobs: int = 1,
                backend: Backend | None = None, wait: float | None = None, on_wait=None,
                grace: float = DEFAULT_GRACE, progress=None, bvh: BVHOptions | None = None) -> BuildReport:
        """Make this index match ``data_dir``: ingest new and changed files, drop deleted ones, replace
        damaged shards and compact small ones (a run with nothing to do writes nothing); then this
        object reads the new generation.  Keywords: as :meth:`ingest`."""
        return self._write("reindex", data_dir, Options(
            fps=fps, asf_dir=asf_dir, shard_landmarks=shard_landmarks, capacity=capacity, jobs=jobs,
            backend=backend, wait=wait, on_wait=on_wait, grace=grace, progress=progress, bvh=bvh or BVHOptions()))

    def _write(self, run: str, what, options: Options) -> BuildReport:
        from smofinder.pipeline import lifecycle

        self.report = getattr(lifecycle, run)(what, self.directory, **vars(options))
        self._read_shards()
        return self.report

    def verify(self) -> VerifyReport:
        """Check every live shard of this index's folder against the manifest, in itself and
        against the index (:func:`~smofinder.pipeline.verify.verify_index`)."""
        from smofinder.pipeline.verify import verify_index

        return verify_index(self.directory)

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
        is indexed (:func:`smofinder.motions.load.read_clip`)."""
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
              n_candidates: int = DEFAULTS.n_candidates, max_stretch: float = DEFAULTS.max_stretch,
              step: int = DEFAULTS.step, band: float = DEFAULTS.band, fastdtw_radius: int = DEFAULTS.fastdtw_radius,
              refine: bool = DEFAULTS.refine, warp_penalty: float | None = None) -> list[Match]:
        """The ``k`` passages most like frames ``start..end`` of ``path``, a motion
        file (``asf``: an AMC file's skeleton; ``fps``, ``bvh``: :meth:`read_clip`).
        At most ``per_motion`` passages of one motion; when ``path`` is indexed, no
        result but the self-match overlaps the clip's frames, and ``exclude_motion``
        leaves its motion out.  ``epsilon`` (default 0.4), ``dtw``, ``n_candidates``,
        ``max_stretch``, ``step``, ``band``, ``fastdtw_radius``, ``refine`` and
        ``warp_penalty`` (``None``: the feature's) are the query's knobs
        (:class:`~smofinder.query.settings.QuerySettings`, docs/method.md)."""
        feats, rate = self._clip(path, start, end, asf, fps, bvh)
        own = self.indexed(path)
        source = (int(own["id"]), start, end) if own is not None else None
        return self.query_features(feats, k=k, epsilon=epsilon, dtw=dtw, clip_fps=rate, source=source,
                                   per_motion=per_motion, exclude_motion=exclude_motion, n_candidates=n_candidates,
                                   max_stretch=max_stretch, step=step, band=band, fastdtw_radius=fastdtw_radius,
                                   refine=refine, warp_penalty=warp_penalty)

    def query_features(self, clip_features: np.ndarray, k: int = DEFAULTS.k, epsilon: float | None = None,
                       dtw: str = DEFAULTS.dtw, exclude=None, timings: dict | None = None,
                       clip_fps: float = REFERENCE_FPS, source: tuple[int, int, int] | None = None,
                       exclude_motion: bool = False, *, per_motion: int | None = None,
                       n_candidates: int = DEFAULTS.n_candidates, max_stretch: float = DEFAULTS.max_stretch,
                       step: int = DEFAULTS.step, band: float = DEFAULTS.band,
                       fastdtw_radius: int = DEFAULTS.fastdtw_radius, refine: bool = DEFAULTS.refine,
                       warp_penalty: float | None = None) -> list[Match]:
        """As :meth:`query`, for a clip given as feature vectors ``(n_frames, D)``
        at ``clip_fps``; ``source`` ``(motion_id, start, end)`` is where it was
        cut from, if from an indexed motion (``exclude``, ``timings``, ``source``:
        see :func:`smofinder.query.coordinator.run_query`)."""
        if not self.shards:
            if self.damaged:
                more = f" (and {len(self.damaged) - 1} more)" if len(self.damaged) > 1 else ""
                raise QueryError(f"no shard of the index could be read: {self.damaged[0]}{more}")
            return []  # an empty index
        s = QuerySettings(k=k, epsilon=DEFAULTS.epsilon if epsilon is None else epsilon, dtw=dtw, jobs=self.jobs,
                          per_motion=per_motion, n_candidates=n_candidates, max_stretch=max_stretch, step=step,
                          band=band, fastdtw_radius=fastdtw_radius, refine=refine,
                          warp_penalty=default_warp_penalty(self.feature) if warp_penalty is None else warp_penalty)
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
        (``.amc`` with ``OUT.asf`` beside it, or ``.bvh``: :mod:`smofinder.motions.export`);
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
        from smofinder.motions.export import export_motion  # its writers and converters are needed here only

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
    """:meth:`Index.open` (an older name)."""
    return Index.open(directory, jobs=jobs, backend=backend)
