"""Reading an index: its manifest and the shards it names, all of one generation,
and the one check of a shard that readers, ``verify`` and the writers' plan share.

A shard is *damaged* (left out by readers, named by ``verify``, rebuilt from
the motion files by ``reindex``) when its file is missing, its SHA-256 or
counts are not its manifest entry's, it cannot be read, its arrays disagree
with each other (:func:`check_shard`), its feature or δ are not the index's,
or its motion ids are not the index's (not below ``next_motion_id``, or the id
of another motion of an earlier shard).  A sound shard is *redundant* when
the manifest lists its file again, or when it holds a motion path that an
earlier shard holds too: readers leave it out (each result is given once),
``verify`` names it and the writers rewrite it without the copies.
"""
from __future__ import annotations

from collections import deque
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np

from smofinder.core.errors import one_line
from smofinder.index.manifest import Manifest, ShardEntry, read_manifest
from smofinder.index.mtree import tables_finite
from smofinder.index.shard import FeatureSpec, Shard, ShardError, map_shard

# what reading a damaged file can raise besides ShardError (h5py and numpy on arrays of the wrong shape or type)
READ_ERRORS = (OSError, KeyError, ValueError, IndexError, TypeError, AttributeError, RuntimeError)


def _begin_entry(directory: Path, entry: ShardEntry, manifest: Manifest | None, mapped,
                 pool: Executor | None) -> Callable[[], Shard]:
    """The shard a manifest entry names, checked against it (checksum, counts),
    in itself (:func:`check_shard`) and, with ``manifest``, against the
    index's feature and δ, but for the check of its points, which runs in ``pool`` meanwhile:
    the function returned waits for it and returns the shard.  :class:`ShardError` naming
    the file if it is missing or damaged (``mapped``: the file as
    :func:`~smofinder.index.shard.map_shard` mapped it and checked its checksum)."""
    shard = _open_shard(Path(directory) / entry.file, entry.checksum, mapped)
    finish = _begin_check(shard, pool)
    if (shard.n_motions, shard.n_landmarks) != (entry.motions, entry.landmarks):
        raise ShardError(f"{shard.path}: damaged shard: it holds {shard.n_motions} motions and {shard.n_landmarks} "
                         f"landmarks, the manifest says {entry.motions} and {entry.landmarks}")
    if manifest is not None and (shard.spec.feature, shard.spec.delta) != (manifest.feature, manifest.delta):
        raise ShardError(f"{shard.path}: damaged shard: its feature is {shard.spec.feature} with δ {shard.spec.delta}, "
                         f"the index's {manifest.feature} with δ {manifest.delta}")
    return finish


def read_shard(path: Path, checksum: str | None = None, mapped=None) -> Shard:
    """The shard file at ``path`` (its bytes checked first, with ``checksum``, unless
    ``mapped`` did), checked in itself (:func:`check_shard`); :class:`ShardError` naming the
    file if it is missing or damaged, whatever the damage."""
    return check_shard(_open_shard(path, checksum, mapped))


def _open_shard(path: Path, checksum: str | None, mapped) -> Shard:
    """:class:`~smofinder.index.shard.Shard` ``(path, checksum, mapped)``, any error reading it a :class:`ShardError`."""
    try:
        return Shard(path, checksum, mapped)
    except ShardError:
        raise
    except READ_ERRORS as e:
        raise ShardError(f"{path}: damaged shard, cannot read it ({type(e).__name__}: {one_line(e)})") from None


def check_shard(shard: Shard) -> Shard:
    """``shard``, or :class:`ShardError` naming the file unless the shard's arrays agree with
    each other: every ``/motions`` column one row per motion; ``lm_start`` /
    ``lm_count`` cover ``/landmarks`` exactly, motion after motion, and
    ``/landmarks/motion`` says so; the spans are positive, each motion's add
    up to its ``n_frames`` and its landmark frames are where the spans put
    them; the landmarks' points and the M-tree's tables are finite, the
    points of the spec's width; ``/frames`` (format 3) indexes its samples
    motion by motion (:func:`_frames_inconsistency`); ids and paths unique (the M-tree's arrays
    were checked as the shard was read:
    :meth:`~smofinder.index.mtree.MTree.from_arrays`)."""
    return _begin_check(shard, None)()


