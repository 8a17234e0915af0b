"""Exports (smofinder/motions/export.py): a passage of an AMC or BVH file written as an
AMC file with its ASF, or as a BVH file, read back and found the same — the
frames' text as written in the same format, features equal to 1e-6 across
formats — atomically, never over the source, from the library, the CLI and
the web API (synthetic files: tests/unit/synth.py)."""
from __future__ import annotations

import os
import warnings

import numpy as np
import pytest
from click.testing import CliRunner

import smofinder
from smofinder.cli import main
from smofinder.core.errors import ExportError, FormatError
from smofinder.motions.export import export_passage
from smofinder.feature.kinds import features
from smofinder.formats.amc import read_amc
from smofinder.formats.asf import asf_text, read_asf
from smofinder.motions.load import positions, read_bvh, read_motion
from tests.unit import synth

TOL = 1e-6


def _frames_of(text: bytes) -> list[bytes]:
    """The lines of an AMC text after its header, frame numbers left out."""
    lines = text.splitlines()
    first = next(i for i, ln in enumerate(lines) if ln.strip().isdigit())
    return [ln for ln in lines[first:] if not ln.strip().isdigit()]


def test_amc_to_amc_copies_the_frames_and_the_skeleton(files, tmp_path):
    asf, amc, _ = files
    done = export_passage(amc, 50, 120, tmp_path / "cut.amc")
    assert done.files == (tmp_path / "cut.amc", tmp_path / "cut.asf") and not done.converted and done.n_frames == 71
    assert (tmp_path / "cut.asf").read_bytes() == asf.read_bytes()
    text, source = (tmp_path / "cut.amc").read_bytes(), amc.read_bytes()
    assert text.splitlines()[:3] == source.splitlines()[:3]  # the header as written
    source_lines = _frames_of(source)
    per_frame = len(source_lines) // 200
    assert _frames_of(text) == source_lines[49 * per_frame:120 * per_frame]  # every value line as written
    sk, mo = read_motion(amc, asf)
    cut_sk, cut_mo = read_motion(tmp_path / "cut.amc", tmp_path / "cut.asf")
    assert cut_mo.first_frame == 1 and cut_mo.n_frames == 71  # renumbered from 1
    clip = mo.slice(49, 120)
    for name, values in clip.values.items():
        assert np.array_equal(cut_mo.values[name], values)
    assert np.abs(features(cut_sk, cut_mo, "angles28") - features(sk, clip, "angles28")).max() == 0


def test_amc_to_bvh_has_the_same_features_and_joint_places(files, tmp_path):
    asf, amc, _ = files
    done = export_passage(amc, 20, 180, tmp_path / "walk.bvh")
    assert done.converted and done.format == "bvh"
    text = (tmp_path / "walk.bvh").read_text()
    assert text.startswith("HIERARCHY\nROOT root\n{") and "End Site" in text
    assert "MOTION\nFrames: 161\nFrame Time: 0.00833333333333" in text
    sk, mo = read_motion(amc, asf)
    clip = mo.slice(19, 180)
    bsk, bmo = read_bvh(tmp_path / "walk.bvh", tpose="keep")
    assert bsk.mapping.name == "asf-names" and bsk.up == "+y" and bmo.n_frames == 161 and bmo.fps == 120
    for kind in ("angles28", "posH93", "posH93rel"):
        assert np.abs(features(bsk, bmo, kind) - features(sk, clip, kind)).max() < TOL, kind
    # every bone's end: where its first child joint starts, or its End Site
    ends = positions(sk, clip)[:, 1:]
    at = {name: i for i, name in enumerate(bsk.joint_names)}
    bp = positions(bsk, bmo)
    for i, bone in enumerate(sk.bones):
        kids = sk.children.get(bone.name, [])
        node = at[kids[0]] if kids else at[f"{bone.name}:end"]
        assert np.abs(bp[:, node] - ends[:, i]).max() < 1e-9, bone.name


def test_bvh_to_bvh_copies_the_hierarchy_and_rows(files, tmp_path):
    _, _, bvh = files
    sk, mo = read_bvh(bvh)
    assert mo.first_frame == 2  # the T-pose row 1 is dropped: rows 2..151
    with pytest.raises(ExportError, match=r"outside walk.bvh's frames 2..151 \(row 1, a T-pose, was dropped"):
        export_passage(bvh, 1, 20, tmp_path / "x.bvh")
    done = export_passage(bvh, 10, 60, tmp_path / "cut.bvh")
    assert not done.converted and done.n_frames == 51
    source, text = bvh.read_text(), (tmp_path / "cut.bvh").read_text()
    head, rows = source.split("MOTION\n")
    assert text.startswith(head + "MOTION\nFrames: 51\nFrame Time: 0.0083333\n")
    assert text.split("Frame Time: 0.0083333\n")[1].splitlines() == rows.splitlines()[2:][9:60]
    cut_sk, cut_mo = read_bvh(tmp_path / "cut.bvh", tpose="keep")
    assert np.array_equal(cut_mo.values, mo.values[8:59])
    assert np.abs(features(cut_sk, cut_mo, "angles28") - features(sk, mo.slice(8, 59), "angles28")).max() == 0


