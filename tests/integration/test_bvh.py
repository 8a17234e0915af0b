"""The BVH reader, its forward kinematics and the skeleton mapping: against
the slow references of tests/naive_bvh.py, by hand, on every shared BVH file,
and on broken files (which fail with file, line and problem)."""
from __future__ import annotations

import csv
import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

import smofinder
from smofinder.kinematics import bodycheck, mapping, pose
from smofinder.core.errors import FormatError
from smofinder.feature.kinds import checked_features
from smofinder.feature.weights import feature_columns, feature_weights
from smofinder.kinematics.mapping import MappingError
from tests.oracles import naive_bvh

READER_CASES = [
    "cmu/02/02_01.bvh",                                  # cgspeed MB, LF, T-pose row
    "other/cgspeed-daz/10_01.bvh",                       # CRLF, Zrot Xrot Yrot joints
    "other/bandai-namco/dataset-1_walk_normal_001.bvh",  # 6 channels on every joint, tabs
    "other/bvhio/example.bvh",                           # blank lines in the hierarchy
    "other/bvh11/131_03.bvh",                            # ZYX and ZXY joints in one file
    "other/iclone-cmu/002_01.bvh",                       # 101 joints
]
# The shared files that no shipped mapping fits and the automatic mapping cannot read (docs/bvh.md,
# "What is refused"): none since the cc-base mapping (bandai-namco, bvh-python, bvhio and pymo are read
# by the automatic mapping).
UNMAPPED: set[str] = set()
# Read by the automatic mapping, their hip joints level with the root: the body plane goes through
# CMU's hip points placed on the figure (docs/rigs.md, "The body plane across rigs").
LEVEL_HIPS = {"other/pymo/AV_8Walk_Meredith_HVHA_Rep1.bvh", "other/bvhio/example.bvh"}
# Takes of CMU's own skeleton: their hip joints are CMU's shape and keep their own (bodycheck.CMU_LIKE).
CMU_SHAPED = ("cmu/", "other/przestr-asfnames/", "other/bvh11/")
MAPPING_FILE = "tests/data/iclone_cc_base.toml"


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


@pytest.mark.parametrize("case", READER_CASES)
def test_reader_against_naive(bvh, case):
    sk, m = smofinder.read_bvh(bvh / case, tpose="keep")
    nodes, rows, frame_time = naive_bvh.read(bvh / case)
    assert sk.joint_names == tuple(n["name"] for n in nodes)
    assert sk.joint_parents == tuple(n["parent"] for n in nodes)
    assert [list(j.channels) for j in sk.joints] == [n["channels"] for n in nodes]
    np.testing.assert_array_equal(np.array([j.offset for j in sk.joints]), np.array([n["offset"] for n in nodes]))
    np.testing.assert_array_equal(m.values, np.array(rows))
    assert m.frame_time == frame_time and m.first_frame == 1 and m.n_frames == len(rows)


@pytest.mark.parametrize("case", READER_CASES)
def test_kinematics_against_naive(bvh, case):
    sk, m = smofinder.read_bvh(bvh / case, tpose="keep")
    nodes, rows, _ = naive_bvh.read(bvh / case)
    np.testing.assert_allclose(smofinder.positions(sk, m.slice(0, 25)), naive_bvh.positions(nodes, rows[:25]),
                               rtol=0, atol=1e-9)


TINY = """HIERARCHY
ROOT A
{
  OFFSET 0 0 0
  CHANNELS 5 Xposition Yposition Zposition R1 R2
  JOINT B
  {
    OFFSET 1 0 0
    CHANNELS 4 Xposition Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 2 0
    }
  }
}
MOTION
Frames: 1
Frame Time: 0.5
"""