def _begin_check(shard: Shard, pool: Executor | None) -> Callable[[], Shard]:
    """:func:`check_shard` in two halves: the arrays' agreement now (:class:`ShardError` if
    they disagree), their finiteness (most of the shard's bytes) in ``pool`` meanwhile; the
    function returned waits for that and returns the shard (or raises if they are not finite)."""
    finite = pool.submit(_finite, shard) if pool is not None else None

    def damaged(problem: str) -> ShardError:
        return ShardError(f"{shard.path}: damaged shard: {problem}")

    def wrong(e: Exception) -> str:
        return f"arrays of the wrong shape or type ({type(e).__name__}: {one_line(e)})"

    try:
        problem = _inconsistency(shard)
    except READ_ERRORS as e:
        problem = wrong(e)
    if problem:
        raise damaged(problem)

    def finish() -> Shard:
        try:
            problem = finite.result() if finite is not None else _finite(shard)
        except READ_ERRORS as e:
            problem = wrong(e)
        if problem:
            raise damaged(problem)
        return shard
    return finish


def _finite(shard: Shard) -> str | None:
    """Whether the shard's weights, points and M-tree tables are finite (most of its bytes)."""
    if not (np.isfinite(shard.spec.weights).all() and np.isfinite(shard.tree.entry_points).all()):
        return "its landmark features or weights are not all finite"
    if not tables_finite(shard.tree.tables()):
        return "its M-tree projection tables are not finite"
    return None


def _inconsistency(shard: Shard) -> str | None:
    m, n = shard.motions, shard.n_motions
    lengths = m.lengths
    if any(length != n for length in lengths.values()):
        return f"its /motions columns have {min(lengths.values())}..{max(lengths.values())} rows"
    n_lm = len(shard.frame)
    points = shard.tree.entry_points  # the landmarks' points, as the tree holds them
    if not len(shard.motion) == len(shard.span) == n_lm == shard.tree.size:
        return (f"its /landmarks datasets have different lengths (features {shard.tree.size}, motion "
                f"{len(shard.motion)}, frame {n_lm}, span {len(shard.span)})")
    width = len(shard.spec.feature_columns)
    if points.ndim != 2 or points.shape[1] != width or len(shard.spec.weights) != width:
        return (f"its features have {points.shape[1:]} columns, its spec {width} columns and "
                f"{len(shard.spec.weights)} weights")
    start, count = m["lm_start"].astype(np.int64, copy=False), m["lm_count"].astype(np.int64, copy=False)
    if (count < 0).any() or not np.array_equal(start, np.cumsum(count) - count) or int(count.sum()) != n_lm:
        return (f"lm_start/lm_count do not cover its {n_lm} landmarks exactly, in order "
                f"(lm_count adds up to {int(count.sum())})")
    if not np.array_equal(shard.motion, np.repeat(np.arange(n), count)):
        return "/landmarks/motion does not match lm_start/lm_count"
    span, frame = shard.span.astype(np.int64, copy=False), shard.frame.astype(np.int64, copy=False)
    if (span < 1).any():
        return "a landmark span is not positive"
    before = np.concatenate(([0], np.cumsum(span)))  # frames of the shard's landmarks before each (and all)
    frames = before[start + count] - before[start]  # each motion's
    bad = np.flatnonzero(frames != m["n_frames"])
    if bad.size:
        i = int(bad[0])
        return f"the spans of motion {m['path'][i]} add up to {frames[i]} frames, its n_frames is {m['n_frames'][i]}"
    expected = np.repeat(before[start], count)  # the frames before each landmark's motion, then its own frame:
    if n_lm and not np.array_equal(frame, np.subtract(before[:-1], expected, out=expected)):
        return "the landmark frames are not where their spans put them"
    if not (np.isfinite(m["fps"]) & (m["fps"] > 0)).all():
        return "a frame rate is not a positive number"
    problem = _frames_inconsistency(shard, width)
    if problem:
        return problem
    ids = np.sort(m["id"])  # (not np.unique: its first call imports numpy.ma, 65 ms of a cold query)
    if (np.diff(ids) == 0).any() or (ids < 0).any():
        return "its motion ids are not distinct whole numbers"
    if len(set(m["path"])) != n:
        return "it holds a motion path twice"
    return None


