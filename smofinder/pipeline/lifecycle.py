"""The life of an index: building it, keeping it in step with a growing
library, and checking it.

:func:`build_index` (every file, from scratch), :func:`ingest` (the files
named) and :func:`reindex` (make the index match a folder) all run one path:

1. **Lock**: take the writer lock of the folder (:mod:`smofinder.pipeline.lock`).
2. **Recover**: delete what a killed writer left: temporary files
   (``.*.tmp-PID``) and shard files that the manifest does not name.
3. **Plan**: compare every file with the live motions.  A motion is
   *unchanged* when its path, the SHA-256 of its AMC file, its skeleton's
   path and SHA-256 and its frame rate are all as indexed; otherwise the
   file is *new* or *changed*.  ``reindex`` also drops the motions whose
   files are gone, and replaces shards that are damaged.
4. **Process** the new and changed files in parallel (:mod:`smofinder.pipeline.backend`).
   A bad file is listed as ``file:line: reason`` and never indexed in part;
   an old version of it leaves the index, as a fresh build would not have it.
5. **Write**: the new motions, plus the surviving motions of every shard that
   loses one (for ``reindex`` also of every *small* shard, under half of
   ``shard_landmarks``: compaction), sorted by path and packed into new
   shards with their own M-trees, each under a temporary name, fsynced,
   renamed.  Shards that nothing touched stay as they are, and motion ids
   stay with their motions.
6. **Publish**: one atomic swap of the manifest.  Shards that left the index
   are *retired*: listed in the manifest with the time they left.

**Readers** never lock.  A reader reads the manifest and then the shard
files it names; shard files never change once written.  The rule that keeps
that safe: *a shard file is deleted only by a writer that runs at least
``grace`` seconds (default an hour) after the file left the index*, so a
reader that opens an index within the grace period after reading its
manifest always finds every file (and :func:`~smofinder.index.reader.open_shards`
reads the newer manifest if it ever does not).  A ``kill -9`` anywhere leaves
the manifest of before or after the run, and every file either names still
exist; the next run deletes the leftovers and does the work again.
"""
from __future__ import annotations

import datetime as _dt
import re
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
from joblib import delayed

from smofinder.constants import DEFAULT_FPS
from smofinder.errors import FormatError
from smofinder.faults import crash_point
from smofinder.feature.kinds import DEFAULT_FEATURE, default_delta
from smofinder.formats.bvh import BVHOptions
from smofinder.formats.library import SkeletonFinder, find_motion_files
from smofinder.index.manifest import (Manifest, ManifestError, RetiredShard, ShardEntry, file_sha256, fsync_dir,
                                      read_manifest, write_manifest)
from smofinder.index.reader import load_entry
from smofinder.index.shard import FeatureSpec, MotionRecord, Shard, ShardError, read_motion_table, write_shard
from smofinder.load import load_skeleton, motion_fps
from smofinder.pipeline.backend import Backend
from smofinder.pipeline.lock import writer_lock
from smofinder.pipeline.worker import feature_spec, process_safely

DEFAULT_GRACE = 3600.0  # seconds a retired shard file is kept for readers
DEFAULT_SHARD_LANDMARKS = 100_000  # landmarks a new shard is filled up to
_TEMP = re.compile(r"^\..+\.tmp-\d+$")
_SHARD = re.compile(r"^shard-[0-9a-f]{12}\.h5$")


class SettingsMismatch(ValueError):
    """Asked to ingest or reindex with another feature or δ than the index has."""


@dataclass
class Options:
    """Settings of a build, ingest or reindex run.

    ``delta``, ``feature``: of a new index (``None``: the existing index's, or
    the defaults); an existing index keeps its own, and other values are
    refused except by :func:`build_index`.  ``fps``: frame rate of the files.
    ``asf_dir``: folder of skeletons (see :mod:`smofinder.formats.library`).
    ``shard_landmarks``: landmarks per shard at most; ``capacity``: M-tree
    node capacity.  ``jobs`` / ``backend``: where files are processed
    (default ``jobs`` loky processes).  ``wait``: seconds to wait for another
    writer (``None``: as long as it takes, 0: not at all); ``on_wait(message)``
    is told when waiting starts.  ``grace``: seconds a retired shard file is
    kept.  ``progress(done, total)`` is called as files finish.  ``bvh``: how
    BVH files are read (their frame rate: ``bvh.fps``, else their header)."""

    delta: float | None = None
    feature: str | None = None
    fps: float = DEFAULT_FPS
    asf_dir: str | Path | None = None
    shard_landmarks: int = DEFAULT_SHARD_LANDMARKS
    capacity: int = 32
    jobs: int = 1
    backend: Backend | None = None
    wait: float | None = None
    on_wait: Callable[[str], None] | None = None
    grace: float = DEFAULT_GRACE
    progress: Callable[[int, int], None] | None = None
    bvh: BVHOptions = field(default_factory=BVHOptions)


