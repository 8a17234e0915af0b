"""Packing motions into shards: build, ingest, reindex and verify on a small
synthetic library (no shared data sets).

Every expected number is computed from the files themselves with the public
readers, ``smofinder.features`` and ``smofinder.segment`` (the index's δ and
weights), and every shard is read back with plain h5py, as the README's
*Storage* section documents it.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import pytest

import smofinder
from smofinder.core.constants import DEFAULT_FEATURE
from smofinder.index.shard import FORMAT_VERSION, landmark_points
from tests.unit import synth

SHARD_LANDMARKS = 80  # the library has a few hundred landmarks: several shards
BVH_FRAMES = 260  # rows of the BVH motion after its T-pose row


@dataclass
class Expected:
    """What a motion file holds, computed from the file."""

    n_frames: int
    first_frame: int
    fmt: str
    frames: np.ndarray
    spans: np.ndarray
    features: np.ndarray  # float32, at the landmark frames


def expected(path: Path, skeleton: Path | None, delta: float, weights: np.ndarray) -> Expected:
    if path.suffix == ".bvh":
        sk, motion = smofinder.read_bvh(path)
        fmt = "bvh"
    else:
        sk = smofinder.read_asf(skeleton)
        motion = smofinder.read_amc(path, sk)
        fmt = "amc"
    feats = smofinder.features(sk, motion, DEFAULT_FEATURE)
    frames, spans = smofinder.segment(feats, weights, delta)
    frames, spans = np.asarray(frames, dtype=np.int64), np.asarray(spans, dtype=np.int64)
    return Expected(motion.n_frames, motion.first_frame, fmt, frames, spans, feats[frames].astype(np.float32))


def manifest(shards: Path) -> dict:
    return json.loads((shards / "manifest.json").read_text())


def read_shards(shards: Path) -> dict[str, dict]:
    """Every live shard's motions read with h5py, by path: its id, file, table
    row and landmarks; each shard's layout checked on the way."""
    out = {}
    for entry in manifest(shards)["shards"]:
        with h5py.File(shards / entry["file"], "r") as f:
            m, lm = f["motions"], f["landmarks"]
            paths = m["path"].asstr()[...]
            n_frames, lm_start, lm_count = m["n_frames"][...], m["lm_start"][...], m["lm_count"][...]
            motion, frame, span = lm["motion"][...], lm["frame"][...], lm["span"][...]
            t = f["mtree"]  # the points, in the tree's entry order: its leaf entries say whose
            leaf = t["entry_child"][...] < 0
            points = np.empty((len(frame), len(f.attrs["weights"])), np.float32)
            points[t["entry_object"][...][leaf]] = t["points"][...][leaf]
            assert t["points"].dtype == np.float32 and leaf.sum() == len(frame)
            assert len(motion) == len(frame) == len(span) == entry["landmarks"] == int(lm_count.sum())
            assert len(paths) == entry["motions"]
            # a motion's landmarks are one slice, in motion order
            assert lm_start.tolist() == np.concatenate(([0], np.cumsum(lm_count)[:-1])).tolist()
            assert motion.tolist() == np.repeat(np.arange(len(paths)), lm_count).tolist()
            for i, path in enumerate(paths):
                sl = slice(int(lm_start[i]), int(lm_start[i] + lm_count[i]))
                assert path not in out, f"{path} is in two shards"
                out[path] = {
                    "file": entry["file"], "id": int(m["id"][i]), "name": m["name"].asstr()[i],
                    "format": m["format"].asstr()[i], "n_frames": int(n_frames[i]),
                    "first_frame": int(m["first_frame"][i]), "frame": frame[sl], "span": span[sl],
                    "points": points[sl],
                }
    return out