def _frames_inconsistency(shard: Shard, width: int) -> str | None:
    """What is wrong with the shard's ``/frames`` index (``None``: nothing, or no ``/frames``):
    a row per motion, a column per feature, every motion's samples back to back,
    ⌈n_frames / stride⌉ of them, finite offsets and scales."""
    fi, n = shard.frames_index, shard.n_motions
    if fi is None:
        return None
    start, count, stride = (np.asarray(x).astype(np.int64, copy=False) for x in (fi.start, fi.count, fi.stride))
    if (not len(start) == len(count) == len(stride) == n or fi.offset.shape != (n, width) or fi.scale.shape != (n, width)
            or len(fi.values_shape) != 2 or fi.values_shape[1] != width):
        return f"its /frames datasets do not hold a row per motion ({n}) and a column per feature ({width})"
    if (stride < 1).any() or (count < 0).any() or not np.array_equal(start, np.cumsum(count) - count) \
            or int(count.sum()) != fi.values_shape[0]:
        return (f"its /frames start/count/stride do not cover its {fi.values_shape[0]} samples exactly, in order, "
                f"with strides of at least 1")
    if not np.array_equal(count, -(-shard.motions["n_frames"].astype(np.int64, copy=False) // stride)):
        return "its /frames counts are not ⌈n_frames / stride⌉ samples a motion"
    if not (np.isfinite(fi.offset).all() and np.isfinite(fi.scale).all()):
        return "its /frames offsets or scales are not finite"
    return None


@dataclass
class Checked:
    """One manifest entry as :func:`check_entries` found it: ``shard`` (``None``
    if it is damaged or listed again), ``damage`` (why it cannot be used: its
    motions must be indexed anew from their files) and ``redundant`` (why a
    sound shard, or an entry listed again, must not be read as it is)."""

    entry: ShardEntry
    shard: Shard | None = None
    damage: str | None = None
    redundant: str | None = None

    @property
    def problem(self) -> str | None:
        return self.damage or self.redundant


def check_entries(directory: Path, manifest: Manifest) -> Iterator[Checked]:
    """Every live entry of ``manifest``, in order, checked (:func:`_begin_entry`)
    and against the entries before it (the index-wide checks, :class:`_Held`: a file listed
    again, motion paths and ids held by an earlier shard, feature columns
    and weights of the first sound shard).  Two threads map the files and check
    their checksums a few shards ahead of the one being read, and check its
    points while the next one is read (both release the GIL)."""
    directory = Path(directory)
    seen: dict[str, int] = {}
    held = _Held(manifest)
    with ThreadPoolExecutor(max_workers=2) as pool:
        before = None  # the entry read last, waiting for the check of its points: (entry, finish or damage)
        for entry, mapped in _mapped(directory, manifest, pool):
            seen[entry.file] = seen.get(entry.file, 0) + 1
            if seen[entry.file] > 1:
                now = (entry, f"{directory / entry.file}: listed {seen[entry.file]} times in the manifest "
                              f"(this entry is ignored)")
            else:
                try:
                    now = (entry, _begin_entry(directory, entry, manifest, mapped.result(), pool))
                except ShardError as e:
                    now = (entry, e)
            if before is not None:
                yield held.check(*before)
            before = now
        if before is not None:
            yield held.check(*before)


class _Held:
    """What the sound shards read so far hold, for :func:`check_entries`' index-wide checks
    (sets of their paths and ids; which shard holds one is looked up only for a message)."""

    def __init__(self, manifest: Manifest):
        self.manifest = manifest
        self.paths: set[str] = set()
        self.ids: set[int] = set()
        self.shards: list[Shard] = []
        self.spec: FeatureSpec | None = None

    def check(self, entry: ShardEntry, loaded) -> Checked:
        """The :class:`Checked` of ``entry``, given what reading it gave: the function that
        finishes its check (:func:`_begin_entry`), the :class:`ShardError` that reading it
        raised, or why the entry is redundant."""
        if isinstance(loaded, str):
            return Checked(entry, redundant=loaded)
        try:
            if isinstance(loaded, ShardError):
                raise loaded
            shard = loaded()
            self._check_ids(shard)
            if self.spec is None:
                self.spec = shard.spec
            elif not shard.spec.compatible(self.spec):
                raise ShardError(f"{shard.path}: damaged shard: its feature columns or weights are not those of "
                                 f"{Path(self.shards[0].path).name} (a shard of another index?)")
        except ShardError as e:
            return Checked(entry, damage=str(e))
        table = shard.motions
        paths = list(table["path"])
        copies = self.paths.intersection(paths)
        self.paths.update(paths)
        self.ids.update(table["id"].tolist())
        self.shards.append(shard)
        redundant = None
        if copies:
            first = next(p for p in paths if p in copies)
            held = self._first_holding("path", first)
            redundant = (f"{shard.path}: holds {len(copies)} motion(s) that an earlier shard holds too "
                         f"({first} is in {Path(held.path).name})")
        return Checked(entry, shard, redundant=redundant)

    def _check_ids(self, shard: Shard) -> None:
        table = shard.motions
        over = table["id"][table["id"] >= self.manifest.next_motion_id]
        if over.size:
            raise ShardError(f"{shard.path}: damaged shard: motion id {int(over[0])} is not below the index's "
                             f"next_motion_id {self.manifest.next_motion_id} (a shard of another index?)")
        ids = table["id"].tolist()
        if self.ids.isdisjoint(ids):
            return
        for p, i in zip(table["path"], ids):  # an id held before must be the same motion's
            if i in self.ids:
                held = self._first_holding("id", i)
                other = held.motions["path"][held.motions["id"].tolist().index(i)]
                if other != p:
                    raise ShardError(f"{shard.path}: damaged shard: motion id {int(i)} of {p} is the id of {other} "
                                     f"in {Path(held.path).name} (a shard of another index?)")

    def _first_holding(self, field: str, value) -> Shard:
        """The first shard read so far whose motions' ``field`` holds ``value``."""
        return next(sh for sh in self.shards if value in set(sh.motions[field].tolist()))


def _mapped(directory: Path, manifest: Manifest, pool: Executor,
            ahead: int = 4) -> Iterator[tuple[ShardEntry, Future | None]]:
    """Every live entry with the future of its file's :func:`~smofinder.index.shard.map_shard`
    (``None`` for a file listed again), run in ``pool`` at most ``ahead`` entries ahead."""
    entries, submitted, queue = iter(manifest.shards), set(), deque()

    def submit() -> None:
        entry = next(entries, None)
        if entry is not None:
            again = entry.file in submitted
            submitted.add(entry.file)
            queue.append((entry, None if again else pool.submit(map_shard, directory / entry.file, entry.checksum)))

    for _ in range(ahead):
        submit()
    while queue:
        item = queue.popleft()
        submit()
        yield item


def open_shards(directory: Path, attempts: int = 5) -> tuple[Manifest, list[Shard], list[str]]:
    """The manifest, its readable shards, and one message per shard that could
    not be read (missing, damaged or redundant: see :func:`check_entries`), all
    of one generation: if a shard is missing because a writer published a
    newer manifest meanwhile, the newer one is read instead."""
    for _ in range(attempts):
        manifest = read_manifest(directory)
        room_for_maps(len(manifest.shards))
        shards, damaged = [], []
        for checked in check_entries(directory, manifest):
            if checked.problem:
                damaged.append(checked.problem)
            else:
                shards.append(checked.shard)
        if not damaged or [s.file for s in read_manifest(directory).shards] == [s.file for s in manifest.shards]:
            break
    return manifest, shards, damaged


def room_for_maps(n_shards: int, spare: int = 256) -> None:
    """Raise this process's limit of open files (its soft limit, up to the hard one) to
    ``n_shards + spare`` if it is lower: an opened shard's memory map holds a file descriptor."""
    import resource

    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    want = n_shards + spare
    if soft != resource.RLIM_INFINITY and soft < want:
        resource.setrlimit(resource.RLIMIT_NOFILE, (want if hard == resource.RLIM_INFINITY else min(want, hard), hard))
