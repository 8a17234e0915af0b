"""Steps 3 of a run (:mod:`smofinder.pipeline.lifecycle`): what the index
holds now, which files there are, and which of them must be processed."""
from __future__ import annotations

import os

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from smofinder.core.errors import DamagedManifest, FormatError, ManifestError, SettingsMismatch
from smofinder.core.constants import DEFAULT_FEATURE
from smofinder.feature.kinds import default_delta
from smofinder.formats.bvh import BVHOptions
from smofinder.formats.library import MULTI_TAKE, SkeletonFinder, file_of, find_motion_files, motion_format, take_path
from smofinder.index.manifest import FILENAME, Manifest, file_sha256, load_manifest
from smofinder.index.reader import check_entries
from smofinder.index.shard import FORMAT_VERSION as SHARD_FORMAT_VERSION
from smofinder.index.shard import FeatureSpec
from smofinder.motions.load import motion_fps, take_list
from smofinder.pipeline.options import BuildReport, Options
from smofinder.pipeline.recover import recover_manifest


@dataclass
class File:
    """A motion file found on disk, paired with its skeleton (or the reason it cannot be)."""

    path: str
    skeleton: str | None = None
    error: str | None = None
    key: tuple = ()  # (AMC sha256, skeleton, skeleton sha256, fps), as the index stores them


@dataclass
class State:
    """The live shards as a run sees them, checked as ``verify`` checks them
    (:func:`~smofinder.index.reader.check_entries`): the motion table of every
    sound one (by file name), where each indexed path is (the first place
    first), the index's feature spec, a message per damaged shard (its
    motions are indexed anew from their files) and per redundant one (listed
    twice, or holding motions an earlier shard holds: rewritten without the
    copies)."""

    tables: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    where: dict[str, list[tuple[str, int]]] = field(default_factory=dict)
    spec: FeatureSpec | None = None
    damaged: dict[str, str] = field(default_factory=dict)
    outdated: set[str] = field(default_factory=set)  # readable shards of an older format
    redundant: dict[str, str] = field(default_factory=dict)


def read_old(shards_dir: Path, mode: str, opt: Options | None = None,
             report: BuildReport | None = None) -> Manifest | None:
    """The current manifest (``None``: no index yet), as the writer of ``mode`` takes it.

    A full build replaces a damaged manifest.  ``reindex`` rebuilds one from
    the shard files of the folder (:func:`~smofinder.pipeline.recover.recover_manifest`)
    and drops the entries that name files outside the folder, never following
    them; each repair is listed in ``report.damaged``.  ``ingest`` refuses
    both (it does not know the whole library: run ``reindex``)."""
    opt, report = opt or Options(), report or BuildReport()
    path = shards_dir / FILENAME
    try:
        manifest, problems = load_manifest(shards_dir)
    except DamagedManifest as e:
        if mode == "index":
            return None
        if mode == "reindex":
            return recover_manifest(shards_dir, str(e), opt, report)
        raise DamagedManifest(f"{e}; 'smofinder reindex DATA_DIR --shards {shards_dir}' rebuilds it "
                              f"from the shards") from None
    except ManifestError:
        if not (path.exists() or path.is_symlink()) or (mode == "index" and not path.is_dir()):
            return None
        raise
    if problems:
        if mode == "ingest":
            raise ManifestError(f"{problems[0]}; 'smofinder reindex DATA_DIR --shards {shards_dir}' drops "
                                f"such entries")
        report.damaged += problems
        report.repaired += len(problems)
    return manifest


def run_settings(mode: str, old: Manifest | None, opt: Options, shards_dir: Path) -> tuple[str, float]:
    """The feature and δ of the run: the existing index's, except for a full build."""
    if old is None or mode == "index":
        feature = opt.feature or DEFAULT_FEATURE
        delta = default_delta(feature) if opt.delta is None else float(opt.delta)
        if delta <= 0:
            raise ValueError(f"delta must be positive, got {delta}")
        return feature, delta
    for name, asked, have in (("feature", opt.feature, old.feature), ("delta", opt.delta, old.delta)):
        if asked is not None and asked != have:
            raise SettingsMismatch(f"the index in {shards_dir} has {name} {have}, not {asked}; {mode} keeps it "
                             f"(build a new index with 'smofinder index' to change it)")
    return old.feature, old.delta