def test_bvh_to_amc_has_the_same_features_on_canonical_bones(files, tmp_path):
    _, _, bvh = files
    done = export_passage(bvh, 2, 151, tmp_path / "walk.amc")
    assert done.converted and done.files == (tmp_path / "walk.amc", tmp_path / "walk.asf")
    sk, mo = read_bvh(bvh)
    asf = read_asf(tmp_path / "walk.asf")
    assert asf.bone_names == synth.BONE_NAMES  # renamed to the CMU bones, in CMU order
    amc = read_amc(tmp_path / "walk.amc", asf)
    assert amc.n_frames == 150 and amc.first_frame == 1
    kept = [i for i, b in enumerate(sk.feature_bones) if sk.mapping.kind[synth.BONE_NAMES.index(b)] == "bone"]
    assert len(kept) == 28
    diff = np.abs(features(asf, amc, "angles28") - features(sk, mo, "angles28"))
    assert diff[:, kept].max() < TOL


def test_amc_to_bvh_to_amc_is_the_same_skeleton_and_motion(files, tmp_path):
    asf, amc, _ = files
    export_passage(amc, 1, 200, tmp_path / "a.bvh")
    export_passage(tmp_path / "a.bvh", 1, 200, tmp_path / "b.amc", bvh=smofinder.BVHOptions(tpose="keep"))
    sk, mo = read_motion(amc, asf)
    back = read_asf(tmp_path / "b.asf")
    assert back.bone_names == sk.bone_names and back.feature_bones == sk.feature_bones
    for a, b in zip(sk.bones, back.bones):
        assert np.allclose(a.length * a.direction, b.length * b.direction, atol=1e-9), a.name
    motion = read_amc(tmp_path / "b.amc", back)
    assert np.abs(positions(back, motion) - positions(sk, mo)).max() < 1e-9
    assert np.abs(features(back, motion, "angles28") - features(sk, mo, "angles28")).max() < TOL


def test_asf_text_reads_back_as_the_same_skeleton(files):
    asf, _, _ = files
    sk = read_asf(asf)
    path = asf.parent / "again.asf"
    path.write_text(asf_text(sk))
    again = read_asf(path)
    assert again.bone_names == sk.bone_names and again.parent == sk.parent and again.root_order == sk.root_order
    for a, b in zip(sk.bones, again.bones):
        assert a.dof == b.dof and a.axis_order == b.axis_order and a.length == b.length
        assert np.array_equal(a.direction, b.direction) and np.allclose(a.axis, b.axis, rtol=0, atol=1e-15)
    os.unlink(path)


@pytest.mark.parametrize("start,end,out,message", [
    (30, 20, "x.amc", "frame range 30:20 is reversed"),
    (1, 999, "x.bvh", "frame range 1:999 is outside 07_01.amc's frames 1..200"),
    (0, 10, "x.amc", "outside"),
    (1, 10, "x.txt", "the suffix says the format: .amc (its .asf is written beside it) or .bvh, not '.txt'"),
    (1, 10, "x", "not 'none'"),
    (1, 10, "nofolder/x.bvh", "no folder"),
])
def test_bad_requests_are_one_line_errors(files, tmp_path, start, end, out, message):
    _, amc, _ = files
    with pytest.raises(ExportError, match=message.replace("(", r"\(").replace(")", r"\)").replace(".", r"\.")):
        export_passage(amc, start, end, tmp_path / out)
    assert list(tmp_path.iterdir()) == []


def test_the_source_is_never_replaced_nor_an_existing_file_unless_forced(files, tmp_path):
    asf, amc, _ = files
    before = amc.read_bytes(), asf.read_bytes()
    with pytest.raises(ExportError, match="is the source's own file"):
        export_passage(amc, 1, 10, amc, force=True)
    with pytest.raises(ExportError, match="07.asf is the source's own file"):
        export_passage(amc, 1, 10, asf.parent / "07.amc", force=True)  # its .asf would be the source's skeleton
    assert (amc.read_bytes(), asf.read_bytes()) == before
    out = tmp_path / "x.amc"
    out.write_text("mine")
    with pytest.raises(ExportError, match="x.amc exists"):
        export_passage(amc, 1, 10, out)
    assert out.read_text() == "mine" and not (tmp_path / "x.asf").exists()
    export_passage(amc, 1, 10, out, force=True)
    assert read_amc(out, read_asf(asf)).n_frames == 10


