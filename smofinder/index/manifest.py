"""The manifest: the small JSON file that says which shards make the index.

``manifest.json`` beside the shards, format version 1::

    {
      "format": "smofinder-manifest", "format_version": 1,
      "generation": 3,               # +1 at every published change
      "feature": "angles28", "delta": 0.1,
      "next_motion_id": 186,         # motion ids are never reused
      "created": "2026-12-14T05:00:00+00:00",
      "shards": [{"file": "shard-1a2b3c4d5e6f.h5", "sha256": "…",
                  "bytes": 123456, "motions": 186, "landmarks": 13628}],
      "retired": [{"file": "shard-0f1e2d3c4b5a.h5", "since": "2026-12-14T04:00:00+00:00"}]
    }

It is replaced atomically (written to a temporary file, flushed, fsynced and
renamed over the old one), so a reader sees the old index or the new one.
``retired`` (absent in manifests of writers before it existed) lists the
shard files that have left the index and are kept, for readers that may still
be opening them, until a grace period after ``since`` has passed.
"""
from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

from smofinder.faults import crash_point
from smofinder.errors import ManifestError

FORMAT = "smofinder-manifest"
FORMAT_VERSION = 1
FILENAME = "manifest.json"


@dataclass
class ShardEntry:
    file: str
    sha256: str
    bytes: int
    motions: int
    landmarks: int


@dataclass
class RetiredShard:
    file: str
    since: str  # ISO 8601 UTC time it left the index


@dataclass
class Manifest:
    feature: str
    delta: float
    generation: int = 0
    next_motion_id: int = 0
    shards: list[ShardEntry] = field(default_factory=list)
    created: str = ""
    retired: list[RetiredShard] = field(default_factory=list)


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_manifest(directory: str | Path) -> Manifest:
    path = Path(directory) / FILENAME
    if not path.exists():
        raise ManifestError(f"no SMoFinder index at {directory} (no {FILENAME}; build one with 'smofinder index')")
    try:
        raw = json.loads(path.read_text())
        if raw.get("format") != FORMAT:
            raise ManifestError(f"{path}: not a SMoFinder manifest")
        if raw.get("format_version") != FORMAT_VERSION:
            raise ManifestError(f"{path}: manifest format version {raw.get('format_version')}, this SMoFinder reads {FORMAT_VERSION}")
        return Manifest(
            feature=raw["feature"], delta=float(raw["delta"]), generation=int(raw["generation"]),
            next_motion_id=int(raw["next_motion_id"]), created=raw.get("created", ""),
            shards=[ShardEntry(**s) for s in raw["shards"]],
            retired=[RetiredShard(**r) for r in raw.get("retired", [])],
        )
    except (ValueError, KeyError, TypeError) as e:
        raise ManifestError(f"{path}: damaged manifest ({e})") from None


def write_manifest(directory: str | Path, manifest: Manifest) -> None:
    """Publish ``manifest`` atomically: temp file, fsync, rename, fsync the folder."""
    directory = Path(directory)
    manifest.created = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    body = {"format": FORMAT, "format_version": FORMAT_VERSION, **asdict(manifest)}
    tmp = directory / f".{FILENAME}.tmp-{os.getpid()}"
    with open(tmp, "w") as f:
        json.dump(body, f, indent=2)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    crash_point("manifest-temp")
    os.replace(tmp, directory / FILENAME)
    fsync_dir(directory)


def fsync_dir(directory: str | Path) -> None:
    """Make the renames done in ``directory`` durable."""
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