def check_against_files(shards: Path, files: dict[str, tuple[Path, Path | None]]) -> dict[str, dict]:
    """The index holds exactly ``files`` (resolved path -> (file, skeleton)),
    each with the landmarks its file gives; returns what :func:`read_shards` read."""
    held = read_shards(shards)
    assert sorted(held) == sorted(files)
    with smofinder.open_index(shards) as index:
        delta, weights = index.delta, index.spec.weights
        stats = index.stats()
    want = {p: expected(f, sk, delta, weights) for p, (f, sk) in files.items()}
    for path, row in held.items():
        e = want[path]
        assert (row["n_frames"], row["first_frame"], row["format"]) == (e.n_frames, e.first_frame, e.fmt), path
        frame, span = row["frame"], row["span"]
        assert frame[0] == 0 and np.all(np.diff(frame) > 0) and frame[-1] <= row["n_frames"] - 1, path
        assert np.all(span >= 1) and int(span.sum()) == row["n_frames"], path
        assert span.tolist() == np.diff(np.append(frame, row["n_frames"])).tolist(), path
        assert frame.tolist() == e.frames.tolist() and span.tolist() == e.spans.tolist(), path
        np.testing.assert_array_equal(row["points"], landmark_points(e.features, weights), err_msg=path)
    assert stats["motions"] == len(files)
    assert stats["frames"] == sum(e.n_frames for e in want.values())
    assert stats["landmarks"] == sum(len(e.frames) for e in want.values())
    assert stats["shards"] == len(manifest(shards)["shards"]) == len({r["file"] for r in held.values()})
    assert stats["formats"] == {f: sum(e.fmt == f for e in want.values()) for f in ("amc", "bvh")}
    assert stats["bytes"] == sum((shards / e["file"]).stat().st_size for e in manifest(shards)["shards"])
    return held


def first_fit(sizes: list[int], limit: int) -> int:
    """Groups of first-fit packing of ``sizes`` (in order) into bins of ``limit``."""
    room: list[int] = []
    for n in sizes:
        g = next((j for j, r in enumerate(room) if n <= r), None)
        if g is None:
            room.append(limit)
            g = len(room) - 1
        room[g] -= n
    return len(room)


@pytest.fixture
def lib(tmp_path) -> tuple[Path, dict[str, tuple[Path, Path | None]]]:
    """Eight AMC motions of two subjects and one BVH motion (with a T-pose row 1)."""
    root = tmp_path / "lib"
    motions = synth.write_library(root, per_type=1, seed=3, subject="01", frames=(200, 320))
    motions += synth.write_library(root, per_type=1, seed=4, subject="02", frames=(200, 320))
    files = {str(m.path.resolve()): (m.path, m.skeleton) for m in motions}
    bvh = synth.write_bvh(root / "bvh" / "03_01.bvh", "walk", BVH_FRAMES, seed=5, tpose=True)
    files[str(bvh.resolve())] = (bvh, None)
    return root, files


@pytest.fixture
def built(lib, tmp_path):
    root, files = lib
    shards = tmp_path / "shards"
    report = smofinder.build_index(root, shards, jobs=1, shard_landmarks=SHARD_LANDMARKS)
    assert not report.failures, report.failures
    return root, files, shards, report


def test_build_counts_what_the_files_hold(built):
    root, files, shards, report = built
    held = check_against_files(shards, files)
    assert (report.motions, report.landmarks, report.shards, report.added) == (
        len(files), sum(len(r["frame"]) for r in held.values()), len(manifest(shards)["shards"]), len(files))
    assert report.frames == sum(r["n_frames"] for r in held.values())
    # motions sorted by path, packed first fit into shards of at most SHARD_LANDMARKS landmarks
    sizes = [len(held[p]["frame"]) for p in sorted(held)]
    assert report.shards == first_fit(sizes, SHARD_LANDMARKS) >= 2
    for entry in manifest(shards)["shards"]:
        mine = [r for r in held.values() if r["file"] == entry["file"]]
        assert entry["landmarks"] <= SHARD_LANDMARKS or len(mine) == 1
    # the BVH file's T-pose row 1 was dropped: its frames are rows 2..
    bvh = next(r for r in held.values() if r["format"] == "bvh")
    assert bvh["first_frame"] == 2 and bvh["n_frames"] == BVH_FRAMES
    # ids are distinct; the files on disk are the manifest's
    assert len({r["id"] for r in held.values()}) == len(files)
    assert sorted(p.name for p in shards.glob("shard-*.h5")) == sorted(e["file"] for e in manifest(shards)["shards"])