@pytest.mark.parametrize("order, row, b, end", [
    # root R = R_first · R_second: Rx(90)·Rz(90) takes (1,0,0) to (0,0,1) and (0,2,0) to (-2,0,0);
    # Rz(90)·Rx(90) takes them to (0,1,0) and (0,0,2)
    (("Xrotation", "Zrotation"), "0 0 0 90 90  1 0 0 0", (0, 0, 1), (-2, 0, 1)),
    (("Zrotation", "Xrotation"), "0 0 0 90 90  1 0 0 0", (0, 1, 0), (0, 1, 2)),
    # a position channel on B replaces the x of its offset; B's own rotation turns only the End Site
    (("Xrotation", "Zrotation"), "5 6 7 0 0  3 90 0 0", (8, 6, 7), (6, 6, 7)),
])
def test_hand_checked_kinematics(tmp_path, order, row, b, end):
    path = tmp_path / "tiny.bvh"
    path.write_text(TINY.replace("R1", order[0]).replace("R2", order[1]) + row + "\n")
    sk, m = smofinder.read_bvh(path)
    assert sk.joint_names == ("A", "B", "B:end") and m.fps == 2.0
    np.testing.assert_allclose(smofinder.positions(sk, m)[0, 1:], [b, end], atol=1e-12)


GOOD = TINY.replace("R1", "Zrotation").replace("R2", "Yrotation").replace("Frames: 1", "Frames: 3") + (
    "0 1 2 3 4  1 5 6 7\n0 1 2 3 4  1 5 6 8\n0 1 2 3 4  1 5 6 9\n")


@pytest.mark.parametrize("variant", ["lf", "crlf", "cr", "tabs", "blank lines", "frame time .5",
                                     "frame time 0.50000", "braces on the line", "lower case"])
def test_spellings_read_the_same(tmp_path, variant):
    text = {
        "lf": GOOD, "crlf": GOOD.replace("\n", "\r\n"), "cr": GOOD.replace("\n", "\r"),
        "tabs": GOOD.replace(" ", "\t"), "blank lines": GOOD.replace("\n", "\n\n  \n"),
        "frame time .5": GOOD.replace("Frame Time: 0.5", "Frame Time:\t.5"),
        "frame time 0.50000": GOOD.replace("Frame Time: 0.5", "Frame Time:   0.50000"),
        "braces on the line": GOOD.replace("ROOT A\n{", "ROOT A {").replace("JOINT B\n  {", "JOINT B {"),
        "lower case": GOOD.replace("MOTION", "motion").replace("Frames:", "frames:").replace("Xposition", "xposition"),
    }[variant]
    (tmp_path / "a.bvh").write_bytes(text.encode())
    (tmp_path / "ref.bvh").write_text(GOOD)
    sk, m = smofinder.read_bvh(tmp_path / "a.bvh")
    ref_sk, ref = smofinder.read_bvh(tmp_path / "ref.bvh")
    assert sk.joint_names == ref_sk.joint_names and [j.channels for j in sk.joints] == [j.channels for j in ref_sk.joints]
    np.testing.assert_array_equal(m.values, ref.values)
    assert m.fps == 2.0


def _broken(tmp_path, text: str) -> FormatError:
    path = tmp_path / "bad.bvh"
    path.write_text(text)
    with pytest.raises(FormatError) as info:
        smofinder.read_bvh(path)
    assert isinstance(info.value, ValueError) and str(path) in str(info.value)
    return info.value


def _line(text: str, needle: str, nth: int = 1) -> int:
    """The line (1-based) that is ``needle`` (stripped), else the ``nth`` one holding it."""
    lines = text.splitlines()
    exact = [no for no, line in enumerate(lines, 1) if line.strip() == needle]
    return (exact or [no for no, line in enumerate(lines, 1) if needle in line])[nth - 1]