def read_state(shards_dir: Path, old: Manifest) -> State:
    """The live shards of ``old``, checked (:class:`State`)."""
    state = State()
    for checked in check_entries(shards_dir, old):
        file = checked.entry.file
        if checked.damage:
            state.damaged[file] = checked.damage
            continue
        if checked.redundant and file not in state.damaged:
            before = state.redundant.get(file)
            state.redundant[file] = f"{before}; {checked.redundant}" if before else checked.redundant
        if checked.shard is None:  # listed again
            continue
        table = checked.shard.motions
        state.spec = state.spec or checked.shard.spec
        state.tables[file] = table
        if checked.shard.format_version < SHARD_FORMAT_VERSION:
            state.outdated.add(file)
        for row, path in enumerate(table["path"]):
            state.where.setdefault(path, []).append((file, row))
    return state


def find_files(roots: list, asf_dir: str | Path | None, report: BuildReport) -> list[File]:
    """Every motion below ``roots`` (each take of a glTF or FBX file that has several:
    :func:`~smofinder.motions.load.takes`), paired with its skeleton, once each, sorted by path."""
    files: dict[str, File] = {}
    seen: set[str] = set()  # the files found, whether one motion or several takes
    for root in roots:
        finder = SkeletonFinder(root if Path(root).is_dir() else None, asf_dir)
        for motion in find_motion_files(root):
            path = str(motion.resolve())
            if path in seen:
                continue
            seen.add(path)
            if not _utf8(path):
                files[path] = File(path, error=f"{_escaped(path)}: the file name is not UTF-8 (the index stores "
                                               "names as UTF-8): rename it to index it")
                continue
            try:
                for take in _takes(path, report):
                    skeleton = take if take != path else _utf8(str(finder(motion).resolve()))
                    if skeleton is None:
                        files[path] = File(path, error=f"{path}: the name of its skeleton file is not UTF-8 (the "
                                                       "index stores names as UTF-8): rename it to index the motion")
                        break
                    files[take] = File(take, skeleton)
            except FormatError as e:
                files[path] = File(path, error=str(e))
    report.checked = len(files)
    return [files[p] for p in sorted(files)]


def _takes(path: str, report: BuildReport) -> list[str]:
    """The motion paths of a file: itself, or one per take that moves where it has several;
    each take that does not move goes to ``report.notes``."""
    if motion_format(path) not in MULTI_TAKE:
        return [path]
    listed = take_list(path)
    moving = [name for name, moves in listed if moves]
    report.notes += [f"{path}: take {name!r} does not move: not indexed" for name, moves in listed if not moves]
    if not moving:
        raise FormatError(path, None, "no take of the file moves (nothing to index)")
    return [path] if len(moving) == 1 else [take_path(path, name) for name in moving]


def _utf8(name: str) -> str | None:
    """``name`` if it can be written as UTF-8 (a name of bytes that are not UTF-8 decodes to surrogates), else None."""
    try:
        name.encode("utf-8")
    except UnicodeEncodeError:
        return None
    return name


def _escaped(name: str) -> str:
    """A file name with each byte that is not UTF-8 shown as ``\\xNN``."""
    return os.fsencode(name).decode("utf-8", "backslashreplace")


def plan(mode: str, files: list[File], state: State, fps: float,
          report: BuildReport, bvh: BVHOptions) -> tuple[list[File], set[str]]:
    """The files to process (new or changed), and the indexed paths that stay
    as they are: unchanged files, and for ``ingest`` every path it was not given.
    Every other indexed path leaves the index (its new version, if it has a
    good one, comes back with the processed files)."""
    skeleton_sha: dict[str, str] = {}
    todo, keep = [], set()
    for f in files:
        if f.error:
            report.failures.append(f.error)
            continue
        try:
            if f.skeleton not in skeleton_sha:
                skeleton_sha[f.skeleton] = file_sha256(file_of(f.skeleton))
            f.key = (file_sha256(file_of(f.path)) if mode != "index" else "", f.skeleton, skeleton_sha[f.skeleton],
                     motion_fps(f.path, fps, bvh))
        except OSError as e:
            report.failures.append(f"{e.filename}: cannot read it ({e.strerror or e})")
            continue
        # reindex reads a motion of an older shard format again: its frame samples (format 3) come from the file
        upgrade = mode == "reindex" and any(file in state.outdated for file, _ in state.where.get(f.path, ()))
        if f.path in state.where and not upgrade and all(indexed_key(state, *at) == f.key for at in state.where[f.path]):
            keep.add(f.path)
        else:
            todo.append(f)
    if mode == "ingest":
        keep |= set(state.where) - {f.path for f in files}
    report.unchanged = len(keep & {f.path for f in files})
    return todo, keep


def indexed_key(state: State, file: str, row: int) -> tuple:
    t = state.tables[file]
    return (t["sha256"][row], t["skeleton"][row], t["skeleton_sha256"][row], float(t["fps"][row]))
