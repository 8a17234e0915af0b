"""Steps 2 and 6 of a run (:mod:`smofinder.pipeline.lifecycle`): deleting what
killed writers left, and publishing a new manifest in one atomic swap."""
from __future__ import annotations

import datetime as _dt
import re
from pathlib import Path

from smofinder.core.faults import crash_point
from smofinder.index.manifest import Manifest, RetiredShard, fsync_dir, name_problem, write_manifest
from smofinder.pipeline.options import BuildReport

TEMP_NAME = re.compile(r"^\..+\.tmp-\d+$")
SHARD_NAME = re.compile(r"^shard-[0-9a-f]{12}\.h5$")


def leftovers(shards_dir: Path, manifest: Manifest | None) -> list[Path]:
    """Temporary files, and shard files that no manifest entry (live or retired)
    names, in the folder itself (a folder of such a name is not one of them;
    a symbolic link is, and deleting it deletes the link, never its target)."""
    named = set()
    if manifest:
        named = {s.file for s in manifest.shards} | {r.file for r in manifest.retired}
    return sorted(p for p in shards_dir.iterdir()
                  if (TEMP_NAME.match(p.name) or (SHARD_NAME.match(p.name) and p.name not in named))
                  and (p.is_symlink() or not p.is_dir()))


def clean(shards_dir: Path, old: Manifest | None) -> int:
    """Delete the leftovers of killed writers (safe: only the lock holder writes); returns how many."""
    found = leftovers(shards_dir, old)
    for p in found:
        p.unlink(missing_ok=True)
    return len(found)


def now_iso() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def expired_shards(retired: list[RetiredShard], grace: float) -> list[RetiredShard]:
    now = _dt.datetime.now(_dt.timezone.utc)
    return [r for r in retired if (now - _dt.datetime.fromisoformat(r.since)).total_seconds() >= grace]


def publish(shards_dir: Path, old: Manifest | None, manifest: Manifest, grace: float, report: BuildReport) -> None:
    """Swap in ``manifest`` if anything changed (or retired files are due to go),
    then delete the retired shard files whose grace period has passed (only
    plain file names of the folder: a manifest naming others is refused when
    it is read, see :func:`~smofinder.index.manifest.load_manifest`)."""
    expired = expired_shards(old.retired, grace) if old else []
    changed = report.changed or old is None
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
            if name_problem(shards_dir, r.file) is None:
                (shards_dir / r.file).unlink(missing_ok=True)
        report.cleaned += len(expired)
    report.generation = manifest.generation
    report.shards = len(manifest.shards)
    report.motions = sum(e.motions for e in manifest.shards)
    report.landmarks = sum(e.landmarks for e in manifest.shards)
    report.bytes = sum(e.bytes for e in manifest.shards)
