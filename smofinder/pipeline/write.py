"""Step 5 of a run (:mod:`smofinder.pipeline.lifecycle`): the new shards,
packed from the processed motions and the kept motions of the shards that
are rewritten, each written under a temporary name, fsynced and renamed."""
from __future__ import annotations

import uuid
from pathlib import Path

import numpy as np

from smofinder.core.faults import crash_point
from smofinder.index.manifest import Manifest, RetiredShard, ShardEntry, file_checksum
from smofinder.index.shard import FeatureSpec, MotionRecord, Shard, write_shard
from smofinder.motions.load import load_skeleton
from smofinder.pipeline.options import BuildReport, Options
from smofinder.pipeline.plan import State
from smofinder.pipeline.publish import now_iso
from smofinder.pipeline.worker import feature_spec


def write_shards(mode: str, shards_dir: Path, old: Manifest | None, state: State, records: list[MotionRecord],
                 keep: set[str], spec: FeatureSpec, opt: Options, report: BuildReport) -> Manifest:
    """Write the new shards and return the manifest that publishes them (not written yet).

    Shards rewritten: every shard holding a path that is not kept, the
    redundant ones (listed twice, holding motions an earlier shard holds),
    and for ``reindex`` the damaged and the small ones (compaction); the kept
    motions of those move into the new shards with their ids, each once."""
    entries = unique_entries(old.shards) if old else []
    leaving = set(state.where) - keep
    affected = {file for path in leaving for file, _ in state.where[path]} | set(state.redundant)
    if mode == "index":
        affected = {e.file for e in entries}
    elif mode == "reindex":
        affected |= set(state.damaged) | state.outdated  # rewritten in the current format
        moving = any(state.where[p][0][0] in affected for p in keep if p in state.where)  # as kept_records moves
        affected |= to_compact(entries, state, affected, bool(records) or moving, opt.shard_landmarks)
    processed = {r.path for r in records}
    report.replaced = len(leaving & processed)
    report.added = len(records) - report.replaced
    report.removed = len(leaving - processed)
    report.damaged += list(state.damaged.values()) + list(state.redundant.values())
    report.upgraded = len(affected & state.outdated)
    report.compacted = sum(1 for f in affected - state.outdated - set(state.redundant)
                           if f in state.tables and not leaving & set(state.tables[f]["path"]))

    moved = kept_records(shards_dir, entries, state, affected, keep)
    next_id = old.next_motion_id if old else 0
    fresh = [(r, next_id + i) for i, r in enumerate(records)]
    pool = sorted(moved + fresh, key=lambda pair: pair[0].path)
    manifest = Manifest(feature=spec.feature, delta=float(spec.delta), generation=old.generation if old else 0,
                        next_motion_id=next_id + len(records), retired=list(old.retired) if old else [],
                        shards=[e for e in entries if e.file not in affected])
    report.frames = sum(int(state.tables[e.file]["n_frames"].sum()) for e in manifest.shards if e.file in state.tables)
    for group in pack([len(r.frames) for r, _ in pool], opt.shard_landmarks):
        members = [pool[i] for i in group]
        manifest.shards.append(write_shard_entry(shards_dir, [r for r, _ in members], spec, [i for _, i in members],
                                            opt.capacity))
        report.written += 1
        report.frames += sum(r.n_frames for r, _ in members)
        crash_point("shard-written")
        if any(i < next_id for _, i in members):  # holds motions moved from old shards
            crash_point("compaction")
    now = now_iso()
    manifest.retired += [RetiredShard(file, now) for file in sorted(affected)]
    report.retired = len(affected)
    return manifest


def unique_entries(entries: list[ShardEntry]) -> list[ShardEntry]:
    """``entries`` with each file once (its first entry)."""
    seen: set[str] = set()
    return [e for e in entries if not (e.file in seen or seen.add(e.file))]


def common_spec(records: list[MotionRecord], reference: FeatureSpec | None, feature: str, delta: float,
                 report: BuildReport) -> FeatureSpec:
    """The index's feature spec: ``reference`` (the existing shards'), else the
    first record's.  Records whose skeleton gives other feature columns are
    refused: removed from ``records`` and listed in ``report.failures``."""
    specs = {}
    for r in records:  # one spec a skeleton file (not setdefault: that makes the spec of every record)
        if r.skeleton not in specs:
            specs[r.skeleton] = feature_spec(load_skeleton(r.skeleton), feature, delta)
    if reference is None:
        if not records:
            return FeatureSpec(feature, float(delta), (), (), np.zeros(0))
        reference, against = specs[records[0].skeleton], records[0].skeleton
    else:
        against = "the index's"
    kept = []
    for r in records:
        spec = specs[r.skeleton]
        if spec.compatible(reference):
            kept.append(r)
        elif spec.feature_columns == reference.feature_columns and spec.feature == reference.feature:
            report.failures.append(f"{r.path}: the index's {reference.feature} weights or feature revision are not "
                                   f"this version's (an index built by an earlier SMoFinder); build a new index "
                                   f"with 'smofinder index'")
        else:
            report.failures.append(f"{r.path}: skeleton {r.skeleton} has other feature bones than {against}")
    records[:] = kept
    return reference


def to_compact(entries: list[ShardEntry], state: State, affected: set[str], writing: bool,
                limit: int) -> set[str]:
    """The small shards (under ``limit / 2`` landmarks) to merge: all of them when
    shards are being written anyway (``writing``: new motions, or kept ones moving
    out of ``affected`` shards), else only if merging them saves a shard (a shard
    that only loses motions is dropped without a write, and a lone small shard
    is not written again as it was)."""
    small = [e for e in entries if e.file in state.tables and e.file not in affected and e.landmarks < limit / 2]
    if writing:
        return {e.file for e in small}
    sizes = [int(n) for e in small for n in state.tables[e.file]["lm_count"]]
    if len(small) >= 2 and len(pack(sizes, limit)) < len(small):
        return {e.file for e in small}
    return set()


def kept_records(shards_dir: Path, entries: list[ShardEntry], state: State, affected: set[str],
                  keep: set[str]) -> list[tuple[MotionRecord, int]]:
    """The kept motions of the shards being rewritten, with their ids; a motion
    that several shards hold is taken from the first (``state.where``), once."""
    out = []
    for e in entries:
        if e.file in affected and e.file in state.tables and keep & set(state.tables[e.file]["path"]):
            shard = Shard(shards_dir / e.file, e.checksum)
            ids = shard.motions["id"]
            out += [(r, int(i)) for row, (r, i) in enumerate(zip(shard.records(), ids))
                    if r.path in keep and state.where[r.path][0] == (e.file, row)]
    return out


def pack(sizes: list[int], limit: int) -> list[list[int]]:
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


def write_shard_entry(shards_dir: Path, records: list[MotionRecord], spec: FeatureSpec, ids: list[int],
                 capacity: int) -> ShardEntry:
    name = f"shard-{uuid.uuid4().hex[:12]}.h5"
    path = shards_dir / name
    write_shard(path, records, spec, ids, capacity)
    return ShardEntry(file=name, checksum=file_checksum(path), bytes=path.stat().st_size,
                      motions=len(records), landmarks=sum(len(r.frames) for r in records))
