"""Checking an index: every live shard against its manifest entry, in itself
and against the others, by the same check the readers and the writers' plan
make (:func:`smofinder.index.reader.check_entries`)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from smofinder.index.manifest import read_manifest
from smofinder.index.reader import check_entries
from smofinder.pipeline.publish import leftovers


@dataclass
class VerifyReport:
    """What :func:`verify_index` found: ``problems`` maps each live shard file
    to ``None`` (sound) or the message naming its damage (its messages joined
    by ``; `` if it has several, a file listed twice say); ``leftovers`` are
    files of killed writers that the next ingest/reindex deletes."""

    generation: int
    problems: dict[str, str | None]
    leftovers: list[str]

    @property
    def ok(self) -> bool:
        return not any(self.problems.values())


def verify_index(shards_dir: str | Path) -> VerifyReport:
    """Check every live shard of the index in ``shards_dir`` against its
    manifest entry (present, same SHA-256, readable, same counts), in itself
    (its arrays agree with each other, its M-tree is valid) and against the
    index (its feature, δ and motion ids; no file listed twice, no motion
    held by two shards).  A manifest that cannot be read, or that names a
    file outside the folder, raises :class:`~smofinder.core.errors.ManifestError`."""
    shards_dir = Path(shards_dir)
    manifest = read_manifest(shards_dir)
    problems: dict[str, str | None] = {}
    for checked in check_entries(shards_dir, manifest):
        before, now = problems.get(checked.entry.file), checked.problem
        problems[checked.entry.file] = f"{before}; {now}" if before and now else before or now
    return VerifyReport(manifest.generation, problems, [p.name for p in leftovers(shards_dir, manifest)])