@pytest.mark.parametrize("edit, line, problem", [
    (lambda t: t.replace("1 5 6 8\n", "1 5 6\n"), ("0 1 2 3 4  1 5 6",), "8 values in frame row 2, expected 9"),
    (lambda t: t.replace("1 5 6 8\n", "1 5 6 8 1\n"), ("1 5 6 8 1",), "10 values in frame row 2, expected 9"),
    (lambda t: t.replace("5 6 8", "5 abc 8"), ("5 abc 8",), "non-numeric value 'abc' in frame row 2"),
    (lambda t: t.replace("5 6 8", "5 1.2.3 8"), ("1.2.3",), "non-numeric value '1.2.3'"),
    (lambda t: t.replace("5 6 8", "5 nan 8"), ("5 nan 8",), "non-finite value 'nan' in frame row 2"),
    (lambda t: t.replace("5 6 8", "5 -inf 8"), ("-inf",), "non-finite value '-inf'"),
    (lambda t: t.replace("5 6 8", "5 1e999 8"), ("1e999",), "non-finite value '1e999'"),
    (lambda t: t.replace("Frames: 3", "Frames: 5"), ("Frames: 5",), "Frames: says 5, but the file holds only 3 row(s)"),
    (lambda t: t.replace("Zrotation Yrotation", "Zrotation Wrotation"), ("Wrotation",), "unknown channel 'Wrotation'"),
    (lambda t: t.replace("CHANNELS 5", "CHANNELS 4"), ("CHANNELS 4",), "CHANNELS says 4 but names 5"),
    (lambda t: t.replace("    }\n  }\n}", "    }\n}"), ("{", 1), "unbalanced braces: the '{' of 'A' is never closed before MOTION"),
    (lambda t: t.replace("  }\n}", "  }\n}\n}"), ("}", 4), "unbalanced braces: '}' closes nothing"),
    (lambda t: t.replace("    OFFSET 1 0 0\n", ""), ("JOINT B",), "joint 'B' has no OFFSET"),
    (lambda t: t.replace("Frame Time: 0.5\n", ""), ("0 1 2 3 4  1 5 6 7",), "expected Frame Time: after MOTION"),
    (lambda t: t.replace("Frame Time: 0.5", "Frame Time: 0"), ("Frame Time: 0",), "not a positive number of seconds"),
])
def test_errors_name_file_line_and_problem(tmp_path, edit, line, problem):
    text = edit(GOOD)
    e = _broken(tmp_path, text)
    assert problem in e.problem
    assert e.line == _line(text, *line)


def test_errors_of_whole_files(tmp_path):
    assert _broken(tmp_path, "  \n\n").problem == "empty file"
    assert "no MOTION section" in _broken(tmp_path, GOOD.split("MOTION")[0]).problem
    assert "does not start with HIERARCHY" in _broken(tmp_path, "hello\n" + GOOD).problem
    with pytest.raises(FormatError, match="cannot read motion"):
        smofinder.read_bvh(tmp_path / "missing.bvh")


def test_every_shared_file_reads_or_is_refused_with_its_reason(bvh):
    """Each file of the shared set reads; its frames, rate and T-pose row are as
    its MANIFEST says; its features work, or (the files of UNMAPPED) are
    refused naming the bones no joint was found for."""
    with open(bvh / "MANIFEST.tsv", newline="") as f:
        rows = list(csv.DictReader(f, delimiter="\t"))
    on_disk = {str(p.relative_to(bvh.parent)) for p in bvh.rglob("*.bvh")}
    assert on_disk == {r["path"] for r in rows} and len(rows) == 59
    for r in rows:
        name = r["path"].removeprefix("bvh/")
        sk, m = smofinder.read_bvh(bvh.parent / r["path"])
        cgspeed_tpose = r["convention"] in ("cgspeed-mb", "cgspeed-daz")
        assert m.tpose_dropped == cgspeed_tpose and m.first_frame == (2 if cgspeed_tpose else 1), name
        assert m.n_frames == int(r["bvh_frames"]) - cgspeed_tpose, name
        if cgspeed_tpose:
            assert m.n_frames == int(r["amc_frames"]), name
        assert m.fps == pytest.approx(round(float(r["fps"])), abs=1e-9), name
        if name in UNMAPPED:
            assert sk.mapping is None
            with pytest.raises(MappingError, match="no skeleton mapping") as info:
                smofinder.features(sk, m, "angles28")
            assert "no joint for" in info.value.detail and "--mapping" in info.value.detail
        else:
            f = smofinder.features(sk, m, "angles28")
            assert f.shape == (m.n_frames, 28) and np.isfinite(f).all(), name
            assert sk.mapping.spine == -1, name
            if name in LEVEL_HIPS:
                assert sk.mapping.name == mapping.AUTO and sk.mapping.hips is not None
                np.testing.assert_array_equal(checked_features(sk, m, "angles28vel")[:, :28], f)  # indexed
            elif name.startswith(CMU_SHAPED):
                assert sk.mapping.hips is None, name


