"""The settings of a build, ingest or reindex run, and the report of what it did."""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from smofinder.core.constants import DEFAULT_FPS, DEFAULT_GRACE, DEFAULT_SHARD_LANDMARKS
from smofinder.formats.bvh import BVHOptions
from smofinder.core.backend import Backend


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
    ``file:line: reason``; ``damaged`` each damaged shard found (and each
    repair of the manifest: a damaged manifest rebuilt, entries dropped, a
    file listed twice, motions held by two shards); ``notes`` what was left
    out without being an error (a take of a file that does not move)."""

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
    upgraded: int = 0  # shards of an older format rewritten (reindex)
    cleaned: int = 0
    repaired: int = 0  # manifest repairs that rewrite no shard (entries dropped, the manifest rebuilt)
    failures: list[str] = field(default_factory=list)
    damaged: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # what was left out on purpose (a take that does not move)

    @property
    def changed(self) -> bool:
        """Whether the run published a new generation of the index."""
        return bool(self.written or self.retired or self.repaired)
