"""ASF and AMC readers: every shared file reads; bad files fail with file and line."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

import smofinder
from smofinder.formats.amc import _read_lines
from smofinder.core.errors import FormatError


def _pairs(cmu: Path, hdm05: Path):
    for amc in sorted(cmu.rglob("*.amc")):
        yield amc, amc.parent / f"{amc.parent.name}.asf"
    for amc in sorted(hdm05.rglob("*.amc")):
        actor = amc.name.split("_")[1]
        yield amc, hdm05 / "asf" / f"HDM_{actor}.asf"


def test_every_shared_file_reads(cmu, hdm05):
    n = 0
    for amc, asf in _pairs(cmu, hdm05):
        sk = smofinder.read_asf(asf)
        assert len(sk.bones) == 30 and len(sk.feature_bones) == 28
        m = smofinder.read_amc(amc, sk)
        assert m.n_frames > 0 and m.first_frame == 1
        assert set(m.values) == {"root"} | {b.name for b in sk.bones if b.dof}
        for bone in sk.bones:
            if bone.dof:
                assert m.values[bone.name].shape == (m.n_frames, len(bone.dof))
        n += 1
    assert n == 186 + 288


def test_frame_counts_match_the_tables(cmu, hdm05):
    for line in (cmu / "trials.tsv").read_text().splitlines()[1:40]:
        trial, subject, _, frames = line.split("\t")
        sk = smofinder.read_asf(cmu / subject / f"{subject}.asf")
        assert smofinder.read_amc(cmu / subject / f"{trial}.amc", sk).n_frames == int(frames)
    for line in (hdm05 / "labels.tsv").read_text().splitlines()[1:40]:
        file, _, actor, _, frames = line.split("\t")
        sk = smofinder.read_asf(hdm05 / "asf" / f"HDM_{actor}.asf")
        assert smofinder.read_amc(hdm05 / file, sk).n_frames == int(frames)


@pytest.mark.parametrize("trial", ["02/02_01", "29/29_01", "135/135_03"])
def test_fast_path_equals_line_parser(cmu, trial):
    """The vectorized reader and the line-by-line reader agree (LF and CRLF files)."""
    amc = cmu / f"{trial}.amc"
    sk = smofinder.read_asf(amc.parent / f"{amc.parent.name}.asf")
    fast = smofinder.read_amc(amc, sk)
    chans = {"root": sk.root_order, **{b.name: b.dof for b in sk.bones if b.dof}}
    first, slow, unit = _read_lines(amc.read_bytes(), chans, str(amc))
    assert first == fast.first_frame and unit == "deg"
    for name in chans:
        np.testing.assert_array_equal(fast.values[name], slow[name])


def test_values_parsed_as_written(cmu):
    sk = smofinder.read_asf(cmu / "02" / "02.asf")
    m = smofinder.read_amc(cmu / "02" / "02_01.amc", sk)
    # 02_01.amc frame 1: "root 10.4194 16.7048 -30.1003 -2.48972 -9.82194 -3.00914",
    # "rclavicle -1.6201e-014 -1.43125e-014", "lfemur -28.0191 -1.02078 -20.1783"
    np.testing.assert_array_equal(m.values["root"][0], [10.4194, 16.7048, -30.1003, -2.48972, -9.82194, -3.00914])
    np.testing.assert_array_equal(m.values["rclavicle"][0], [-1.6201e-14, -1.43125e-14])
    np.testing.assert_array_equal(m.values["lfemur"][0], [-28.0191, -1.02078, -20.1783])


def test_hdm05_latin1_header_and_mixed_line_ends(hdm05):
    amc = next(p for p in sorted(hdm05.rglob("HDM_bd_*.amc")))
    raw = amc.read_bytes()
    assert b"\xfc" in raw.splitlines()[0]  # not UTF-8
    assert b"\r\n" in raw and re.search(rb"[^\r]\n", raw)  # CRLF and LF in one file
    sk = smofinder.read_asf(hdm05 / "asf" / "HDM_bd.asf")
    assert smofinder.read_amc(amc, sk).n_frames > 0


def test_bones_in_other_order_and_radians(cmu, tmp_path):
    """A file whose frames list bones in varying order, in radians, reads the same."""
    sk = smofinder.read_asf(cmu / "02" / "02.asf")
    ref = smofinder.read_amc(cmu / "02" / "02_01.amc", sk)
    lines = [":FULLY-SPECIFIED", ":RADIANS"]
    names = list(ref.values)
    for t in range(5):
        lines.append(str(t + 1))
        order = names[t:] + names[:t]  # rotate the order from frame to frame
        for name in order:
            vals = ref.values[name][t].copy()
            chans = sk.root_order if name == "root" else sk.bone(name).dof
            vals = [v if ch.startswith("t") else np.deg2rad(v) for v, ch in zip(vals, chans)]
            lines.append(name + " " + " ".join(repr(float(v)) for v in vals))
    path = tmp_path / "shuffled.amc"
    path.write_text("\r\n".join(lines) + "\n")
    m = smofinder.read_amc(path, sk)
    assert m.angle_unit == "rad" and m.n_frames == 5
    np.testing.assert_allclose(smofinder.positions(sk, m), smofinder.positions(sk, ref.slice(0, 5)), atol=1e-9)


def test_asf_units_rad(cmu, tmp_path):
    text = (cmu / "02" / "02.asf").read_text().replace("angle deg", "angle rad")
    # axis angles follow the ASF unit: convert them so the skeleton is the same
    out = []
    for line in text.splitlines():
        toks = line.split()
        if toks and toks[0] == "axis" and len(toks) == 5:
            vals = [repr(float(np.deg2rad(float(v)))) for v in toks[1:4]]
            line = "  axis " + " ".join(vals) + " " + toks[4]
        out.append(line)
    (tmp_path / "02.asf").write_text("\n".join(out))
    rad = smofinder.read_asf(tmp_path / "02.asf")
    deg = smofinder.read_asf(cmu / "02" / "02.asf")
    assert rad.angle_unit == "rad"
    for a, b in zip(rad.bones, deg.bones):
        np.testing.assert_allclose(a.axis, b.axis, atol=1e-12)
    # The AMC says :DEGREES, which wins over the ASF's unit.
    m = smofinder.read_amc(cmu / "02" / "02_01.amc", rad)
    assert m.angle_unit == "deg"


# --- errors name the file and the line -------------------------------------------------

@pytest.fixture
def skel(cmu):
    return smofinder.read_asf(cmu / "02" / "02.asf")


@pytest.fixture
def good_lines(cmu):
    lines = (cmu / "02" / "02_01.amc").read_text().splitlines()
    return lines[: 3 + 30 * 3]  # header + 3 frames


def _write(tmp_path, lines, name="bad.amc"):
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def _error(path, skel) -> FormatError:
    with pytest.raises(FormatError) as info:
        smofinder.read_amc(path, skel)
    assert isinstance(info.value, ValueError)
    assert str(path) in str(info.value)
    return info.value


def test_error_truncated_frame(tmp_path, skel, good_lines):
    e = _error(_write(tmp_path, good_lines[:-5]), skel)
    assert e.line == 3 + 30 * 2 + 1 and "truncated frame 3" in e.problem and "lfemur" in e.problem


def test_error_wrong_value_count(tmp_path, skel, good_lines):
    lines = list(good_lines)
    lines[40] = lines[40] + " 1.0"
    e = _error(_write(tmp_path, lines), skel)
    assert e.line == 41 and "values, expected" in e.problem


def test_error_cut_in_the_middle_of_a_line(tmp_path, skel, good_lines):
    lines = list(good_lines)
    lines[-1] = lines[-1].split()[0]  # 'ltoes' with no value
    e = _error(_write(tmp_path, lines), skel)
    assert e.line == len(lines) and "has 0 values" in e.problem


def test_error_unknown_bone(tmp_path, skel, good_lines):
    lines = list(good_lines)
    lines[10] = "tail 1 2 3"
    e = _error(_write(tmp_path, lines), skel)
    assert e.line == 11 and "unknown bone 'tail'" in e.problem


def test_error_missing_bone(tmp_path, skel, good_lines):
    lines = [ln for i, ln in enumerate(good_lines) if not (ln.startswith("rtibia") and i > 40)]
    e = _error(_write(tmp_path, lines), skel)
    assert "missing bone(s) rtibia" in e.problem and e.line == 34


@pytest.mark.parametrize("value, what", [("abc", "non-numeric value 'abc'"), ("nan", "non-finite"),
                                         ("inf", "non-finite"), ("1e999", "non-finite"), ("1.2.3", "non-numeric")])
def test_error_bad_values(tmp_path, skel, good_lines, value, what):
    lines = list(good_lines)
    toks = lines[50].split()
    toks[1] = value
    lines[50] = " ".join(toks)
    e = _error(_write(tmp_path, lines), skel)
    assert e.line == 51 and what in e.problem


def test_error_empty_and_no_frames(tmp_path, skel, good_lines):
    e = _error(_write(tmp_path, ["   "]), skel)
    assert e.line is None and "empty file" in e.problem
    e = _error(_write(tmp_path, good_lines[:3]), skel)
    assert "no frames" in e.problem


def test_error_binary_and_garbage(tmp_path, skel):
    path = tmp_path / "bin.amc"
    path.write_bytes(bytes(range(256)) * 8)
    assert "binary" in _error(path, skel).problem
    e = _error(_write(tmp_path, ["hello world", "1", "root 1 2 3 4 5 6"]), skel)
    assert e.line == 1 and "before the first frame" in e.problem


def test_error_frames_not_contiguous(tmp_path, skel, good_lines):
    lines = list(good_lines)
    lines[3 + 30] = "7"
    e = _error(_write(tmp_path, lines), skel)
    assert e.line == 34 and "frame 7 follows frame 1" in e.problem


def test_asf_errors(tmp_path, cmu):
    text = (cmu / "02" / "02.asf").read_text().splitlines()
    cases = {
        "unknown bone in hierarchy": (lambda t: [ln.replace("lfemur ltibia", "lfemur lshin") for ln in t], "unknown bone 'lshin'"),
        "bad direction": (lambda t: [ln.replace("direction 0.34202 -0.939693 0  ", "direction 0.34202 x 0") for ln in t], "not a number"),
        "bad dof": (lambda t: [ln.replace("dof rx ry rz", "dof rx ry rq", 1) for ln in t], "unknown dof 'rq'"),
    }
    for name, (edit, message) in cases.items():
        path = tmp_path / f"{name.replace(' ', '_')}.asf"
        path.write_text("\n".join(edit(text)))
        with pytest.raises(FormatError) as info:
            smofinder.read_asf(path)
        assert message in info.value.problem, name
        assert info.value.line is not None and str(path) in str(info.value)
    empty = tmp_path / "empty.asf"
    empty.write_text("")
    with pytest.raises(FormatError, match="empty file"):
        smofinder.read_asf(empty)
    with pytest.raises(FormatError, match="cannot read skeleton"):
        smofinder.read_asf(tmp_path / "missing.asf")