def test_feature_columns_and_weights_are_the_cmu_skeletons(bvh, cmu, hdm05):
    """The canonical bones are the CMU/HDM05 ASF's, so motions of every skeleton share the columns."""
    sk, _ = smofinder.read_bvh(bvh / "other/cgspeed-daz/09_01.bvh")
    for asf in (cmu / "02" / "02.asf", hdm05 / "asf" / "HDM_bd.asf"):
        ref = smofinder.read_asf(asf)
        assert mapping.BONES == ref.bone_names and mapping.PARENT == ref.parent
        assert sk.feature_bones == ref.feature_bones
        for kind in smofinder.FEATURE_KINDS:
            assert feature_columns(sk, kind) == feature_columns(ref, kind)
            np.testing.assert_allclose(feature_weights(sk, kind), feature_weights(ref, kind))


def test_shipped_mappings_and_their_substitutes(bvh):
    expect = {
        "cmu/05/05_01.bvh": ("cgspeed-mb", (), ("thorax", "lwrist", "rwrist"), 1.0),
        "other/bvh11/131_03.bvh": ("cgspeed-3dsmax", (), ("thorax", "lwrist", "rwrist"), 1.0),
        "other/cgspeed-daz/05_01.bvh": ("cgspeed-daz", ("ltoes", "rtoes"), ("lowerneck", "head", "lwrist", "rwrist"), 1.0),
        "other/przestr-asfnames/16_01.bvh": ("asf-names", (), ("thorax", "lwrist", "rwrist"), 1.0),
    }
    for name, (mapped, missing, zero, sign) in expect.items():
        sk, _ = smofinder.read_bvh(bvh / name)
        m = sk.mapping
        assert m.name == mapped
        assert tuple(b for b, k in zip(mapping.BONES, m.kind) if k == "missing") == missing
        assert tuple(b for b, k in zip(mapping.BONES, m.kind) if k == "zero") == zero
        assert m.normal_sign == sign and sk.up == "+y"


def test_substitutes_are_said_once(bvh, monkeypatch):
    monkeypatch.setattr(mapping, "_said", set())
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        for name in ("02_01", "02_02", "02_03"):
            smofinder.read_bvh(bvh / "cmu" / "02" / f"{name}.bvh")
    messages = [str(w.message) for w in said]
    assert len(messages) == 1 and "thorax, lwrist, rwrist have zero length" in messages[0]


def test_missing_bones_follow_their_parent(bvh):
    """Daz files have no toes: each toe takes its foot's direction, at the foot's end."""
    sk, m = smofinder.read_bvh(bvh / "other/cgspeed-daz/09_01.bvh")
    _, u, p, _ = pose.canonical_pose(sk, m)
    i, foot = mapping.BONES.index("ltoes"), mapping.BONES.index("lfoot")
    np.testing.assert_array_equal(u[:, i], u[:, foot])
    np.testing.assert_array_equal(p[:, 1 + i], p[:, 1 + foot])


def test_a_user_mapping_file_json_or_toml(bvh, tmp_path):
    """The iClone CC_Base rig (101 joints, 60 fps) maps with a user's file; JSON and TOML read alike."""
    import tomllib

    table = tomllib.loads(open(MAPPING_FILE).read())
    (tmp_path / "cc.json").write_text(json.dumps(table))
    path = bvh / "other/iclone-cmu/002_01.bvh"
    sk, m = smofinder.read_bvh(path, mapping_file=MAPPING_FILE)
    sk_json, _ = smofinder.read_bvh(path, mapping_file=tmp_path / "cc.json")
    assert sk.mapping.name.endswith("iclone_cc_base.toml") and m.fps == 60.0 and m.n_frames == 171
    assert sk_json.mapping.start == sk.mapping.start and sk_json.mapping.end == sk.mapping.end
    f = smofinder.features(sk, m, "posH93").reshape(m.n_frames, -1, 3)
    assert 0.9 < np.median(f[:, 0, 1]) < 1.3  # the root stands about a leg length above the floor
    # the user's file is tried first, the shipped mappings after it
    sk, _ = smofinder.read_bvh(bvh / "cmu/02/02_01.bvh", mapping_file=MAPPING_FILE)
    assert sk.mapping.name == "cgspeed-mb"


