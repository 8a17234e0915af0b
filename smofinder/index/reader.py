"""Reading an index: its manifest and the shards it names, all of one generation."""
from __future__ import annotations

from pathlib import Path

from smofinder.index.manifest import Manifest, ShardEntry, read_manifest
from smofinder.index.shard import Shard, ShardError


def load_entry(directory: Path, entry: ShardEntry) -> Shard:
    """The shard a manifest entry names, checked against it (checksum, counts);
    :class:`ShardError` naming the file if it is missing or damaged."""
    shard = Shard(directory / entry.file, entry.sha256)
    if (shard.n_motions, shard.n_landmarks) != (entry.motions, entry.landmarks):
        raise ShardError(f"{shard.path}: damaged shard: it holds {shard.n_motions} motions and {shard.n_landmarks} "
                         f"landmarks, the manifest says {entry.motions} and {entry.landmarks}")
    return shard


def open_shards(directory: Path, attempts: int = 5) -> tuple[Manifest, list[Shard], list[str]]:
    """The manifest, its readable shards, and one message per shard that could
    not be read (missing or damaged), all of one generation: if a shard is
    missing because a writer published a newer manifest meanwhile, the newer
    one is read instead."""
    for _ in range(attempts):
        manifest = read_manifest(directory)
        shards, damaged = [], []
        for entry in manifest.shards:
            try:
                shards.append(load_entry(directory, entry))
            except ShardError as e:
                damaged.append(str(e))
        if not damaged or [s.file for s in read_manifest(directory).shards] == [s.file for s in manifest.shards]:
            break
    return manifest, shards, damaged