def test_shard_attributes_describe_the_features(built):
    root, files, shards, _ = built
    for entry in manifest(shards)["shards"]:
        with h5py.File(shards / entry["file"], "r") as f:
            assert f.attrs["format"] == "smofinder-shard" and int(f.attrs["format_version"]) == FORMAT_VERSION
            assert f.attrs["smofinder_version"] == smofinder.__version__
            assert f.attrs["feature"] == DEFAULT_FEATURE and float(f.attrs["delta"]) == manifest(shards)["delta"]
            weights = np.asarray(f.attrs["weights"])
            assert weights.shape == (49,) and np.all(weights > 0) and weights.sum() == pytest.approx(1.0)
            bones = [str(b) for b in f.attrs["feature_bones"]]
            assert bones == [b for b in synth.BONE_NAMES if b not in ("lhipjoint", "rhipjoint")]
            sk = smofinder.read_asf(next(iter(files.values()))[1])
            # the angles' chain weights, 0.3 of the weight; the 18 velocity columns 0.25 and
            # the three posture columns 0.45, each of those evenly
            np.testing.assert_allclose(weights[:28], smofinder.chain_weights(sk) * 0.3)
            np.testing.assert_allclose(weights[28:46], 0.25 / 18)
            np.testing.assert_allclose(weights[46:], 0.45 / 3)


def test_a_bvh_clip_finds_itself(built):
    root, files, shards, _ = built
    bvh = next(f for f, _ in files.values() if f.suffix == ".bvh")
    with smofinder.open_index(shards) as index:
        matches = index.query(bvh, 40, 160, k=3)
    assert matches[0].path == str(bvh.resolve()) and matches[0].distance < 0.05
    assert min(matches[0].end, 160) - max(matches[0].start, 40) + 1 > 60


def test_ingest_adds_one_motion_and_keeps_the_others(built, tmp_path):
    root, files, shards, _ = built
    before = read_shards(shards)
    old_shards = [e["file"] for e in manifest(shards)["shards"]]
    generation = manifest(shards)["generation"]
    new = synth.write_library(tmp_path / "new", per_type=1, seed=9, subject="07", kinds=("run",))[0]

    report = smofinder.ingest([new.path], shards, jobs=1, shard_landmarks=SHARD_LANDMARKS)
    assert not report.failures, report.failures
    assert (report.added, report.replaced, report.removed) == (1, 0, 0)
    assert report.motions == len(files) + 1
    after = check_against_files(shards, {**files, str(new.path.resolve()): (new.path, new.skeleton)})
    # the old shards stay as they are; the new motion is in a new shard of its own
    now = [e["file"] for e in manifest(shards)["shards"]]
    assert now[:len(old_shards)] == old_shards and len(now) == len(old_shards) + 1
    assert after[str(new.path.resolve())]["file"] == now[-1]
    assert manifest(shards)["generation"] == generation + 1
    for path, row in before.items():
        kept = after[path]
        assert (kept["id"], kept["file"]) == (row["id"], row["file"])
        assert kept["points"].tobytes() == row["points"].tobytes()
        assert kept["frame"].tobytes() == row["frame"].tobytes() and kept["span"].tobytes() == row["span"].tobytes()
    assert after[str(new.path.resolve())]["id"] not in {r["id"] for r in before.values()}
    with smofinder.open_index(shards) as index:
        top = index.query(new.path, 60, 180, k=1)[0]
    assert top.path == str(new.path.resolve())
    # the same file again: nothing to do, nothing written
    text = (shards / "manifest.json").read_bytes()
    again = smofinder.ingest([new.path], shards, jobs=1)
    assert again.added == 0 and again.unchanged == 1 and not again.changed
    assert (shards / "manifest.json").read_bytes() == text