def test_mapping_file_errors(bvh, tmp_path):
    (tmp_path / "bad.json").write_text('{"root": "Hips",\n "lfemur": }')
    with pytest.raises(FormatError, match="not valid JSON") as info:
        smofinder.read_bvh(bvh / "cmu/09/09_01.bvh", mapping_file=tmp_path / "bad.json")
    assert info.value.line == 2
    (tmp_path / "tail.toml").write_text('root = "Hips"\ntail = "Tail"\n')
    with pytest.raises(FormatError, match="unknown canonical bone 'tail'"):
        smofinder.read_bvh(bvh / "cmu/09/09_01.bvh", mapping_file=tmp_path / "tail.toml")
    (tmp_path / "few.toml").write_text('root = "a"\nlfemur = ["LeftThigh", "b"]\n')
    (tmp_path / "chain.bvh").write_text("HIERARCHY\nROOT a\n{\n OFFSET 0 0 0\n CHANNELS 3 Zrotation Yrotation Xrotation\n"
                                        " JOINT b\n {\n  OFFSET 0 1 0\n  CHANNELS 3 Zrotation Yrotation Xrotation\n"
                                        "  End Site\n  {\n   OFFSET 0 1 0\n  }\n }\n}\nMOTION\nFrames: 1\n"
                                        "Frame Time: 0.1\n0 0 0 0 0 0\n")  # a rig nothing else maps either
    sk, m = smofinder.read_bvh(tmp_path / "chain.bvh", mapping_file=tmp_path / "few.toml")
    with pytest.raises(MappingError, match="neither a shipped mapping, the automatic one .* nor the mapping file") as info:
        smofinder.features(sk, m, "angles28")
    assert "lhipjoint" in str(info.value) and "lfemur" not in info.value.missing


def test_z_up_files_are_recognised_or_told(bvh, tmp_path):
    (tmp_path / "z.bvh").write_text(naive_bvh.z_up((bvh / "cmu/09/09_01.bvh").read_text()))
    ref_sk, ref = smofinder.read_bvh(bvh / "cmu/09/09_01.bvh")
    sk, m = smofinder.read_bvh(tmp_path / "z.bvh", tpose="drop")  # its root rotation is not 0: told
    assert sk.up == "+z" and ref_sk.up == "+y" and sk.mapping.name == "cgspeed-mb"
    p, p_ref = smofinder.positions(sk, m), smofinder.positions(ref_sk, ref)
    np.testing.assert_allclose(p[:, 1:, 2], p_ref[:, :, 1], atol=1e-9)  # the file's own axes
    for kind in ("angles28", "posH93"):
        np.testing.assert_allclose(smofinder.features(sk, m, kind), smofinder.features(ref_sk, ref, kind), atol=1e-9)
    told, m = smofinder.read_bvh(tmp_path / "z.bvh", up="y", tpose="drop")
    assert told.up == "+y"
    assert not np.allclose(smofinder.features(told, m, "posH93"), smofinder.features(ref_sk, ref, "posH93"))


def test_tpose_and_fps_options(bvh):
    path = bvh / "cmu/09/09_01.bvh"
    kept = smofinder.read_bvh(path, tpose="keep")[1]
    dropped = smofinder.read_bvh(path, tpose="drop")[1]
    auto = smofinder.read_bvh(path)[1]
    assert kept.n_frames == 149 and dropped.n_frames == auto.n_frames == 148 and auto.first_frame == 2
    np.testing.assert_array_equal(auto.values, kept.values[1:])
    assert auto.slice(10, 20).first_frame == 12
    assert smofinder.read_bvh(bvh / "other/przestr-asfnames/16_01.bvh")[1].fps == 30.0
    assert smofinder.read_bvh(bvh / "other/przestr-asfnames/16_01.bvh", fps=120)[1].fps == 120.0
    assert smofinder.read_bvh(bvh / "other/przestr-asfnames/16_01.bvh", tpose="auto")[1].first_frame == 1
    with pytest.raises(ValueError, match="tpose"):
        smofinder.read_bvh(path, tpose="maybe")
    with pytest.raises(ValueError, match="up axis"):
        smofinder.read_bvh(path, up="w")


