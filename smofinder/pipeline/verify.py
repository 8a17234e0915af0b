"""Checking an index: every live shard against its manifest entry."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from smofinder.index.manifest import read_manifest
from smofinder.index.reader import load_entry
from smofinder.index.shard import ShardError
from smofinder.pipeline.publish import leftovers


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
