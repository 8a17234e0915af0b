"""The index is what its manifest says, and only that: damage of every kind is
named, readers give one-line errors or warnings (never a traceback, never a
result twice), one ``reindex`` restores an index equal to a fresh
``smofinder index`` of the same folder, and nothing outside the index folder
is ever read or touched.

Small indexes of synthetic files (:mod:`tests.unit.synth`): one is built per
module, and every test damages a copy of it."""
from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner, Result

import smofinder
from smofinder.cli import main, query_main
from smofinder.core.errors import DamagedManifest, ManifestError, QueryError
from smofinder.index.manifest import FORMAT_VERSION as MANIFEST_VERSION, file_checksum
from smofinder.index.shard import shard_layout
from tests.snapshots import contents
from tests.unit import synth

SHARD_LANDMARKS = 50  # a few hundred landmarks: several shards
OLD = "2000-01-01T00:00:00+00:00"  # a retirement time whose grace period is long over


@dataclass
class Built:
    lib: Path  # the motion files (never changed by a test)
    fresh: Path  # a fresh 'smofinder index' of lib
    want: dict  # contents(fresh)
    foreign: Path  # an index of another library


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Built:
    base = tmp_path_factory.mktemp("corruption")
    lib = base / "lib"
    synth.write_library(lib, per_type=2, seed=7, subject="01", frames=(200, 300))  # eight motions
    fresh = base / "fresh"
    report = smofinder.build_index(lib, fresh, jobs=1, shard_landmarks=SHARD_LANDMARKS)
    assert not report.failures and report.motions == 8 and report.shards >= 3
    other = base / "other"
    synth.write_library(other, per_type=1, seed=8, subject="05", kinds=("walk", "run"))
    foreign = base / "foreign"
    assert smofinder.build_index(other, foreign, jobs=1).motions == 2
    return Built(lib, fresh, contents(fresh), foreign)


@dataclass
class Work:
    """A copy of the built index in ``root/shards``, and files beside it that
    nothing may touch: ``root/victim.txt`` and ``root/outside/outside.h5`` (a
    valid shard of another index)."""

    built: Built
    root: Path
    shards: Path
    victim: Path
    outside: Path

    def manifest(self) -> dict:
        return json.loads((self.shards / "manifest.json").read_text())

    def write_manifest(self, manifest: dict) -> None:
        (self.shards / "manifest.json").write_text(json.dumps(manifest, indent=2))

    def entry(self, i: int) -> dict:
        return self.manifest()["shards"][i]

    def clip(self) -> Path:
        return sorted(self.built.lib.rglob("*.amc"))[0]

    def around(self) -> dict[str, tuple]:
        """Every file outside the index folder (beside it, and the library): size, mtime and SHA-256."""
        out = {}
        for top in (self.root, self.built.lib):
            for p in sorted(top.rglob("*")):
                if self.shards in p.parents or p == self.shards or not p.is_file():
                    continue
                st = p.stat()
                out[str(p)] = (st.st_size, st.st_mtime_ns, hashlib.sha256(p.read_bytes()).hexdigest())
        return out


@pytest.fixture
def work(built, tmp_path) -> Work:
    root = tmp_path / "work"
    shards = root / "shards"
    shutil.copytree(built.fresh, shards)
    victim = root / "victim.txt"
    victim.write_text("not SMoFinder's\n")
    outside = root / "outside" / "outside.h5"
    outside.parent.mkdir()
    foreign_entry = json.loads((built.foreign / "manifest.json").read_text())["shards"][0]
    shutil.copy(built.foreign / foreign_entry["file"], outside)
    return Work(built, root, shards, victim, outside)


def cli(*args) -> Result:
    return CliRunner().invoke(main, [str(a) for a in args])


def query(work: Work) -> Result:
    return CliRunner().invoke(query_main, ["--shards", str(work.shards), str(work.clip()), "--frames", "20:120",
                                           "--json"])


def clean_exit(result: Result) -> None:
    """The command ended as the command line means to: no exception escaped, no traceback."""
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    assert "Traceback" not in result.output


