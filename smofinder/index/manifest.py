"""The manifest: the small JSON file that says which shards make the index.

``manifest.json`` beside the shards, format version 2::

    {
      "format": "smofinder-manifest", "format_version": 2,
      "generation": 3,               # +1 at every published change
      "feature": "angles28", "delta": 0.1,
      "next_motion_id": 186,         # motion ids are never reused
      "created": "2026-12-14T05:00:00+00:00",
      "shards": [{"file": "shard-1a2b3c4d5e6f.h5", "checksum": "xxh3_128:…",
                  "bytes": 123456, "motions": 186, "landmarks": 13628}],
      "retired": [{"file": "shard-0f1e2d3c4b5a.h5", "since": "2026-12-14T04:00:00+00:00"}]
    }

A shard's ``checksum`` is ``ALGORITHM:HEX`` of the file's bytes:
``xxh3_128`` (XXH3, 128 bits, the hex digest of the ``xxhash`` package),
which writers use, or ``sha256``.  Version 1 (still read; written until
2026-12-17) gave it as ``"sha256": HEX``.  Readers check every byte of a
shard at open; XXH3 reads at about 8 GB/s on the development machine,
SHA-256 at 1.2 GB/s (``file_checksum``).

It is replaced atomically (written to a temporary file, flushed, fsynced and
renamed over the old one), so a reader sees the old index or the new one.
``retired`` (absent in manifests of writers before it existed) lists the
shard files that have left the index and are kept, for readers that may still
be opening them, until a grace period after ``since`` has passed.

Reading checks every field's type (:func:`parse_manifest`: anything else is
a :class:`DamagedManifest`, which ``reindex`` rebuilds from the shard files)
and that every file named, live or retired, is a plain file name inside the
folder (:func:`name_problem`): readers refuse a manifest naming any other
(:func:`read_manifest`), writers drop such entries (:func:`load_manifest`);
neither ever follows one.
"""
from __future__ import annotations

import datetime as _dt
import hashlib
import json
import math
import mmap
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

from smofinder.core.constants import FEATURE_KINDS
from smofinder.core.errors import DamagedManifest, ManifestError, WriteError, one_line, writing
from smofinder.core.faults import crash_point

FORMAT = "smofinder-manifest"
FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
CHECKSUM = "xxh3_128"  # the algorithm writers use
ALGORITHMS = ("xxh3_128", "sha256")
FILENAME = "manifest.json"
RESERVED = (FILENAME, "writer.lock")  # the index's own files, which no entry may name


@dataclass
class ShardEntry:
    file: str
    checksum: str  # "ALGORITHM:HEX" of the file's bytes (see the module's docstring)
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
    """The SHA-256 (hex) of a file's bytes (motion files are known by it)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def file_checksum(path: str | Path, algorithm: str = CHECKSUM) -> str:
    """``ALGORITHM:HEX`` of a file's bytes (``OSError`` if it cannot be read)."""
    with open(path, "rb") as f:
        if not os.fstat(f.fileno()).st_size:
            return checksum_of(b"", algorithm)
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as view:  # hashed in place, no copy
            return checksum_of(view, algorithm)


def checksum_of(data, algorithm: str = CHECKSUM) -> str:
    """``ALGORITHM:HEX`` of the bytes of a buffer (``bytes``, a memory map …)."""
    if algorithm == "sha256":
        return f"sha256:{hashlib.sha256(data).hexdigest()}"
    import xxhash  # imported here: only readers and writers of shards need it

    return f"{algorithm}:{xxhash.xxh3_128(data).hexdigest()}"


def checksum_algorithm(checksum: str) -> str:
    """The algorithm of an ``ALGORITHM:HEX`` checksum (``""`` if it names none this version knows)."""
    algorithm = checksum.partition(":")[0]
    return algorithm if algorithm in ALGORITHMS and ":" in checksum else ""


def read_manifest(directory: str | Path) -> Manifest:
    """The manifest of the index in ``directory``, as readers take it:
    :class:`ManifestError` if there is none, :class:`DamagedManifest` if it
    cannot be read as a manifest, and :class:`ManifestError` if it names a file
    that is not a plain file name inside the folder (such an entry is never
    followed; ``reindex`` drops it)."""
    manifest, problems = load_manifest(directory)
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise ManifestError(f"{problems[0]}{more}; the index is not read ('smofinder reindex' drops such entries)")
    return manifest


def load_manifest(directory: str | Path) -> tuple[Manifest, list[str]]:
    """The manifest with every entry (live or retired) whose file name is not a
    plain file name inside ``directory`` left out, and one message per entry
    left out (the writers' reading: they repair it)."""
    directory = Path(directory)
    path = directory / FILENAME
    if not path.exists() and not path.is_symlink():
        raise ManifestError(f"no SMoFinder index at {directory} (no {FILENAME}; build one with 'smofinder index')")
    if path.is_dir():
        raise ManifestError(f"{path}: is a folder, not a manifest file (it is left alone: move it away, "
                            f"and the next 'smofinder reindex' builds the index anew)")
    if outside(directory, FILENAME):
        raise DamagedManifest(f"{path}: damaged manifest (a link to a file outside the index folder; not read)")
    try:
        text = path.read_bytes()
    except OSError as e:
        raise ManifestError(f"{path}: cannot read the manifest ({e.strerror or e})") from None
    try:
        raw = json.loads(text)
    except (ValueError, RecursionError) as e:
        raise DamagedManifest(f"{path}: damaged manifest (not JSON: {one_line(e)})") from None
    manifest = parse_manifest(raw, path)
    problems = []
    for kind in ("shards", "retired"):
        kept = []
        for entry in getattr(manifest, kind):
            problem = name_problem(directory, entry.file)
            if problem:
                problems.append(f"{path}: {'live' if kind == 'shards' else 'retired'} entry {_show(entry.file, 240)} "
                                f"is {problem}")
            else:
                kept.append(entry)
        setattr(manifest, kind, kept)
    return manifest, problems


