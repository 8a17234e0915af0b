"""The life of an index: building it, keeping it in step with a growing
library, and checking it.

:func:`build_index` (every file, from scratch), :func:`ingest` (the files
named) and :func:`reindex` (make the index match a folder) all run one path:

1. **Lock**: take the writer lock of the folder (:mod:`smofinder.pipeline.lock`).
2. **Recover**: read the manifest (``reindex`` rebuilds a damaged one from
   the shard files, :mod:`smofinder.pipeline.recover`, and drops entries
   naming files outside the folder), then delete what a killed writer left:
   temporary files (``.*.tmp-PID``) and shard files that the manifest does
   not name.
3. **Plan**: check every live shard as ``verify`` does
   (:func:`~smofinder.index.reader.check_entries`) and compare every file
   with the live motions.  A motion is
   *unchanged* when its path, the SHA-256 of its AMC file, its skeleton's
   path and SHA-256 and its frame rate are all as indexed; otherwise the
   file is *new* or *changed*.  ``reindex`` also drops the motions whose
   files are gone, and replaces shards that are damaged; a shard listed
   twice or holding motions an earlier one holds is rewritten without the
   copies.
4. **Process** the new and changed files in parallel (:mod:`smofinder.core.backend`).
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

import time
from pathlib import Path
from typing import Iterable

from smofinder.index.shard import FeatureSpec, MotionRecord
from smofinder.core.backend import Backend
from smofinder.pipeline.lock import writer_lock
from smofinder.core.constants import DEFAULT_GRACE, DEFAULT_SHARD_LANDMARKS
from smofinder.core.errors import SettingsMismatch
from smofinder.pipeline.options import BuildReport, Options
from smofinder.pipeline.plan import State, find_files, plan, read_old, read_state, run_settings
from smofinder.pipeline.publish import clean, leftovers, publish
from smofinder.pipeline.verify import VerifyReport, verify_index
from smofinder.pipeline.worker import process_files
from smofinder.pipeline.write import common_spec, write_shards

__all__ = ["DEFAULT_GRACE", "DEFAULT_SHARD_LANDMARKS", "BuildReport", "Options", "SettingsMismatch", "VerifyReport",
           "build_from_records", "build_index", "ingest", "leftovers", "reindex", "verify_index"]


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


def build_from_records(records: list[MotionRecord], shards_dir: str | Path, spec: FeatureSpec,
                       **options) -> BuildReport:
    """A new index in ``shards_dir`` of motions processed already (``records``
    of the feature ``spec``; motions made by a benchmark, say), replacing what
    it held, by the same steps as :func:`build_index` (options: :class:`Options`)."""
    t0 = time.perf_counter()
    shards_dir, opt, report = Path(shards_dir), Options(**options), BuildReport()
    with writer_lock(shards_dir, f"index {len(records)} motions", opt.wait, opt.on_wait):
        old = read_old(shards_dir, "index", opt, report)
        report.cleaned = clean(shards_dir, old)
        records = sorted(records, key=lambda r: r.path)
        manifest = write_shards("index", shards_dir, old, State(), records, set(), spec, opt, report)
        publish(shards_dir, old, manifest, opt.grace, report)
    report.seconds = time.perf_counter() - t0
    return report


def _run(mode: str, roots: list, shards_dir: str | Path, opt: Options) -> BuildReport:
    t0 = time.perf_counter()
    shards_dir = Path(shards_dir)
    report = BuildReport()
    backend = opt.backend or Backend("loky", jobs=opt.jobs)
    try:
        with writer_lock(shards_dir, f"{mode} {' '.join(map(str, roots))}", opt.wait, opt.on_wait):
            old = read_old(shards_dir, mode, opt, report)
            report.cleaned = clean(shards_dir, old)
            feature, delta = run_settings(mode, old, opt, shards_dir)
            state = read_state(shards_dir, old) if old and mode != "index" else State()
            files = find_files(roots, opt.asf_dir, report)
            todo, keep = plan(mode, files, state, opt.fps, report, opt.bvh)
            records = process_files(todo, feature, delta, opt.fps, backend, opt.progress, report, opt.bvh)
            spec = common_spec(records, state.spec, feature, delta, report)
            manifest = write_shards(mode, shards_dir, old, state, records, keep, spec, opt, report)
            publish(shards_dir, old, manifest, opt.grace, report)
    finally:
        if opt.backend is None:
            backend.close()
    report.seconds = time.perf_counter() - t0
    return report
