"""Rebuilding a damaged manifest from the shard files of its folder (``reindex``).

A ``manifest.json`` that is not JSON, not an object, of the wrong format or
version, or with fields of the wrong types, cannot say which shards are the
index.  :func:`recover_manifest` makes a new one from what the folder holds:

* every file named like a shard (``shard-<12 hex>.h5``, not a link out of the
  folder) is read whole and checked in itself
  (:func:`~smofinder.index.reader.read_shard`); the ones that do not open or
  do not check out are retired;
* of those that check out, the shards of one feature and δ may be live:
  those still legible in the damaged manifest if a shard has them, else those
  of the shards holding the most motions (ties: the newest file);
* they are taken newest file first, each unless it holds a motion path that a
  newer one taken holds (so the retired files an interrupted or earlier run
  kept for readers, whose motions a newer shard holds, stay retired); the
  others are retired (a retired file is deleted a grace period later);
* ``next_motion_id`` is above every motion id of every shard that checks out
  and at least the damaged manifest's, if it is still legible; the
  ``generation`` is the damaged manifest's if it is still legible, else 0,
  and the run's publish adds 1 to it.

The run then goes on as usual: the plan compares the shards taken with the
motion files (changed and deleted files, motions held twice, damaged shards),
so the index ends up as a fresh ``smofinder index`` would build it.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

from smofinder.core.constants import DEFAULT_FEATURE, FEATURE_KINDS
from smofinder.core.errors import ShardError
from smofinder.feature.kinds import default_delta
from smofinder.index.manifest import FILENAME, Manifest, RetiredShard, ShardEntry, file_checksum, name_problem, outside
from smofinder.index.reader import read_shard
from smofinder.index.shard import FeatureSpec
from smofinder.pipeline.options import BuildReport, Options
from smofinder.pipeline.publish import SHARD_NAME, now_iso


@dataclass
class _Found:
    entry: ShardEntry
    spec: FeatureSpec
    mtime: int
    paths: set[str]


def recover_manifest(shards_dir: Path, problem: str, opt: Options, report: BuildReport) -> Manifest:
    """A manifest of the shard files in ``shards_dir`` in place of a damaged one
    (``problem`` names its damage; listed in ``report.damaged``); see the module."""
    legible = salvage(shards_dir)
    found: list[_Found] = []
    unusable: list[str] = []
    max_id = -1
    for p in sorted(shards_dir.iterdir()):
        if not SHARD_NAME.match(p.name) or name_problem(shards_dir, p.name) or not p.is_file():
            continue
        try:
            shard = read_shard(p)
        except ShardError:
            unusable.append(p.name)
            continue
        m = shard.motions
        if shard.n_motions:
            max_id = max(max_id, int(m["id"].max()))
        found.append(_Found(ShardEntry(p.name, file_checksum(p), p.stat().st_size, shard.n_motions, shard.n_landmarks),
                            shard.spec, p.stat().st_mtime_ns, set(m["path"])))
    groups: list[list[_Found]] = []
    for f in found:
        group = next((g for g in groups if g[0].spec.compatible(f.spec)), None)
        if group is None:
            groups.append([f])
        else:
            group.append(f)
    chosen = next((g for g in groups if (g[0].spec.feature, g[0].spec.delta) == (legible.get("feature"), legible.get("delta"))),
                  None) or max(groups, key=lambda g: (sum(f.entry.motions for f in g), max(f.mtime for f in g)),
                               default=[])
    live, held = [], set()
    for f in sorted(chosen, key=lambda f: (-f.mtime, f.entry.file)):
        if not f.paths & held:
            live.append(f.entry)
            held |= f.paths
    if chosen:
        feature, delta = chosen[0].spec.feature, chosen[0].spec.delta
    else:
        feature = opt.feature or legible.get("feature") or DEFAULT_FEATURE
        if opt.delta is not None:
            delta = float(opt.delta)
        else:
            delta = legible["delta"] if "delta" in legible and feature == legible.get("feature") else default_delta(feature)
    taken = {e.file for e in live}
    now = now_iso()
    retired = [RetiredShard(name, now) for name in sorted(unusable + [f.entry.file for f in found if f.entry.file not in taken])]
    manifest = Manifest(feature=feature, delta=float(delta), generation=legible.get("generation", 0),
                        next_motion_id=max(max_id + 1, legible.get("next_motion_id", 0)), shards=live, retired=retired)
    report.damaged.append(f"{problem}; rebuilt it from {len(live)} of the {len(found) + len(unusable)} shard file(s) "
                          f"in the folder ({len(retired)} retired)")
    report.repaired += 1
    return manifest


def salvage(shards_dir: Path) -> dict:
    """What can still be read of a damaged manifest's ``generation``,
    ``next_motion_id``, ``feature`` and ``delta`` (those that look right)."""
    path = shards_dir / FILENAME
    if not path.is_file() or outside(shards_dir, FILENAME):
        return {}
    try:
        text = path.read_bytes().decode("utf-8", "replace")
    except OSError:
        return {}
    out: dict = {}
    for key in ("generation", "next_motion_id"):
        hit = re.search(rf'"{key}"\s*:\s*(\d{{1,18}})\b', text)
        if hit:
            out[key] = int(hit.group(1))
    hit = re.search(r'"feature"\s*:\s*"([A-Za-z0-9]+)"', text)
    if hit and hit.group(1) in FEATURE_KINDS:
        out["feature"] = hit.group(1)
    hit = re.search(r'"delta"\s*:\s*([0-9][0-9.eE+-]*)', text)
    if hit:
        try:
            delta = float(hit.group(1))
        except ValueError:
            delta = math.nan
        if math.isfinite(delta) and delta > 0:
            out["delta"] = delta
    return out
