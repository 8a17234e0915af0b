"""The same take as ASF/AMC and as BVH: same bone directions and lower-body
positions, and one index answering alike from either format; other frame
rates matched in time; a mixed library from the command line."""
from __future__ import annotations

import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import smofinder
from smofinder.kinematics import mapping, pose
from smofinder.cli import main
from smofinder.kinematics.asf import forward
from smofinder.feature.kinds import bone_directions
from tests import rigs

LOWER_BODY = ("lhipjoint", "lfemur", "ltibia", "lfoot", "ltoes", "rhipjoint", "rfemur", "rtibia", "rfoot", "rtoes")
# the zero-length bones and the joint each starts at, which is where its parent bone ends
SUBSTITUTED = {"thorax": "Spine1", "lwrist": "LeftHand", "rwrist": "RightHand"}
CLIP = 360  # 3 s at 120 fps
MAPPING_FILE = Path(__file__).parents[1] / "data" / "iclone_cc_base.toml"


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


def _takes(bvh: Path, cmu: Path) -> list[tuple[Path, Path, Path]]:
    """``(bvh, amc, asf)`` of every take of bvh/cmu."""
    out = []
    for b in sorted((bvh / "cmu").rglob("*.bvh")):
        subject = b.parent.name
        out.append((b, cmu / subject / f"{b.stem}.amc", cmu / subject / f"{subject}.asf"))
    return out


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between unit vectors (radians), accurate near 0."""
    return 2 * np.arctan2(np.linalg.norm(a - b, axis=-1), np.linalg.norm(a + b, axis=-1))


def test_every_take_agrees_with_its_amc(bvh, cmu):
    """For every take of bvh/cmu, after the T-pose row: each bone the conversion
    keeps at non-zero length points as in the ASF/AMC (within 1e-3 rad); the
    lower-body joints are where the AMC puts them (to the 4-decimal text);
    the zero-length thorax and wrists get the documented substitute: their
    parent bone's rest direction, turned by their own joint's rotation."""
    takes = _takes(bvh, cmu)
    assert len(takes) == 38
    worst = {"direction": 0.0, "position": 0.0, "substitute vs AMC": {b: 0.0 for b in SUBSTITUTED}}
    for b, amc, asf in takes:
        sk = smofinder.read_asf(asf)
        motion = smofinder.read_amc(amc, sk)
        g, p = forward(sk, motion)
        u = bone_directions(sk, g)
        bsk, bm = smofinder.read_bvh(b)
        assert bm.first_frame == 2 and bm.n_frames == motion.n_frames, b.name
        _, bu, bp, sign = pose.canonical_pose(bsk, bm)
        assert bsk.mapping.name == "cgspeed-mb" and bsk.up == "+y" and sign == 1.0
        kinds = dict(zip(mapping.BONES, bsk.mapping.kind))
        assert {n for n, k in kinds.items() if k != "bone"} == set(SUBSTITUTED), b.name
        kept = [i for i, n in enumerate(mapping.BONES) if kinds[n] == "bone"]
        direction = _angle(u[:, kept], bu[:, kept]).max()
        lower = [0] + [1 + mapping.BONES.index(n) for n in LOWER_BODY]
        position = np.abs(p[:, lower] - bp[:, lower]).max()
        assert direction < 1e-3, (b.name, direction)
        assert position < 2e-4, (b.name, position)  # two units of the files' 4th decimal
        worst["direction"] = max(worst["direction"], direction)
        worst["position"] = max(worst["position"], position)
        # the substitute, from the BVH joints themselves
        gb, _ = smofinder.kinematics.bvh.forward(bsk, bm)
        names = bsk.joint_names
        for bone, joint in SUBSTITUTED.items():
            i = mapping.BONES.index(bone)
            rest = bsk.joints[names.index(joint)].offset  # the parent bone at rest
            expect = gb[:, names.index(joint)] @ (rest / np.linalg.norm(rest))
            np.testing.assert_allclose(bu[:, i], expect, atol=1e-12)
            worst["substitute vs AMC"][bone] = max(worst["substitute vs AMC"][bone], _angle(u[:, i], bu[:, i]).max())
    print(f"\ncross-format, 38 takes: largest direction difference {worst['direction']:.2e} rad, "
          f"largest lower-body position difference {worst['position']:.2e} (ASF units); substitutes against the "
          f"AMC's bones: " + ", ".join(f"{k} {v:.4f} rad" for k, v in worst["substitute vs AMC"].items()))


@pytest.fixture(scope="module")
def mixed_index(bvh, cmu, tmp_path_factory):
    """One index of the 38 takes of bvh/cmu, each as AMC and as BVH."""
    files = [str(f) for b, amc, _ in _takes(bvh, cmu) for f in (b, amc)]
    shards = tmp_path_factory.mktemp("mixed")
    report = smofinder.ingest(files, shards, jobs=2, shard_landmarks=2000)
    assert not report.failures, report.failures
    return smofinder.open_index(shards)


def test_mixed_index_records_both_formats(mixed_index, bvh):
    stats = mixed_index.stats()
    assert stats["motions"] == 76 and stats["formats"] == {"amc": 38, "bvh": 38} and stats["shards"] > 1
    rows = {(m["name"], m["format"]): m for m in mixed_index.motions()}
    b, a = rows[("02_01", "bvh")], rows[("02_01", "amc")]
    assert (b["first_frame"], b["n_frames"], b["fps"], b["mapping"], b["up"]) == (2, 343, 120.0, "cgspeed-mb", "+y")
    assert b["skeleton"] == b["path"] == str((bvh / "cmu/02/02_01.bvh").resolve())
    assert (a["first_frame"], a["n_frames"], a["fps"], a["mapping"]) == (1, 343, 120.0, "")
    assert a["skeleton"].endswith("02.asf")


def test_a_clip_finds_its_twin_in_the_other_format(mixed_index, bvh, cmu):
    """A 3 s clip of a BVH take finds its AMC twin first (the two best results
    are the clip's own file and its twin, in either order), at the same time
    (covering at least 80 % of the passage found in its own file, one row
    later in the BVH), and the reverse; queried from the BVH and from the AMC, each
    of the same clip's three best results is of a trial that the other query
    finds too, at most 0.01 farther (the twins' frames differ by about that
    much, so near ties may swap places; a motion may hold several results)."""
    takes = [(b, amc) for b, amc, _ in _takes(bvh, cmu) if mixed_index.indexed(amc)["n_frames"] >= CLIP + 80]
    assert len(takes) >= 20
    first = 41  # AMC frame 41 is BVH row 42
    for b, amc in takes:
        from_bvh = mixed_index.query(b, first + 1, first + CLIP, k=10)
        from_amc = mixed_index.query(amc, first, first + CLIP - 1, k=10)
        for matches, clip, twin, rows in ((from_bvh, b, amc, -1), (from_amc, amc, b, +1)):
            assert {m.path for m in matches[:2]} == {str(clip.resolve()), str(twin.resolve())}, (clip.name, matches[:2])
            own, other = sorted(matches[:2], key=lambda m: m.path != str(clip.resolve()))
            # the twin's passage covers most of the clip's own (a held pose at either end may join it)
            shared = min(other.end, own.end + rows) - max(other.start, own.start + rows) + 1
            assert shared >= 0.8 * own.n_frames, (own, other)
        for one, other in ((from_bvh, from_amc), (from_amc, from_bvh)):
            nearest: dict[str, float] = {}
            for m in other:
                nearest.setdefault(m.motion, m.distance)
            for m in one[:3]:
                assert nearest.get(m.motion, np.inf) <= m.distance + 0.01, (b.name, from_bvh, from_amc)


@pytest.fixture(scope="module")
def amc_posh_index(cmu, tmp_path_factory):
    """A posH93 index of 16 CMU trials as AMC (120 fps)."""
    lib = tmp_path_factory.mktemp("amc-lib")
    for trial in ("02_01", "02_02", "02_03", "02_04", "02_05", "05_01", "05_03", "05_16", "09_01", "09_02",
                  "16_01", "16_02", "16_15", "16_35", "49_06", "49_07"):
        subject = trial.split("_")[0]
        (lib / subject).mkdir(exist_ok=True)
        shutil.copy(cmu / subject / f"{subject}.asf", lib / subject)
        shutil.copy(cmu / subject / f"{trial}.amc", lib / subject)
    shards = tmp_path_factory.mktemp("amc-posh")
    assert not smofinder.build_index(lib, shards, feature="posH93", jobs=2).failures
    return lib, shards


def _covers(match, start: int, end: int) -> bool:
    """``match`` covers at least two thirds of frames ``start..end`` and is at
    most a quarter longer: across rigs the clip lies some way from its twin,
    and the best alignment may leave out or take in a held pose at either end
    (on 16_01 of another rig the second stage keeps 70 % of the clip's frames)."""
    overlap = min(match.end, end) - max(match.start, start) + 1
    return overlap >= 2 / 3 * (end - start + 1) and match.n_frames <= 1.25 * (end - start + 1)


def test_other_frame_rates_are_matched_in_time(amc_posh_index, bvh):
    """A 60 fps clip (iClone rig, user mapping) finds the 120 fps AMC take at the
    same seconds; so does a file whose header says 30 fps when told the real
    120 (and not without); ingested with --bvh-fps 120 it is found the same way."""
    lib, shards = amc_posh_index
    index = smofinder.open_index(shards)
    iclone = bvh / "other/iclone-cmu/002_01.bvh"
    options = smofinder.BVHOptions(mapping_file=str(MAPPING_FILE))
    for start, end in ((31, 150), (41, 160)):  # rows at 60 fps: AMC frames 2 (row - 1) + 1 … 2 row
        top = index.query(iclone, start, end, k=3, bvh=options)[0]
        assert top.motion == "02_01" and _covers(top, 2 * start - 1, 2 * end), top
    wrong = bvh / "other/przestr-asfnames/16_01.bvh"  # rows are the AMC frames 1:1
    top = index.query(wrong, 41, 280, k=3, fps=120)[0]
    assert top.motion == "16_01" and _covers(top, 41, 280), top
    assert all(m.motion != "16_01" or abs(m.start - 41) > 20 for m in index.query(wrong, 41, 280, k=3))
    report = smofinder.ingest([wrong], shards, bvh=smofinder.BVHOptions(fps=120.0))
    assert report.added == 1 and not report.failures
    index = smofinder.open_index(shards)
    assert index.indexed(wrong)["fps"] == 120.0
    found = [m for m in index.query(lib / "16" / "16_01.amc", 41, 280, k=5) if m.path == str(wrong.resolve())]
    # found as SPEC §9 counts it (overlapping the clip's frames by half of the
    # shorter): its best passage is the first half here, whose cost per frame
    # on landmarks ties that of the whole
    first = found[0] if found else None
    assert first and min(first.end, 280) - max(first.start, 41) + 1 >= min(first.n_frames, 240) / 2, first
    assert 41 - 32 <= first.start and first.end <= 280 + 32, first  # within four 8-frame samples
    # the clip, from the indexed BVH, is read as it was indexed (at 120 fps)
    assert index.query(wrong, 41, 280, k=1)[0].path == str(wrong.resolve())
    assert smofinder.reindex(lib, shards).removed == 1  # reindex makes the index match the folder again


def test_alignment_is_in_time_across_frame_rates(amc_posh_index, bvh):
    """The DTW path of a 60 fps clip (iClone) and the 120 fps AMC take: clip
    row r is AMC frame 2r - 1.  Sampled in time (every 2nd clip row, every
    4th AMC frame) the path finds it (median error 0 frames); sampled as if
    both were at 120 fps it is off by 2 frames in the median."""
    lib, shards = amc_posh_index
    index = smofinder.open_index(shards)
    mid = next(m["id"] for m in index.motions() if m["name"] == "02_01")
    feats = index.clip_features(bvh / "other/iclone-cmu/002_01.bvh", 31, 150,
                                bvh=smofinder.BVHOptions(mapping_file=str(MAPPING_FILE)))
    errors = {fps: np.abs(index.alignment(feats, mid, 61, 300, clip_fps=fps) - (2 * np.arange(31, 151) - 1))
              for fps in (60.0, 120.0)}
    assert np.median(errors[60.0]) == 0 and errors[60.0].max() <= 12, errors[60.0]
    assert np.median(errors[120.0]) >= 2


def test_a_mixed_library_from_the_command_line(bvh, cmu, tmp_path):
    lib = tmp_path / "lib"
    (lib / "amc").mkdir(parents=True)
    for name in ("05.asf", "05_01.amc", "05_02.amc"):
        shutil.copy(cmu / "05" / name, lib / "amc")
    shutil.copy(bvh / "cmu/05/05_01.bvh", lib)
    shutil.copy(bvh / "other/cgspeed-daz/09_01.bvh", lib)
    shutil.copy(bvh / "other/iclone-cmu/002_01.bvh", lib)  # the cc-base mapping reads it
    (lib / "chain.bvh").write_text(rigs.chain())
    shards = tmp_path / "shards"
    run = CliRunner().invoke(main, ["index", str(lib), "--shards", str(shards), "-q"])
    assert run.exit_code == 1  # the chain is refused (no mapping fits it), the others indexed
    assert "chain.bvh" in run.stderr and "no skeleton mapping" in run.stderr and "not a humanoid" in run.stderr
    assert "indexed 5 motions" in run.stdout
    run = CliRunner().invoke(main, ["stats", "--shards", str(shards)])
    assert "formats: amc 2, bvh 3" in run.stdout
    run = CliRunner().invoke(main, ["query", "--shards", str(shards), str(lib / "05_01.bvh"), "--frames", "42:281"])
    assert run.exit_code == 0, run.output
    lines = run.stdout.splitlines()
    assert "05_01 (bvh)" in lines[1] and "05_01 " in lines[2] and "(bvh)" not in lines[2]
    run = CliRunner().invoke(main, ["reindex", str(lib), "--shards", str(shards)])
    assert run.stdout.startswith("reindex: no change") and "5 unchanged" in run.stdout
    run = CliRunner().invoke(main, ["query", "--shards", str(shards), str(lib / "chain.bvh"),
                                    "--frames", "1:2"])
    assert run.exit_code == 1 and "Error:" in run.output and "--mapping" in run.output
    assert len(run.output.strip().splitlines()) == 1


def test_passages_are_sampled_at_one_rate_in_seconds(mixed_index):
    """``passage_rows`` with a step per passage (frames at its motion's rate):
    a whole step samples as before, a fractional one every ⌊start + k·step⌋-th frame."""
    from smofinder.query.scoring import passage_rows

    sh = mixed_index.shards[0]
    motion = np.array([0, 1, 1])
    start, stop = np.array([0, 10, 3]), np.array([50, 41, 4])
    for step in (4, np.array([4.0, 2.5, 1.0])):
        rows, offsets = passage_rows(sh, motion, start, stop, step)
        steps = np.broadcast_to(step, 3)
        for c in range(3):
            lo = int(sh.motions["lm_start"][motion[c]])
            frames = sh.frame[lo:lo + int(sh.motions["lm_count"][motion[c]])]
            want = [lo + np.searchsorted(frames, int(start[c] + k * steps[c]), side="right") - 1
                    for k in range(int(np.ceil((stop[c] - start[c]) / steps[c])))]
            assert rows[offsets[c]:offsets[c + 1]].tolist() == want


def test_shards_without_the_format_columns_read_as_amc(mixed_index, tmp_path):
    import h5py

    from smofinder.index.shard import Shard

    copy = tmp_path / "old.h5"
    shutil.copy(mixed_index.shards[0].path, copy)
    with h5py.File(copy, "r+") as f:
        for name in ("format", "mapping", "up"):
            del f["motions"][name]
    old = Shard(copy)
    assert set(old.motions["format"]) == {"amc"} and set(old.motions["up"]) == {"+y"}
    assert old.n_motions == mixed_index.shards[0].n_motions