@dataclass
class BuildReport:
    """What a build, ingest or reindex run did.  ``motions``, ``frames``,
    ``landmarks``, ``shards``, ``bytes`` and ``generation`` describe the
    index after the run; ``failures`` lists each bad file as
    ``file:line: reason``; ``damaged`` each damaged shard found."""

    motions: int = 0
    frames: int = 0
    landmarks: int = 0
    shards: int = 0
    bytes: int = 0
    generation: int = 0
    seconds: float = 0.0
    checked: int = 0
    added: int = 0
    replaced: int = 0
    removed: int = 0
    unchanged: int = 0
    written: int = 0
    retired: int = 0
    compacted: int = 0
    cleaned: int = 0
    failures: list[str] = field(default_factory=list)
    damaged: list[str] = field(default_factory=list)

    @property
    def changed(self) -> bool:
        """Whether the run published a new generation of the index."""
        return bool(self.written or self.retired)


def build_index(data_dir: str | Path, shards_dir: str | Path, **options) -> BuildReport:
    """Index every AMC and BVH file below ``data_dir`` into ``shards_dir``, replacing
    what it held (options: :class:`Options`).  Bad files are skipped and
    listed in the report's ``failures``."""
    return _run("index", [data_dir], shards_dir, Options(**options))


def ingest(paths: Iterable[str | Path], shards_dir: str | Path, **options) -> BuildReport:
    """Add the AMC and BVH files ``paths`` (files or folders) to the index in
    ``shards_dir`` (created if there is none): new files go into new shards,
    a file indexed with the same content is skipped, a changed file replaces
    its old version (options: :class:`Options`)."""
    return _run("ingest", list(paths), shards_dir, Options(**options))


def reindex(data_dir: str | Path, shards_dir: str | Path, **options) -> BuildReport:
    """Make the index in ``shards_dir`` match ``data_dir``: ingest new and
    changed files, drop deleted ones, replace damaged shards and compact small
    ones; a run with nothing to do writes nothing (options: :class:`Options`)."""
    return _run("reindex", [data_dir], shards_dir, Options(**options))


@dataclass
class _File:
    """A motion file found on disk, paired with its skeleton (or the reason it cannot be)."""

    amc: str
    asf: str | None = None
    error: str | None = None
    key: tuple = ()  # (AMC sha256, skeleton, skeleton sha256, fps), as the index stores them


@dataclass
class _State:
    """The live shards as a run sees them: the motion table of every readable
    one (by file name), where each indexed path is, the index's feature spec,
    and a message per damaged shard."""

    tables: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    where: dict[str, list[tuple[str, int]]] = field(default_factory=dict)
    spec: FeatureSpec | None = None
    damaged: dict[str, str] = field(default_factory=dict)


def _run(mode: str, roots: list, shards_dir: str | Path, opt: Options) -> BuildReport:
    t0 = time.perf_counter()
    shards_dir = Path(shards_dir)
    report = BuildReport()
    backend = opt.backend or Backend("loky", jobs=opt.jobs)
    try:
        with writer_lock(shards_dir, f"{mode} {' '.join(map(str, roots))}", opt.wait, opt.on_wait):
            old = _read_old(shards_dir, mode)
            report.cleaned = _clean(shards_dir, old)
            feature, delta = _settings(mode, old, opt, shards_dir)
            state = _read_state(shards_dir, old) if old and mode != "index" else _State()
            files = _find(roots, opt.asf_dir, report)
            todo, keep = _plan(mode, files, state, opt.fps, report, opt.bvh)
            records = _process(todo, feature, delta, opt.fps, backend, opt.progress, report, opt.bvh)
            manifest = _write(mode, shards_dir, old, state, records, keep, feature, delta, opt, report)
            _publish(shards_dir, old, manifest, opt.grace, report)
    finally:
        if opt.backend is None:
            backend.close()
    report.seconds = time.perf_counter() - t0
    return report