def test_reindex_drops_a_deleted_file(built):
    root, files, shards, _ = built
    before = read_shards(shards)
    gone = sorted(p for p in files if p.endswith(".amc"))[2]
    files[gone][0].unlink()
    rest = {p: v for p, v in files.items() if p != gone}

    report = smofinder.reindex(root, shards, jobs=1, shard_landmarks=SHARD_LANDMARKS)
    assert not report.failures, report.failures
    assert (report.added, report.replaced, report.removed) == (0, 0, 1)
    assert report.unchanged == len(rest)
    after = check_against_files(shards, rest)
    assert gone not in after
    for path in rest:  # the others keep their ids and landmarks, wherever they are packed now
        assert after[path]["id"] == before[path]["id"]
        assert after[path]["points"].tobytes() == before[path]["points"].tobytes()
        assert after[path]["frame"].tobytes() == before[path]["frame"].tobytes()
    with smofinder.open_index(shards) as index:
        assert gone not in {m["path"] for m in index.motions()}
        some = next(f for f, _ in rest.values() if f.suffix == ".amc")
        assert all(m.path != gone for m in index.query(some, 30, 150, k=20))
    # nothing left to do
    again = smofinder.reindex(root, shards, jobs=1, shard_landmarks=SHARD_LANDMARKS)
    assert not again.changed and again.unchanged == len(rest)


def test_verify_names_the_damaged_shard(built):
    root, files, shards, _ = built
    good = smofinder.verify_index(shards)
    entries = manifest(shards)["shards"]
    assert good.ok and good.leftovers == []
    assert good.problems == {e["file"]: None for e in entries}

    victim = shards / entries[1]["file"]
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0xFF
    victim.write_bytes(bytes(data))
    bad = smofinder.verify_index(shards)
    assert not bad.ok
    assert [f for f, p in bad.problems.items() if p] == [victim.name]
    assert str(victim) in bad.problems[victim.name] and "\n" not in bad.problems[victim.name]
    # a missing shard is named too
    missing = shards / entries[0]["file"]
    saved = missing.read_bytes()
    missing.unlink()
    problems = smofinder.verify_index(shards).problems
    assert {f for f, p in problems.items() if p} == {victim.name, missing.name}
    assert str(missing) in problems[missing.name] and "missing" in problems[missing.name]
    missing.write_bytes(saved)
    # the other shards still answer, the damaged one is named
    with smofinder.open_index(shards) as index:
        assert len(index.damaged) == 1 and str(victim) in index.damaged[0]
        assert index.stats()["motions"] == len(files) - entries[1]["motions"]
    # reindex rebuilds it from the files
    report = smofinder.reindex(root, shards, jobs=1, shard_landmarks=SHARD_LANDMARKS)
    assert len(report.damaged) == 1 and not report.failures
    assert smofinder.verify_index(shards).ok
    check_against_files(shards, files)


def test_frame_numbers_are_the_files_own(tmp_path):
    """An AMC file whose frames are numbered from 101: the shard stores
    first_frame 101 and 0-based landmark frames; queries take and give the
    file's numbers."""
    root = tmp_path / "lib"
    motions = synth.write_library(root, per_type=1, seed=6, kinds=("walk", "squat"))
    m = motions[0]
    lines = m.path.read_text().splitlines()
    m.path.write_text("\n".join(str(int(x) + 100) if x.strip().isdigit() else x for x in lines) + "\n")
    shards = tmp_path / "shards"
    assert not smofinder.build_index(root, shards, jobs=1).failures
    held = check_against_files(shards, {str(x.path.resolve()): (x.path, x.skeleton) for x in motions})
    row = held[str(m.path.resolve())]
    assert row["first_frame"] == 101 and row["n_frames"] == m.n_frames
    last = 100 + m.n_frames
    with smofinder.open_index(shards) as index:
        for kind in ("exact", "banded"):
            matches = index.query(m.path, 150, 250, k=3, dtw=kind)
            top = matches[0]
            assert top.path == str(m.path.resolve()) and top.distance < 0.05
            assert min(top.end, 250) - max(top.start, 150) + 1 > 50
            assert all(101 <= x.start <= x.end <= last for x in matches if x.path == top.path)
        with pytest.raises(ValueError, match="101"):
            index.query(m.path, 1, 50)
        with pytest.raises(ValueError):
            index.query(m.path, last - 10, last + 1)