def test_header_only_reading(bvh):
    sk, rate = smofinder.formats.bvh.read_bvh_header(bvh / "other/iclone-cmu/002_01.bvh")
    assert rate == 60.0 and len(sk.joints) == len(smofinder.read_bvh(bvh / "other/iclone-cmu/002_01.bvh")[0].joints)

def test_indexed_frame_rate(bvh, tmp_path):
    from smofinder.motions.load import motion_fps

    (tmp_path / "bad.bvh").write_text("HIERARCHY\nROOT A {\n")
    assert math.isnan(motion_fps(tmp_path / "bad.bvh", 120.0))  # processing the file then says why
    assert motion_fps(bvh / "other/iclone-cmu/002_01.bvh", 120.0) == 60.0
    assert motion_fps(bvh / "other/iclone-cmu/002_01.bvh", 120.0, smofinder.BVHOptions(fps=50)) == 50.0
    assert motion_fps(tmp_path / "any.amc", 100.0, smofinder.BVHOptions(fps=50)) == 100.0


def test_the_level_hips_normal_points_as_cmus(cmu):
    """Where both are defined (CMU takes), the normal from the hip line and a spine point that
    turns with the root (the lowerback's rest direction turned by the root, as the spine joint
    of a level-hipped rig moves) points as the CMU normal does: within 24° in every frame
    (docs/bvh.md, "Hips level with the root")."""
    import glob

    from smofinder.kinematics.asf import forward
    from smofinder.motions.load import read_motion

    worst = 0.0
    for amc in sorted(glob.glob(str(cmu / "*" / "*.amc")))[::15]:
        sk, m = read_motion(amc, sorted(glob.glob(str(Path(amc).parent / "*.asf")))[0])
        g, p = forward(sk, m)
        at = {b: p[:, 1 + sk.bone_index[b]] for b in ("lhipjoint", "rhipjoint")}
        back = sk.bone("lowerback")
        spine = p[:, 0] + np.einsum("nij,j->ni", g[:, 0], back.length * np.asarray(back.direction))
        a = bodycheck.body_normal(p[:, 0], at["lhipjoint"], at["rhipjoint"])
        b = bodycheck.body_normal(p[:, 0], at["lhipjoint"], at["rhipjoint"], spine)
        cos = np.einsum("ni,ni->n", a, b) / np.linalg.norm(a, axis=1) / np.linalg.norm(b, axis=1)
        worst = max(worst, float(np.degrees(np.arccos(np.clip(cos, -1, 1))).max()))
    assert 5 < worst < 25, worst


def test_the_iclone_take_maps_as_cc_base_and_so_does_the_automatic_mapping(bvh, monkeypatch):
    """The real CC_Base rig (101 joints; its rest pose is no figure: every bone along its joint's
    local y): the shipped cc-base mapping; with the shipped mappings taken away the automatic
    mapping reads it in its frames (twist bones that start at their joint, the facial bone at the
    head joint and the five toes are no fingers, head or toe ends) and picks the same joints."""
    path = bvh / "other/iclone-cmu/002_01.bvh"
    sk, m = smofinder.read_bvh(path)
    assert sk.mapping.name == "cc-base" and m.fps == 60.0
    shipped = features_of(sk, m)
    monkeypatch.setattr(mapping, "SHIPPED", {})
    sk2, m2 = smofinder.read_bvh(path)
    assert sk2.mapping.name == mapping.AUTO
    assert sk2.mapping.start == sk.mapping.start and sk2.mapping.end == sk.mapping.end
    np.testing.assert_array_equal(features_of(sk2, m2), shipped)


def features_of(sk, m):
    return np.concatenate([smofinder.features(sk, m, kind) for kind in ("angles28vel", "posH93")], axis=1)