def _read_old(shards_dir: Path, mode: str) -> Manifest | None:
    """The current manifest (``None``: no index yet).  A damaged one stops
    ingest and reindex; a full build replaces it."""
    try:
        return read_manifest(shards_dir)
    except ManifestError:
        if mode == "index" or not (shards_dir / "manifest.json").exists():
            return None
        raise


def leftovers(shards_dir: Path, manifest: Manifest | None) -> list[Path]:
    """Temporary files, and shard files that no manifest entry (live or retired) names."""
    named = set()
    if manifest:
        named = {s.file for s in manifest.shards} | {r.file for r in manifest.retired}
    return sorted(p for p in shards_dir.iterdir()
                  if _TEMP.match(p.name) or (_SHARD.match(p.name) and p.name not in named))


def _clean(shards_dir: Path, old: Manifest | None) -> int:
    """Delete the leftovers of killed writers (safe: only the lock holder writes); returns how many."""
    found = leftovers(shards_dir, old)
    for p in found:
        p.unlink(missing_ok=True)
    return len(found)


def _settings(mode: str, old: Manifest | None, opt: Options, shards_dir: Path) -> tuple[str, float]:
    """The feature and δ of the run: the existing index's, except for a full build."""
    if old is None or mode == "index":
        feature = opt.feature or DEFAULT_FEATURE
        delta = default_delta(feature) if opt.delta is None else float(opt.delta)
        if delta <= 0:
            raise ValueError(f"delta must be positive, got {delta}")
        return feature, delta
    for name, asked, have in (("feature", opt.feature, old.feature), ("delta", opt.delta, old.delta)):
        if asked is not None and asked != have:
            raise SettingsMismatch(f"the index in {shards_dir} has {name} {have}, not {asked}; {mode} keeps it "
                             f"(build a new index with 'smofinder index' to change it)")
    return old.feature, old.delta


def _read_state(shards_dir: Path, old: Manifest) -> _State:
    """The motion tables of the live shards, their checksums checked."""
    state = _State()
    for entry in old.shards:
        try:
            spec, table = read_motion_table(shards_dir / entry.file, entry.sha256)
            if len(table["id"]) != entry.motions:
                raise ShardError(f"{shards_dir / entry.file}: damaged shard: it holds {len(table['id'])} motions, "
                                 f"the manifest says {entry.motions}")
        except ShardError as e:
            state.damaged[entry.file] = str(e)
            continue
        state.spec = state.spec or spec
        state.tables[entry.file] = table
        for row, path in enumerate(table["path"]):
            state.where.setdefault(path, []).append((entry.file, row))
    return state


def _find(roots: list, asf_dir: str | Path | None, report: BuildReport) -> list[_File]:
    """Every AMC and BVH file below ``roots``, paired with its skeleton, once each, sorted by path."""
    files: dict[str, _File] = {}
    for root in roots:
        finder = SkeletonFinder(root if Path(root).is_dir() else None, asf_dir)
        for amc in find_motion_files(root):
            path = str(amc.resolve())
            if path not in files:
                try:
                    files[path] = _File(path, str(finder(amc).resolve()))
                except FormatError as e:
                    files[path] = _File(path, error=str(e))
    report.checked = len(files)
    return [files[p] for p in sorted(files)]


def _plan(mode: str, files: list[_File], state: _State, fps: float,
          report: BuildReport, bvh: BVHOptions) -> tuple[list[_File], set[str]]:
    """The files to process (new or changed), and the indexed paths that stay
    as they are: unchanged files, and for ``ingest`` every path it was not given.
    Every other indexed path leaves the index (its new version, if it has a
    good one, comes back with the processed files)."""
    skeleton_sha: dict[str, str] = {}
    todo, keep = [], set()
    for f in files:
        if f.error:
            report.failures.append(f.error)
            continue
        try:
            if f.asf not in skeleton_sha:
                skeleton_sha[f.asf] = file_sha256(f.asf)
            f.key = (file_sha256(f.amc) if mode != "index" else "", f.asf, skeleton_sha[f.asf], motion_fps(f.amc, fps, bvh))
        except OSError as e:
            report.failures.append(f"{e.filename}: cannot read it ({e.strerror or e})")
            continue
        if f.amc in state.where and all(_indexed_key(state, *at) == f.key for at in state.where[f.amc]):
            keep.add(f.amc)
        else:
            todo.append(f)
    if mode == "ingest":
        keep |= set(state.where) - {f.amc for f in files}
    report.unchanged = len(keep & {f.amc for f in files})
    return todo, keep