def parse_manifest(raw, path: str | Path) -> Manifest:
    """The :class:`Manifest` of a parsed ``manifest.json``; :class:`DamagedManifest`
    (naming the first wrong field) unless it is a manifest of this format
    with fields of the right types (an unknown key is ignored)."""
    def damaged(problem: str):
        return DamagedManifest(f"{path}: damaged manifest ({problem})")

    if not isinstance(raw, dict):
        raise damaged(f"a JSON {type(raw).__name__}, not an object")
    if raw.get("format") != FORMAT:
        raise damaged(f"format is {_show(raw.get('format'))}, not {FORMAT!r}: not a SMoFinder manifest")
    version = raw.get("format_version")
    readable = " and ".join(map(str, READABLE_VERSIONS))
    if _whole(version) and version > FORMAT_VERSION:
        raise ManifestError(f"{path}: manifest format version {version}, this SMoFinder reads {readable} "
                            f"(written by a newer SMoFinder: upgrade to read this index)")
    if version not in READABLE_VERSIONS or not _whole(version):
        raise damaged(f"format_version is {_show(version)}, this SMoFinder reads {readable}")

    def field(obj: dict, key: str, check, want: str, where: str = "", default=None):
        value = obj.get(key, default)
        if not check(value):
            raise damaged(f"{where}{key} is {_show(value)}, not {want}")
        return value

    feature = field(raw, "feature", lambda v: isinstance(v, str) and v in FEATURE_KINDS,
                    f"one of {', '.join(FEATURE_KINDS)}")
    delta = field(raw, "delta", lambda v: _number(v) and math.isfinite(v) and v > 0, "a positive number")
    generation = field(raw, "generation", _counts, "a whole number ≥ 0")
    next_id = field(raw, "next_motion_id", _counts, "a whole number ≥ 0")
    created = field(raw, "created", lambda v: isinstance(v, str), "a string", default="")
    shards = field(raw, "shards", lambda v: isinstance(v, list), "a list")
    retired = field(raw, "retired", lambda v: isinstance(v, list), "a list", default=[])
    live = []
    for i, s in enumerate(shards):
        where = f"shards[{i}]."
        if not isinstance(s, dict):
            raise damaged(f"shards[{i}] is {_show(s)}, not an object")
        if version == 1:
            checksum = "sha256:" + field(s, "sha256", lambda v: isinstance(v, str), "a SHA-256", where)
        else:
            checksum = field(s, "checksum", lambda v: isinstance(v, str) and bool(checksum_algorithm(v)),
                             f"ALGORITHM:HEX with ALGORITHM one of {', '.join(ALGORITHMS)}", where)
        live.append(ShardEntry(
            file=field(s, "file", lambda v: isinstance(v, str), "a file name", where), checksum=checksum,
            **{k: field(s, k, _counts, "a whole number ≥ 0", where) for k in ("bytes", "motions", "landmarks")}))
    gone = []
    for i, r in enumerate(retired):
        where = f"retired[{i}]."
        if not isinstance(r, dict):
            raise damaged(f"retired[{i}] is {_show(r)}, not an object")
        gone.append(RetiredShard(file=field(r, "file", lambda v: isinstance(v, str), "a file name", where),
                                 since=field(r, "since", _utc_time, "an ISO 8601 time with its UTC offset", where)))
    return Manifest(feature=feature, delta=float(delta), generation=generation, next_motion_id=next_id,
                    shards=live, created=created, retired=gone)


def name_problem(directory: str | Path, name: str) -> str | None:
    """Why the manifest may not name ``name`` (``None`` if it may): every file
    it names is a plain file name in ``directory`` (no ``/``, not ``..``, not
    absolute, not hidden, not the manifest or the writer lock) that does not
    lead out of it (a symbolic link is resolved and must stay inside)."""
    if not name or name in (".", "..") or "/" in name or "\\" in name or "\0" in name or os.path.isabs(name):
        return "not a plain file name in the index folder: never followed"
    if name.startswith(".") or name in RESERVED:
        return "not the name of a shard file: never followed"
    if outside(directory, name):
        return "a link to a file outside the index folder: never followed"
    return None


def outside(directory: str | Path, name: str) -> bool:
    """Whether ``directory / name`` leads out of ``directory`` (through a symbolic link)."""
    try:
        base = Path(directory).resolve()
        target = (Path(directory) / name).resolve()
    except (OSError, RuntimeError):  # a loop of links
        return True
    return base not in target.parents


def _whole(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _counts(v) -> bool:
    return _whole(v) and v >= 0


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _utc_time(v) -> bool:
    if not isinstance(v, str):
        return False
    try:
        return _dt.datetime.fromisoformat(v).utcoffset() is not None
    except ValueError:
        return False


def _show(value, limit: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 1] + "…"



def write_manifest(directory: str | Path, manifest: Manifest) -> None:
    """Publish ``manifest`` atomically: temp file, fsync, rename, fsync the folder."""
    directory = Path(directory)
    manifest.created = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    body = {"format": FORMAT, "format_version": FORMAT_VERSION, **asdict(manifest)}
    tmp = directory / f".{FILENAME}.tmp-{os.getpid()}"
    try:
        with writing(directory / FILENAME), open(tmp, "w") as f:
            json.dump(body, f, indent=2)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
    except WriteError:
        tmp.unlink(missing_ok=True)
        raise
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