def one_line_error(result: Result, *words: str) -> str:
    """The command failed with one ``Error: …`` line holding ``words``; returns it."""
    clean_exit(result)
    assert result.exit_code != 0, result.output
    errors = [line for line in result.output.splitlines() if line.startswith("Error: ")]
    assert len(errors) == 1, result.output
    for word in words:
        assert word in errors[0], result.output
    return errors[0]


def reindex(work: Work, **options):
    return smofinder.reindex(work.built.lib, work.shards, jobs=1, shard_landmarks=SHARD_LANDMARKS, **options)


def assert_restored(work: Work) -> None:
    """The index is a fresh index's equal, sound, and has nothing left to do."""
    assert contents(work.shards) == work.built.want
    report = smofinder.verify_index(work.shards)
    assert report.ok, report.problems
    files = [e["file"] for e in work.manifest()["shards"]]
    assert len(files) == len(set(files))
    again = reindex(work)
    assert not again.changed and not again.damaged, again.damaged


def fix_checksum(work: Work, file: str) -> None:
    """Make the manifest's entry of ``file`` match the file as it is now."""
    manifest = work.manifest()
    for e in manifest["shards"]:
        if e["file"] == file:
            e["checksum"], e["bytes"] = file_checksum(work.shards / file), (work.shards / file).stat().st_size
    work.write_manifest(manifest)


def edit_shard(work: Work, i: int, edit) -> str:
    """Change live shard ``i`` with h5py (``edit(file)``), its layout attribute with it, and fix its
    checksum: damage that neither checksum nor layout shows, as a faulty writer would leave it."""
    file = work.entry(i)["file"]
    with h5py.File(work.shards / file, "r+") as f:
        edit(f)
        f.attrs["layout"] = shard_layout(f)
    fix_checksum(work, file)
    return file


def replace(group, name: str, data) -> None:
    del group[name]
    group[name] = data


# ------------------------------------------------------------------------------------------ 6: garbled manifest