def _indexed_key(state: _State, file: str, row: int) -> tuple:
    t = state.tables[file]
    return (t["sha256"][row], t["skeleton"][row], t["skeleton_sha256"][row], float(t["fps"][row]))


def _process(todo: list[_File], feature: str, delta: float, fps: float, backend: Backend,
             progress: Callable[[int, int], None] | None, report: BuildReport, bvh: BVHOptions) -> list[MotionRecord]:
    """Parse and segment ``todo`` in parallel, sorted by path; bad files go to ``report.failures``."""
    records = []
    if len(todo) > 1:
        results = backend.parallel(return_as="generator")(
            delayed(process_safely)(f.amc, f.asf, feature, delta, fps, bvh) for f in todo)
    else:  # starting workers would take longer than the file
        results = (process_safely(f.amc, f.asf, feature, delta, fps, bvh) for f in todo)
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


def _write(mode: str, shards_dir: Path, old: Manifest | None, state: _State, records: list[MotionRecord],
           keep: set[str], feature: str, delta: float, opt: Options, report: BuildReport) -> Manifest:
    """Write the new shards and return the manifest that publishes them (not written yet).

    Shards rewritten: every shard holding a path that is not kept, and for
    ``reindex`` the damaged and the small ones (compaction); the kept motions
    of those move into the new shards with their ids."""
    entries = old.shards if old else []
    spec = _common_spec(records, state.spec, feature, delta, report)
    leaving = set(state.where) - keep
    affected = {file for path in leaving for file, _ in state.where[path]}
    if mode == "index":
        affected = {e.file for e in entries}
    elif mode == "reindex":
        affected |= set(state.damaged)
        affected |= _to_compact(entries, state, affected, bool(records), opt.shard_landmarks)
    processed = {r.path for r in records}
    report.replaced = len(leaving & processed)
    report.added = len(records) - report.replaced
    report.removed = len(leaving - processed)
    report.damaged = list(state.damaged.values())
    report.compacted = sum(1 for f in affected if f in state.tables and not leaving & set(state.tables[f]["path"]))

    moved = _kept_records(shards_dir, entries, state, affected, keep)
    next_id = old.next_motion_id if old else 0
    fresh = [(r, next_id + i) for i, r in enumerate(records)]
    pool = sorted(moved + fresh, key=lambda pair: pair[0].path)
    manifest = Manifest(feature=feature, delta=float(delta), generation=old.generation if old else 0,
                        next_motion_id=next_id + len(records), retired=list(old.retired) if old else [],
                        shards=[e for e in entries if e.file not in affected])
    report.frames = sum(int(state.tables[e.file]["n_frames"].sum()) for e in manifest.shards if e.file in state.tables)
    for group in _pack([len(r.frames) for r, _ in pool], opt.shard_landmarks):
        members = [pool[i] for i in group]
        manifest.shards.append(_write_shard(shards_dir, [r for r, _ in members], spec, [i for _, i in members],
                                            opt.capacity))
        report.written += 1
        report.frames += sum(r.n_frames for r, _ in members)
        crash_point("shard-written")
        if any(i < next_id for _, i in members):  # holds motions moved from old shards
            crash_point("compaction")
    now = _now()
    manifest.retired += [RetiredShard(file, now) for file in sorted(affected)]
    report.retired = len(affected)
    return manifest


def _common_spec(records: list[MotionRecord], reference: FeatureSpec | None, feature: str, delta: float,
                 report: BuildReport) -> FeatureSpec:
    """The index's feature spec: ``reference`` (the existing shards'), else the
    first record's.  Records whose skeleton gives other feature columns are
    refused: removed from ``records`` and listed in ``report.failures``."""
    specs = {}
    for r in records:
        specs.setdefault(r.skeleton, feature_spec(load_skeleton(r.skeleton), feature, delta))
    if reference is None:
        if not records:
            return FeatureSpec(feature, float(delta), (), (), np.zeros(0))
        reference, against = specs[records[0].skeleton], records[0].skeleton
    else:
        against = "the index's"
    kept = []
    for r in records:
        if specs[r.skeleton].compatible(reference):
            kept.append(r)
        else:
            report.failures.append(f"{r.path}: skeleton {r.skeleton} has other feature bones than {against}")
    records[:] = kept
    return reference