def test_a_failed_write_changes_nothing_and_leaves_no_temporary_file(files, tmp_path, monkeypatch):
    asf, amc, _ = files
    out = tmp_path / "x.amc"
    out.write_text("old")
    real_replace, replaced = os.replace, []

    def replace(src, dst):  # the first file renamed, the second fails
        if replaced:
            raise OSError(28, "No space left on device")
        replaced.append(dst)
        real_replace(src, dst)

    def fsync(fd):
        raise OSError(5, "Input/output error")

    monkeypatch.setattr(os, "fsync", fsync)
    with pytest.raises(ExportError, match="cannot write .*x.amc: Input/output error"):
        export_passage(amc, 1, 10, out, force=True)
    assert out.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["x.amc"]
    monkeypatch.undo()
    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(ExportError, match="No space left"):
        export_passage(amc, 1, 10, tmp_path / "y.amc")  # y.amc renamed, then y.asf fails: y.amc removed again
    assert replaced == [tmp_path / "y.amc"] and sorted(p.name for p in tmp_path.iterdir()) == ["x.amc"]


def test_index_export_of_an_indexed_motion(files, tmp_path):
    asf, amc, bvh = files
    smofinder.build_index(amc.parent, tmp_path / "shards", jobs=1)
    with smofinder.open_index(tmp_path / "shards") as index:
        motion_id = index.motions()[0]["id"]
        done = index.export(motion_id, 5, 40, tmp_path / "m.bvh")
        assert done.n_frames == 36 and read_bvh(tmp_path / "m.bvh", tpose="keep")[1].n_frames == 36
        with pytest.raises(smofinder.service.QueryError, match="no motion 999"):
            index.export(999, 1, 2, tmp_path / "n.bvh")


def test_cli_export_and_its_errors(files, tmp_path):
    asf, amc, bvh = files
    runner = CliRunner()
    ok = runner.invoke(main, ["export", str(amc), "--frames", "10:20", "-o", str(tmp_path / "c.amc")])
    assert ok.exit_code == 0, ok.output
    assert ok.output.startswith("exported frames 10:20 of ") and "(11 frame(s), copied)" in ok.output
    assert (tmp_path / "c.asf").read_bytes() == asf.read_bytes()
    whole = runner.invoke(main, ["export", str(amc), "-o", str(tmp_path / "w.bvh")])
    assert whole.exit_code == 0 and "frames 1:200" in whole.output and "converted to BVH" in whole.output
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        kept = runner.invoke(main, ["export", str(bvh), "--tpose", "keep", "--frames", "1:5", "-o", str(tmp_path / "t.bvh")])
    assert kept.exit_code == 0, kept.output
    for args, message in [
        (["--frames", "10:20", "-o", str(tmp_path / "c.amc")], "c.amc exists (force replaces it: --force)"),
        (["--frames", "10:999", "-o", str(tmp_path / "d.amc")], "is outside 07_01.amc's frames 1..200"),
        (["--frames", "1:2", "-o", str(tmp_path / "d.csv")], "the suffix says the format"),
        (["--frames", "1:2", "-o", str(amc)], "is the source's own file"),
    ]:
        bad = runner.invoke(main, ["export", str(amc), *args])
        assert bad.exit_code == 1 and bad.output.startswith("Error: ") and message in bad.output, bad.output
        assert bad.output.count("\n") == 1 and "Traceback" not in bad.output
    malformed = runner.invoke(main, ["export", str(amc), "--frames", "10-20", "-o", str(tmp_path / "e.amc")])
    assert malformed.exit_code == 2 and "is not START:END" in malformed.output
    forced = runner.invoke(main, ["export", str(amc), "--frames", "1:3", "-o", str(tmp_path / "c.amc"), "--force"])
    assert forced.exit_code == 0 and read_amc(tmp_path / "c.amc", read_asf(asf)).n_frames == 3


def test_an_unreadable_source_is_a_format_error(tmp_path):
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT x\n")
    with pytest.raises(FormatError):
        export_passage(bad, 1, 2, tmp_path / "out.amc")


def test_bvh_joint_names_become_names_the_asf_reader_takes(tmp_path):
    text = synth.bvh_text("walk", 20, seed=1).replace("LeftToeBase", "end").replace("RightToeBase", "Right Toe #2")
    (tmp_path / "odd.bvh").write_text(text)
    export_passage(tmp_path / "odd.bvh", 1, 20, tmp_path / "odd.amc", bvh=smofinder.BVHOptions(tpose="keep"))
    asf = read_asf(tmp_path / "odd.asf")
    amc = read_amc(tmp_path / "odd.amc", asf)
    sk, mo = read_bvh(tmp_path / "odd.bvh", tpose="keep")
    assert amc.n_frames == 20 and {"j_end", "Right_Toe_2"} <= set(asf.bone_names)  # no toes mapped: names kept
    ends, nodes = positions(asf, amc), positions(sk, mo)
    assert np.abs(ends[:, 0] - nodes[:, 0]).max() < 1e-9  # the root
    toe = 1 + asf.bone_names.index("j_end")  # the bone of joint 'end' ends at its End Site
    assert np.abs(ends[:, toe] - nodes[:, sk.joint_names.index("end:end")]).max() < 1e-9