GARBLED = {
    "not JSON": lambda text: text[: len(text) // 2],
    "not an object": lambda text: "[]",
    "a number": lambda text: "3",
    "wrong format": lambda text: text.replace('"smofinder-manifest"', '"something-else"'),
    "no format version": lambda text: text.replace(f'"format_version": {MANIFEST_VERSION}', '"format_versio": 1'),
    "version 0": lambda text: text.replace(f'"format_version": {MANIFEST_VERSION}', '"format_version": 0'),
    "shards not a list": lambda text: json.dumps({**json.loads(text), "shards": {"a": 1}}),
    "entry not an object": lambda text: json.dumps({**json.loads(text), "shards": ["shard-0.h5"]}),
    "count of the wrong type": lambda text: text.replace('"motions": ', '"motions": "many", "x": ', 1),
    "retired since not a time": lambda text: json.dumps(
        {**json.loads(text), "retired": [{"file": "shard-000000000000.h5", "since": "yesterday"}]}),
    "delta negative": lambda text: json.dumps({**json.loads(text), "delta": -0.1}),
}


@pytest.mark.parametrize("kind", GARBLED)
def test_a_garbled_manifest_is_a_one_line_error_for_readers(work, kind):
    path = work.shards / "manifest.json"
    path.write_text(GARBLED[kind](path.read_text()))
    for result in (cli("stats", "--shards", work.shards), cli("verify", "--shards", work.shards), query(work)):
        one_line_error(result, str(path), "damaged manifest")
    with pytest.raises(DamagedManifest):
        smofinder.open_index(work.shards)
    ingest = cli("ingest", work.clip(), "--shards", work.shards)
    one_line_error(ingest, "damaged manifest", "smofinder reindex")


@pytest.mark.parametrize("kind", GARBLED)
def test_reindex_rebuilds_a_garbled_manifest_from_the_shards(work, kind):
    before = work.manifest()
    path = work.shards / "manifest.json"
    path.write_text(GARBLED[kind](path.read_text()))
    around = work.around()
    report = reindex(work)
    assert not report.failures and report.changed
    assert report.damaged[0].startswith(f"{path}: damaged manifest") and "rebuilt it from" in report.damaged[0]
    # nothing had to be processed again: every shard was taken back as it was
    assert report.added == report.replaced == report.removed == report.written == 0
    after = work.manifest()
    assert sorted(e["file"] for e in after["shards"]) == sorted(e["file"] for e in before["shards"])
    assert after["next_motion_id"] >= before["next_motion_id"]
    legible = kind not in ("not an object", "a number")
    if legible:  # the generation is taken up from the damaged manifest where it can still be read
        assert after["generation"] == before["generation"] + 1
    assert after["generation"] >= 1
    assert work.around() == around
    assert_restored(work)


def test_recovery_takes_the_newest_shards_and_leaves_retired_files_retired(built, tmp_path):
    """A folder that still holds the shard files an earlier run retired (older
    copies of motions): the manifest rebuilt from it is the live one's equal."""
    lib = tmp_path / "lib"
    shutil.copytree(built.lib, lib)
    shards = tmp_path / "shards"
    smofinder.build_index(lib, shards, jobs=1, shard_landmarks=SHARD_LANDMARKS)
    changed = sorted(lib.rglob("*.amc"))[3]
    synth.write_amc(changed, "run", 250, seed=99)
    (sorted(lib.rglob("*.amc"))[5]).unlink()
    assert smofinder.reindex(lib, shards, jobs=1, shard_landmarks=SHARD_LANDMARKS).retired >= 1
    live = json.loads((shards / "manifest.json").read_text())
    assert live["retired"], "the test needs retired shard files in the folder"
    want = contents(shards)
    (shards / "manifest.json").write_text("{garbage")
    report = smofinder.reindex(lib, shards, jobs=1, shard_landmarks=SHARD_LANDMARKS)
    # nothing processed or written again (a retired file that holds only motions no newer shard holds,
    # those of a deleted file, is taken back, and then its motions removed as the plan finds their files gone)
    assert not report.failures and report.written == 0 and report.added == report.replaced == 0
    now = json.loads((shards / "manifest.json").read_text())
    assert sorted(e["file"] for e in now["shards"]) == sorted(e["file"] for e in live["shards"])
    assert {r["file"] for r in now["retired"]} == {r["file"] for r in live["retired"]}
    assert now["next_motion_id"] >= live["next_motion_id"] - 1  # above every id still in a shard file
    assert contents(shards) == want
    fresh = tmp_path / "fresh"
    smofinder.build_index(lib, fresh, jobs=1)
    assert contents(fresh) == want


def test_a_manifest_that_is_a_folder_is_a_one_line_error(work):
    path = work.shards / "manifest.json"
    path.unlink()
    path.mkdir()
    (path / "keep.txt").write_text("someone's\n")
    for result in (cli("stats", "--shards", work.shards), cli("verify", "--shards", work.shards), query(work),
                   cli("reindex", work.built.lib, "--shards", work.shards),
                   cli("ingest", work.clip(), "--shards", work.shards),
                   cli("index", work.built.lib, "--shards", work.shards)):
        one_line_error(result, str(path), "is a folder")
    assert (path / "keep.txt").read_text() == "someone's\n"  # never deleted
    shutil.rmtree(path)  # the user moves it away: no manifest, no index; reindex builds one
    assert not reindex(work).failures
    assert_restored(work)


# ----------------------------------------------------------------------------------- 7: an entry listed twice

def test_a_shard_listed_twice_is_read_once_named_by_verify_and_repaired(work):
    manifest = work.manifest()
    twice = manifest["shards"][1]
    manifest["shards"].append(dict(twice))
    work.write_manifest(manifest)

    with smofinder.open_index(work.shards) as index:
        assert index.stats()["motions"] == 8
        assert index.stats()["bytes"] == sum((work.shards / e["file"]).stat().st_size for e in manifest["shards"][:-1])
        assert len(index.damaged) == 1 and "listed 2 times" in index.damaged[0]
        matches = index.query(work.clip(), 20, 120, k=20)
    places = [(m.path, m.start, m.end) for m in matches]
    assert len(places) == len(set(places)) and places
    stats = cli("stats", "--shards", work.shards, "--json")
    clean_exit(stats)
    assert json.loads(stats.stdout)["motions"] == 8 and "listed 2 times" in stats.stderr
    result = cli("verify", "--shards", work.shards)
    clean_exit(result)
    assert result.exit_code == 1 and f"DAMAGED  {work.shards / twice['file']}: listed 2 times" in result.output

    report = reindex(work)
    assert report.changed and any("listed 2 times" in d for d in report.damaged)
    assert report.added == report.removed == 0
    assert_restored(work)


def test_a_motion_held_by_two_shards_is_kept_once(work):
    """A copy of a shard under another name, listed too (a file of another
    index of the same library): its motions are there twice."""
    manifest = work.manifest()
    copy = dict(manifest["shards"][0], file="shard-0123456789ab.h5")
    shutil.copy(work.shards / manifest["shards"][0]["file"], work.shards / copy["file"])
    manifest["shards"].insert(2, copy)
    work.write_manifest(manifest)

    with smofinder.open_index(work.shards) as index:
        assert index.stats()["motions"] == 8 and len(index.damaged) == 1
        places = [(m.path, m.start, m.end) for m in index.query(work.clip(), 20, 120, k=20)]
    assert len(places) == len(set(places))
    result = cli("verify", "--shards", work.shards)
    assert result.exit_code == 1 and "an earlier shard holds too" in result.output
    report = reindex(work)
    assert report.added == report.removed == 0 and report.changed
    assert_restored(work)


def test_a_damaged_shard_holds_none_of_its_motions_for_a_later_copy(work):
    """The points of a shard are checked while the next shard is read: a shard found
    damaged by that check must not keep its motions from a later, sound copy of it."""
    manifest = work.manifest()
    copy = dict(manifest["shards"][0], file="shard-0123456789ab.h5")
    shutil.copy(work.shards / manifest["shards"][0]["file"], work.shards / copy["file"])
    manifest["shards"].insert(1, copy)
    work.write_manifest(manifest)
    damaged = edit_shard(work, 0, _features)  # NaN in a point: found by the check of the points

    with smofinder.open_index(work.shards) as index:
        assert [Path(p.split(":")[0]).name for p in index.damaged] == [damaged]
        assert index.stats()["motions"] == 8 and copy["file"] in {Path(s.path).name for s in index.shards}
    problems = smofinder.verify_index(work.shards).problems
    assert "not all finite" in problems[damaged] and not problems[copy["file"]]


# ----------------------------------------------------------------------- 8: file names outside the index folder

def _name_cases(work: Work) -> dict[str, tuple[str, str]]:
    """kind -> (file name the manifest gets, "live" or "retired")."""
    link = work.shards / "shard-aaaaaaaaaaaa.h5"
    link.symlink_to(work.outside)
    return {
        "retired ../victim.txt": ("../victim.txt", "retired"),
        "retired absolute": (str(work.victim), "retired"),
        "retired link out": (link.name, "retired"),
        "retired manifest": ("manifest.json", "retired"),
        "live ../outside.h5": ("../outside/outside.h5", "live"),
        "live absolute": (str(work.outside), "live"),
        "live link out": (link.name, "live"),
        "live in a subfolder": ("sub/shard-bbbbbbbbbbbb.h5", "live"),
    }


NAME_KINDS = ["retired ../victim.txt", "retired absolute", "retired link out", "retired manifest",
              "live ../outside.h5", "live absolute", "live link out", "live in a subfolder"]


def _name_entry(work: Work, kind: str) -> str:
    name, where = _name_cases(work)[kind]
    manifest = work.manifest()
    if where == "retired":
        manifest["retired"].append({"file": name, "since": OLD})
    else:
        manifest["shards"].append({"file": name, "checksum": file_checksum(work.outside),
                                   "bytes": work.outside.stat().st_size, "motions": 2,
                                   "landmarks": int(json.loads((work.built.foreign / "manifest.json").read_text())
                                                    ["shards"][0]["landmarks"])})
    work.write_manifest(manifest)
    return name


@pytest.mark.parametrize("kind", NAME_KINDS)
def test_readers_refuse_a_manifest_naming_a_file_outside_the_folder(work, kind):
    name = _name_entry(work, kind)
    around = work.around()
    for result in (cli("stats", "--shards", work.shards), cli("verify", "--shards", work.shards), query(work)):
        one_line_error(result, repr(name), "never followed")
    with pytest.raises(ManifestError, match="never followed"):
        smofinder.open_index(work.shards)
    with pytest.raises(ManifestError, match="never followed"):
        smofinder.verify_index(work.shards)
    one_line_error(cli("ingest", work.clip(), "--shards", work.shards), "never followed", "smofinder reindex")
    assert work.around() == around


@pytest.mark.parametrize("kind", NAME_KINDS)
def test_reindex_drops_the_entries_naming_files_outside_the_folder_and_never_follows_them(work, kind):
    name = _name_entry(work, kind)
    around = work.around()
    result = cli("reindex", work.built.lib, "--shards", work.shards, "--shard-landmarks", SHARD_LANDMARKS,
                 "--grace", 0)
    clean_exit(result)
    assert result.exit_code == 0 and "never followed" in result.stderr, result.output
    assert work.around() == around  # victim.txt and outside.h5 are still there, untouched
    assert work.outside.is_file() and work.victim.read_text() == "not SMoFinder's\n"
    manifest = work.manifest()
    assert name not in {e["file"] for e in manifest["shards"]} | {r["file"] for r in manifest["retired"]}
    assert not (work.shards / "shard-aaaaaaaaaaaa.h5").is_symlink()  # the link (not its target) was a leftover
    assert_restored(work)
    assert work.around() == around


def test_a_writer_lock_that_links_out_of_the_folder_is_refused(work):
    lock = work.shards / "writer.lock"
    lock.unlink(missing_ok=True)
    lock.symlink_to(work.victim)
    around = work.around()
    one_line_error(cli("reindex", work.built.lib, "--shards", work.shards), "writer.lock", "symbolic link")
    assert work.around() == around and work.victim.read_text() == "not SMoFinder's\n"


# ----------------------------------------------------- 9: damage a matching checksum does not show; one check

def _mtree(f):
    child = f["mtree"]["entry_child"][...]
    child[child >= 0] = 0
    replace(f["mtree"], "entry_child", child)


def _lm_count(f):
    count = f["motions"]["lm_count"][...]
    count[0] += 1
    count[1] -= 1
    replace(f["motions"], "lm_count", count)


def _lm_start(f):
    replace(f["motions"], "lm_start", f["motions"]["lm_start"][...][::-1].copy())


def _motion(f):
    motion = f["landmarks"]["motion"][...]
    motion[-1] = 0
    replace(f["landmarks"], "motion", motion)


def _span(f):
    span = f["landmarks"]["span"][...]
    span[0] += 5
    replace(f["landmarks"], "span", span)


def _span_zero(f):
    span = f["landmarks"]["span"][...]
    span[1] += span[0]
    span[0] = 0
    replace(f["landmarks"], "span", span)


def _n_frames(f):
    replace(f["motions"], "n_frames", f["motions"]["n_frames"][...] + 1)


def _frames(f):
    frame = f["landmarks"]["frame"][...]
    frame[1] += 1
    replace(f["landmarks"], "frame", frame)


def _features(f):
    points, objects = f["mtree"]["points"][...], f["mtree"]["entry_object"][...]
    once = np.flatnonzero(np.bincount(objects)[objects] == 1)  # entries of a landmark no routing entry holds
    points[once[3], 2] = np.nan
    replace(f["mtree"], "points", points)


def _leaf_object_twice(f):
    """Two leaf entries of one landmark, so another is in no leaf (its entry would be
    memory the reader never wrote, read by the compiled search)."""
    objects, child = f["mtree"]["entry_object"][...], f["mtree"]["entry_child"][...]
    leaf = np.flatnonzero(child < 0)
    objects[leaf[7]] = objects[leaf[3]]
    replace(f["mtree"], "entry_object", objects)


def _frames_start(f):
    """Samples of a motion placed past the end of /frames/values (read there by the compiled second stage)."""
    start = f["frames"]["start"][...]
    start[1] += 10 ** 9
    replace(f["frames"], "start", start)


def _frames_stride(f):
    replace(f["frames"], "stride", np.zeros(len(f["frames"]["stride"]), dtype=np.int64))


def _frames_count(f):
    """Samples back to back, but one moved from a motion to the next: not ⌈n_frames / stride⌉ each."""
    count = f["frames"]["count"][...]
    count[0], count[1] = count[0] + 1, count[1] - 1
    replace(f["frames"], "count", count)
    replace(f["frames"], "start", np.concatenate(([0], np.cumsum(count)[:-1])))


def _frames_scale(f):
    scale = f["frames"]["scale"][...]
    scale[2, 3] = np.nan
    replace(f["frames"], "scale", scale)


def _tables_not_finite(f):
    table = f["mtree"]["entry_proj"][...]
    table[5] = np.inf
    replace(f["mtree"], "entry_proj", table)


def _short_column(f):
    replace(f["motions"], "fps", f["motions"]["fps"][...][:-1])


def _id_column(f):
    replace(f["motions"], "id", np.zeros(len(f["motions"]["id"]), dtype=np.int64))


INCONSISTENT = {  # kind -> (edit, what verify says)
    "M-tree": (_mtree, "entry_child"),
    "lm_count": (_lm_count, "lm_start/lm_count"),
    "lm_start": (_lm_start, "lm_start/lm_count"),
    "landmarks/motion": (_motion, "/landmarks/motion"),
    "span": (_span, "spans of motion"),
    "zero span": (_span_zero, "span is not positive"),
    "n_frames": (_n_frames, "n_frames"),
    "frame": (_frames, "landmark frames"),
    "features": (_features, "not all finite"),
    "leaf objects": (_leaf_object_twice, "leaves do not hold every point once"),
    "frames start": (_frames_start, "/frames start/count/stride"),
    "frames stride": (_frames_stride, "/frames start/count/stride"),
    "frames count": (_frames_count, "/frames counts"),
    "frames scale": (_frames_scale, "/frames offsets or scales"),
    "projection tables": (_tables_not_finite, "projection tables are not finite"),
    "short column": (_short_column, "/motions columns"),
    "ids": (_id_column, "motion ids"),
}


@pytest.mark.parametrize("kind", INCONSISTENT)
def test_an_inconsistent_shard_with_a_matching_checksum_is_damaged_and_rebuilt(work, kind):
    edit, says = INCONSISTENT[kind]
    motions = work.entry(0)["motions"]
    file = edit_shard(work, 0, edit)
    report = smofinder.verify_index(work.shards)
    assert not report.ok and [f for f, p in report.problems.items() if p] == [file]
    assert says in report.problems[file] and str(work.shards / file) in report.problems[file]
    with smofinder.open_index(work.shards) as index:
        assert len(index.damaged) == 1 and says in index.damaged[0]
        assert index.stats()["motions"] == 8 - motions
    result = reindex(work)
    assert len(result.damaged) == 1 and says in result.damaged[0] and not result.failures
    assert result.added == motions and result.removed == result.replaced == 0  # indexed anew from the files
    assert_restored(work)


@pytest.mark.slow  # make test (not test-fast): seconds of work
def test_verify_and_reindex_share_one_check(work):
    """Whatever verify finds damaged, reindex rebuilds (the M-tree case of the issue)."""
    file = edit_shard(work, 0, _mtree)
    assert smofinder.verify_index(work.shards).problems[file]
    result = cli("reindex", work.built.lib, "--shards", work.shards, "--shard-landmarks", SHARD_LANDMARKS)
    clean_exit(result)
    assert result.exit_code == 0 and "no change" not in result.stdout and "1 damaged shard(s) rebuilt" in result.stdout
    assert f"damaged: {work.shards / file}" in result.stderr
    assert_restored(work)


# --------------------------------------------------------------------------------- 10: no shard can be read

def test_a_query_with_every_shard_gone_fails(work):
    for e in work.manifest()["shards"]:
        (work.shards / e["file"]).unlink()
    result = query(work)
    one_line_error(result, "no shard of the index could be read", "shard file missing")
    assert "[]" not in result.stdout
    with smofinder.open_index(work.shards) as index:
        with pytest.raises(QueryError, match="no shard of the index could be read"):
            index.query(work.clip(), 20, 120)
        with pytest.raises(QueryError, match="no shard of the index could be read"):
            index.query_features(np.zeros((50, 28)))


def test_a_query_with_every_shard_damaged_names_the_damage(work):
    n = len(work.manifest()["shards"])
    for i in range(n):
        edit_shard(work, i, _span)
    one_line_error(query(work), "no shard of the index could be read", "spans of motion", f"(and {n - 1} more)")


def test_an_empty_index_answers_nothing(work, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    shards = tmp_path / "empty-shards"
    assert smofinder.build_index(empty, shards, jobs=1).shards == 0
    with smofinder.open_index(shards) as index:
        assert index.query(work.clip(), 20, 120) == [] and not index.damaged
    result = CliRunner().invoke(query_main, ["--shards", str(shards), str(work.clip()), "--frames", "20:120", "--json"])
    clean_exit(result)
    assert result.exit_code == 0 and json.loads(result.stdout) == []


# ------------------------------------------------------------------------------ every kind of damage, one test

def _flip(path: Path, at: int) -> None:
    data = bytearray(path.read_bytes())
    data[at] ^= 0xFF
    path.write_bytes(bytes(data))


def _truncate(work: Work) -> list[str]:
    p = work.shards / work.entry(1)["file"]
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    return [f"{p}: damaged shard: its checksum"]


def _delete(work: Work) -> list[str]:
    p = work.shards / work.entry(0)["file"]
    p.unlink()
    return [f"{p}: shard file missing"]


def _delete_all(work: Work) -> list[str]:
    out = []
    for e in work.manifest()["shards"]:
        (work.shards / e["file"]).unlink()
        out.append(f"{work.shards / e['file']}: shard file missing")
    return out


def _flip_shard(work: Work) -> list[str]:
    p = work.shards / work.entry(2)["file"]
    _flip(p, p.stat().st_size // 2)
    return [f"{p}: damaged shard: its checksum"]


def _flip_manifest_structure(work: Work) -> list[str]:
    _flip(work.shards / "manifest.json", 0)  # the opening brace
    return ["damaged manifest"]


def _flip_manifest_checksum(work: Work) -> list[str]:
    path = work.shards / "manifest.json"
    text = path.read_bytes()
    sha = work.entry(1)["checksum"].encode()
    at = text.index(sha) + 12  # a hex digit of the checksum, past "xxh3_128:"
    data = bytearray(text)
    data[at] ^= 0x01  # another character, still ASCII: valid JSON, another checksum
    path.write_bytes(bytes(data))
    return [f"{work.shards / work.entry(1)['file']}: damaged shard: its checksum"]


def _flip_manifest_count(work: Work) -> list[str]:
    manifest = work.manifest()
    manifest["shards"][0]["landmarks"] += 1
    work.write_manifest(manifest)
    return [f"{work.shards / manifest['shards'][0]['file']}: damaged shard: it holds"]


def _garble(text: str):
    def damage(work: Work) -> list[str]:
        path = work.shards / "manifest.json"
        path.write_text(GARBLED[text](path.read_text()))
        return ["damaged manifest"]
    return damage


def _folder(work: Work) -> list[str]:
    (work.shards / "manifest.json").unlink()
    (work.shards / "manifest.json").mkdir()
    return ["is a folder"]


def _duplicate(work: Work) -> list[str]:
    manifest = work.manifest()
    manifest["shards"].append(dict(manifest["shards"][0]))
    work.write_manifest(manifest)
    return [f"{work.shards / manifest['shards'][0]['file']}: listed 2 times"]


def _foreign(work: Work) -> list[str]:
    entry = json.loads((work.built.foreign / "manifest.json").read_text())["shards"][0]
    shutil.copy(work.built.foreign / entry["file"], work.shards / entry["file"])
    manifest = work.manifest()
    manifest["shards"].append(entry)
    work.write_manifest(manifest)
    return [f"{work.shards / entry['file']}: damaged shard: motion id"]


def _names(kind: str):
    def damage(work: Work) -> list[str]:
        _name_entry(work, kind)
        return ["never followed"]
    return damage


def _inconsistent(kind: str):
    def damage(work: Work) -> list[str]:
        edit, says = INCONSISTENT[kind]
        file = edit_shard(work, 0, edit)
        return [f"{work.shards / file}: damaged shard", says]
    return damage


DAMAGE = {
    "truncated shard": _truncate,
    "deleted shard": _delete,
    "every shard deleted": _delete_all,
    "byte flip in a shard": _flip_shard,
    "byte flip in manifest.json (its structure)": _flip_manifest_structure,
    "byte flip in manifest.json (a checksum)": _flip_manifest_checksum,
    "wrong count in manifest.json": _flip_manifest_count,
    "manifest not JSON": _garble("not JSON"),
    "manifest []": _garble("not an object"),
    "manifest of another format": _garble("wrong format"),
    "manifest of format version 0": _garble("version 0"),
    "manifest is a folder": _folder,
    "duplicated entry": _duplicate,
    "foreign entry": _foreign,
    **{f"entry {k}": _names(k) for k in ("retired ../victim.txt", "live ../outside.h5", "live link out")},
    "damaged M-tree, matching checksum": _inconsistent("M-tree"),
    "broken lm_count, matching checksum": _inconsistent("lm_count"),
}
MANIFEST_LEVEL = ("damaged manifest", "is a folder", "never followed")  # the index is not read at all


@pytest.mark.parametrize("kind", DAMAGE)
def test_every_kind_of_damage_is_named_and_one_reindex_restores_the_index(work, kind):
    says = DAMAGE[kind](work)
    around = work.around()
    refused = any(s in MANIFEST_LEVEL for s in says)
    # readers: a one-line error, or answers with a one-line warning per damaged shard
    for result in (cli("stats", "--shards", work.shards), query(work)):
        if result.exit_code == 0:
            clean_exit(result)
            assert not refused and result.stderr.startswith("warning: ") and says[0] in result.stderr
        else:
            one_line_error(result)
    if kind == "every shard deleted":  # nothing to answer from: an error, not an empty answer
        one_line_error(query(work), "no shard of the index could be read")
    # verify names every damage
    result = cli("verify", "--shards", work.shards)
    clean_exit(result)
    assert result.exit_code != 0
    for s in says:
        assert s in result.output, result.output
    if not refused:
        assert f"DAMAGED  {says[0]}" in result.output and "ShardError" not in result.output, result.output
    # one reindex restores the index (a folder in the manifest's place is the user's to move away)
    if kind == "manifest is a folder":
        one_line_error(cli("reindex", work.built.lib, "--shards", work.shards), "is a folder")
        (work.shards / "manifest.json").rmdir()
    result = cli("reindex", work.built.lib, "--shards", work.shards, "--shard-landmarks", SHARD_LANDMARKS)
    clean_exit(result)
    assert result.exit_code == 0 and "no change" not in result.stdout, result.output
    assert kind == "manifest is a folder" or "damaged: " in result.stderr
    assert_restored(work)
    # and nothing outside the index folder was touched
    assert work.around() == around
    assert work.outside.is_file() and work.victim.is_file()