def _to_compact(entries: list[ShardEntry], state: _State, affected: set[str], writing: bool,
                limit: int) -> set[str]:
    """The small shards (under ``limit / 2`` landmarks) to merge: all of them when
    shards are being written anyway, else only if merging them saves a shard."""
    small = [e for e in entries if e.file in state.tables and e.file not in affected and e.landmarks < limit / 2]
    if affected or writing:
        return {e.file for e in small}
    sizes = [int(n) for e in small for n in state.tables[e.file]["lm_count"]]
    if len(small) >= 2 and len(_pack(sizes, limit)) < len(small):
        return {e.file for e in small}
    return set()


def _kept_records(shards_dir: Path, entries: list[ShardEntry], state: _State, affected: set[str],
                  keep: set[str]) -> list[tuple[MotionRecord, int]]:
    """The kept motions of the shards being rewritten, with their ids."""
    out = []
    for e in entries:
        if e.file in affected and e.file in state.tables and keep & set(state.tables[e.file]["path"]):
            shard = Shard(shards_dir / e.file, e.sha256)
            ids = shard.motions["id"]
            out += [(r, int(i)) for r, i in zip(shard.records(), ids) if r.path in keep]
    return out


def _pack(sizes: list[int], limit: int) -> list[list[int]]:
    """Group items (landmark counts, in order) into groups of at most ``limit``
    landmarks, first fit (an item larger than ``limit`` gets a group of its
    own).  First fit leaves at most one group under ``limit / 2``, so a packed
    index has nothing left to compact."""
    groups: list[list[int]] = []
    room: list[int] = []
    for i, n in enumerate(sizes):
        g = next((j for j, r in enumerate(room) if n <= r), None)
        if g is None:
            groups.append([])
            room.append(limit)
            g = len(groups) - 1
        groups[g].append(i)
        room[g] -= n
    return groups


def _write_shard(shards_dir: Path, records: list[MotionRecord], spec: FeatureSpec, ids: list[int],
                 capacity: int) -> ShardEntry:
    name = f"shard-{uuid.uuid4().hex[:12]}.h5"
    path = shards_dir / name
    write_shard(path, records, spec, ids, capacity)
    return ShardEntry(file=name, sha256=file_sha256(path), bytes=path.stat().st_size,
                      motions=len(records), landmarks=sum(len(r.frames) for r in records))


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def _expired(retired: list[RetiredShard], grace: float) -> list[RetiredShard]:
    now = _dt.datetime.now(_dt.timezone.utc)
    return [r for r in retired if (now - _dt.datetime.fromisoformat(r.since)).total_seconds() >= grace]


def _publish(shards_dir: Path, old: Manifest | None, manifest: Manifest, grace: float, report: BuildReport) -> None:
    """Swap in ``manifest`` if anything changed (or retired files are due to go),
    then delete the retired shard files whose grace period has passed."""
    expired = _expired(old.retired, grace) if old else []
    changed = report.written or report.retired or old is None
    if changed:
        manifest.generation += 1
    if changed or expired:
        gone = {r.file for r in expired}
        manifest.retired = [r for r in manifest.retired if r.file not in gone]
        fsync_dir(shards_dir)  # the new shards' renames are durable before the manifest names them
        crash_point("before-manifest")
        write_manifest(shards_dir, manifest)
        crash_point("after-manifest")
        for r in expired:
            (shards_dir / r.file).unlink(missing_ok=True)
        report.cleaned += len(expired)
    report.generation = manifest.generation
    report.shards = len(manifest.shards)
    report.motions = sum(e.motions for e in manifest.shards)
    report.landmarks = sum(e.landmarks for e in manifest.shards)
    report.bytes = sum(e.bytes for e in manifest.shards)


@dataclass
class VerifyReport:
    """What :func:`verify_index` found: ``problems`` maps each live shard file
    to ``None`` (sound) or the message naming its damage; ``leftovers`` are
    files of killed writers that the next ingest/reindex deletes."""

    generation: int
    problems: dict[str, str | None]
    leftovers: list[str]

    @property
    def ok(self) -> bool:
        return not any(self.problems.values())


def verify_index(shards_dir: str | Path) -> VerifyReport:
    """Check every live shard of the index in ``shards_dir`` against its
    manifest entry: present, same SHA-256, readable, same counts."""
    shards_dir = Path(shards_dir)
    manifest = read_manifest(shards_dir)
    problems: dict[str, str | None] = {}
    for entry in manifest.shards:
        try:
            load_entry(shards_dir, entry)
            problems[entry.file] = None
        except ShardError as e:
            problems[entry.file] = str(e)
    return VerifyReport(manifest.generation, problems, [p.name for p in leftovers(shards_dir, manifest)])
