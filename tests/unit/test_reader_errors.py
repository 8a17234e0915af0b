"""Nothing one bad file can break: every reader problem is a FormatError that
names the file and the line, one bad file never stops a run over a folder,
and a file whose features are not finite is refused, not indexed.

Synthetic files only (tests/unit/synth.py), no shared data."""
from __future__ import annotations

import math
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

import smofinder
from smofinder.motions import load
from smofinder.core.errors import FormatError, SkeletonMismatch
from smofinder.formats.amc import read_amc
from smofinder.formats.asf import read_asf
from smofinder.formats.bvh import read_bvh_header
from smofinder.formats.textfile import POW10, TOKEN_BAD, is_number, scan_number
from smofinder.pipeline.worker import process_motion, process_safely
from tests.unit import synth

DIGITS_5000 = "1" * 5000


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


def _line_of(text: str, needle: str) -> int:
    """The 1-based line of the first line holding ``needle``."""
    return next(no for no, line in enumerate(text.splitlines(), 1) if needle in line)


def _refused(call, path: Path, line: int | None, *words: str) -> FormatError:
    with pytest.raises(FormatError) as info:
        call()
    e = info.value
    assert e.path == str(path) and str(path) in str(e)
    assert e.line == line, str(e)
    for w in words:
        assert w in e.problem, str(e)
    assert len(str(e)) < 400, "the message shows the bad token, not all of it"
    return e


# ------------------------------------------------------------------------------------------ the number rule

def test_is_number_is_the_compiled_parsers_grammar():
    """One rule for what a number is: ``[+-]digits[.digits][(e|E)[+-]digits]``,
    ASCII digits only; the Python helper and the compiled scanner agree."""
    good = ["0", "1", "-1", "+1", "1.", ".5", "-.5", "1.5e3", "1E-3", "1.e5", "007", "1e-320", "1e999", DIGITS_5000]
    bad = ["", "-", "+", ".", "e5", ".e5", "1e", "1e+", "1.5.3", "1e5.0", "0x10", "1_0", "1_000", "nan", "inf",
           "-inf", "infinity", "²", "³", "1²", "¹", "١٢", "１", "--1", "1-", " 1", "1 ", "1,5", "1\xa0"]
    for token in good:
        assert is_number(token) and is_number(token.encode("latin-1")), token
        status, _, end = scan_number(np.frombuffer(token.encode(), dtype=np.uint8), 0, POW10)
        assert status != TOKEN_BAD and end == len(token), token
    for token in bad:
        assert not is_number(token), token
        data = token.encode("utf-8")
        if data and all(b > 32 for b in data):
            status, _, end = scan_number(np.frombuffer(data, dtype=np.uint8), 0, POW10)
            assert status == TOKEN_BAD, token


def test_is_number_agrees_with_the_compiled_scanner_on_random_tokens():
    rng = np.random.default_rng(11)
    alphabet = list("0123456789+-.eE_x") + ["²", "\xa0"]
    for _ in range(5000):
        token = "".join(rng.choice(alphabet, size=rng.integers(1, 7)))
        data = np.frombuffer(token.encode("latin-1"), dtype=np.uint8)
        status, _, end = scan_number(data, 0, POW10)
        assert is_number(token) == (status != TOKEN_BAD and end == len(data)), token


# -------------------------------------------------------------------------------------------- 1. Frame Time

@pytest.mark.parametrize("frame_time", ["1e-320", "1e-300", "1e-6", "5e-324"])
def test_absurd_frame_time_is_refused_with_its_line(tmp_path, frame_time):
    text = synth.bvh_text("walk", 10, 1).replace("Frame Time: 0.0083333", f"Frame Time: {frame_time}")
    path = tmp_path / "fast.bvh"
    path.write_text(text)
    line = _line_of(text, "Frame Time")
    _refused(lambda: load.read_bvh(path), path, line, "Frame Time")
    _refused(lambda: read_bvh_header(path), path, line, "Frame Time")
    sk, m = load.read_bvh(path, fps=120.0)  # a rate given replaces the header's
    assert m.fps == 120.0 and m.n_frames == 10


def test_frame_time_of_100_khz_is_taken(tmp_path):
    path = tmp_path / "ok.bvh"
    path.write_text(synth.bvh_text("walk", 10, 1).replace("Frame Time: 0.0083333", "Frame Time: 0.00001"))
    assert load.read_bvh(path)[1].fps == 100000.0


# ------------------------------------------------------------- 2. one bad BVH header does not stop a run

def _bad_headers() -> dict[str, tuple[str, str]]:
    """name -> (the bad BVH text, the text of the line the error must name)."""
    good = synth.bvh_text("walk", 12, 3)
    return {
        "channels superscript": (good.replace("CHANNELS 3", "CHANNELS ³", 1), "CHANNELS ³"),
        "frames superscript": (good.replace("Frames: 12", "Frames: 1²"), "Frames:"),
        "frames 5000 digits": (good.replace("Frames: 12", f"Frames: {DIGITS_5000}"), "Frames:"),
        "channels 5000 digits": (good.replace("CHANNELS 3", f"CHANNELS {DIGITS_5000}", 1), "CHANNELS 1111"),
        "frame time 1e-320": (good.replace("Frame Time: 0.0083333", "Frame Time: 1e-320"), "Frame Time"),
    }


@pytest.mark.parametrize("case", list(_bad_headers()))
def test_motion_fps_never_raises_for_a_bad_header(tmp_path, case):
    text, needle = _bad_headers()[case]
    path = tmp_path / "bad.bvh"
    path.write_bytes(text.encode("latin-1"))
    assert math.isnan(load.motion_fps(path, 120.0))
    _refused(lambda: read_bvh_header(path), path, _line_of(text, needle))
    _refused(lambda: load.read_bvh(path), path, _line_of(text, needle))


@pytest.mark.parametrize("case", list(_bad_headers()))
def test_one_bad_bvh_header_does_not_stop_an_index(tmp_path, case):
    text, needle = _bad_headers()[case]
    lib = tmp_path / "lib"
    synth.write_asf(lib / "01" / "01.asf")
    synth.write_amc(lib / "01" / "01_01.amc", "walk", 60, 5)
    bad = lib / "02" / "02_01.bvh"
    bad.parent.mkdir(parents=True)
    bad.write_bytes(text.encode("latin-1"))
    report = smofinder.build_index(lib, tmp_path / "shards", jobs=1)
    assert report.motions == 1
    assert len(report.failures) == 1, report.failures
    assert report.failures[0].startswith(f"{bad.resolve()}:{_line_of(text, needle)}: "), report.failures


def test_index_command_reports_the_bad_bvh_and_exits_1(tmp_path):
    from click.testing import CliRunner

    from smofinder.cli import main

    text, needle = _bad_headers()["frame time 1e-320"]
    lib = tmp_path / "lib"
    synth.write_asf(lib / "01" / "01.asf")
    synth.write_amc(lib / "01" / "01_01.amc", "walk", 60, 5)
    (lib / "02_01.bvh").write_text(text)
    result = CliRunner().invoke(main, ["index", str(lib), "--shards", str(tmp_path / "shards"), "--jobs", "1"])
    assert result.exit_code == 1, result.output
    assert "indexed 1 motions" in result.output
    assert f"{(lib / '02_01.bvh').resolve()}:{_line_of(text, needle)}: Frame Time" in result.output


# ------------------------------------------------------------------------- 3. features that are not finite

def _asf_with(tmp_path: Path, old: str, new: str) -> tuple[Path, Path]:
    text = synth.asf_text()
    assert old in text
    asf = tmp_path / "01.asf"
    asf.write_text(text.replace(old, new, 1))
    amc = synth.write_amc(tmp_path / "01_01.amc", "walk", 30, 2)
    return asf, amc


def test_zero_length_hip_is_a_clear_error(tmp_path):
    asf, amc = _asf_with(tmp_path, "length 2.47672", "length 0")
    with pytest.raises(SkeletonMismatch) as info:
        process_motion(str(amc), str(asf), "angles28", 0.1, 120.0)
    assert str(asf) in str(info.value) and "lhipjoint has zero length" in str(info.value)
    record, error = process_safely(str(amc), str(asf), "angles28", 0.1, 120.0)
    assert record is None and "lhipjoint has zero length: the body plane is undefined" in error


@pytest.mark.parametrize("direction", ["1e308 1e308 1e308", "1.7e308 -0.713158 0.296208"])
def test_overflowing_hip_direction_is_a_clear_error(tmp_path, direction):
    asf, amc = _asf_with(tmp_path, "direction 0.635348 -0.713158 0.296208", f"direction {direction}")
    _refused(lambda: read_asf(asf), asf, _line_of(asf.read_text(), direction), "lhipjoint", "too large")
    record, error = process_safely(str(amc), str(asf), "angles28", 0.1, 120.0)
    assert record is None and error.startswith(f"{asf}:")


def test_collinear_hips_are_a_clear_error(tmp_path):
    """Hips in line with the root: no body plane, though no bone is degenerate."""
    asf, amc = _asf_with(tmp_path, "direction -0.615332 -0.727972 0.302361", "direction 0.635348 -0.713158 0.296208")
    record, error = process_safely(str(amc), str(asf), "angles28", 0.1, 120.0)
    assert record is None and str(asf) in error and "body plane is undefined" in error


def test_bvh_whose_features_overflow_is_refused(tmp_path):
    """An OFFSET of 1e308 overflows the rest pose; a root position of 1e300
    (beyond the reader's ±1e9) is refused naming its line and channel: either way no NaN features."""
    text = synth.bvh_text("walk", 20, 1)
    offset = tmp_path / "offset.bvh"
    offset.write_text(text.replace("\tOFFSET 0.000000 0.000000 0.000000", "\tOFFSET 1e308 1e308 1e308", 1))
    record, error = process_safely(str(offset), str(offset), "angles28", 0.1, 120.0)
    assert record is None and error.startswith(f"{offset}:"), error

    rows_at = _line_of(text, "Frame Time") + 1
    lines = text.splitlines()
    for i in range(rows_at, len(lines)):
        lines[i] = "1e300 1e300 1e300 " + lines[i].split(" ", 3)[3]
    far = tmp_path / "far.bvh"
    far.write_text("\n".join(lines) + "\n")
    _refused(lambda: load.read_bvh(far), far, rows_at + 1, "Xposition of 'Hips' in frame row 2 is 1e+300")
    with pytest.raises(FormatError, match="beyond"):  # ... and is not indexed
        process_motion(str(far), str(far), "angles28", 0.1, 120.0)


def test_bvh_with_zero_length_hips_is_refused(tmp_path):
    text = synth.bvh_text("walk", 20, 1)
    # LeftUpLeg's OFFSET is the lhipjoint bone: zero it
    hip = re.search(r"JOINT LeftUpLeg\n\t+\{\n\t+OFFSET [^\n]+", text).group()
    path = tmp_path / "hips.bvh"
    path.write_text(text.replace(hip, re.sub(r"OFFSET .*", "OFFSET 0 0 0", hip)))
    record, error = process_safely(str(path), str(path), "angles28", 0.1, 120.0)
    assert record is None and str(path) in error and "zero length" in error


# --------------------------------------------------------------------------------------- 4. BVH no frames

def test_bvh_with_no_frames_is_refused(tmp_path):
    text = synth.bvh_text("walk", 5, 1)
    head = text.split("Frames: 5")[0]
    for name, body in {"no rows": "Frames: 0\nFrame Time: 0.0083333\n",
                       "rows beyond": text[len(head):].replace("Frames: 5", "Frames: 0")}.items():
        path = tmp_path / f"{name.replace(' ', '_')}.bvh"
        path.write_text(head + body)
        _refused(lambda: load.read_bvh(path), path, _line_of(head + body, "Frames:"), "no frames")


# ------------------------------------------------------------- 5. digits are ASCII digits, numbers are numbers

def _amc_case(tmp_path: Path, edit) -> tuple[Path, Path, int]:
    """An AMC file edited by ``edit(lines) -> line index``; (asf, amc, 1-based line)."""
    asf = synth.write_asf(tmp_path / "01.asf")
    lines = synth.amc_text("walk", 8, 4).splitlines()
    at = edit(lines)
    amc = tmp_path / "01_01.amc"
    amc.write_bytes(("\n".join(lines) + "\n").encode("latin-1"))
    return asf, amc, at + 1


def _frame_line(number: str, frame: int = 2):
    def edit(lines):
        at = lines.index(str(frame))
        lines[at] = number
        return at
    return edit


def _value(token: str, bone: str = "lfemur", nth: int = 3, column: int = 1):
    def edit(lines):
        at = [i for i, ln in enumerate(lines) if ln.startswith(bone + " ")][nth - 1]
        toks = lines[at].split()
        toks[column] = token
        lines[at] = " ".join(toks)
        return at
    return edit


@pytest.mark.parametrize("edit, words", [
    # str.isdigit() takes it; int() does not
    pytest.param(_frame_line("²"), (), id='frame-superscript'),
    pytest.param(_frame_line("2²"), (), id='frame-2-superscript'),
    # int() refuses over 4,300 digits
    pytest.param(_frame_line(DIGITS_5000), ("frame number",), id='frame-5000-digits'),
    # the first frame (the fast path's int())
    pytest.param(_frame_line(DIGITS_5000, frame=1), ("frame number",), id='first-frame-5000-digits'),
    pytest.param(_frame_line("1_0", frame=1), (), id='first-frame-underscore'),
    # float() takes underscores
    pytest.param(_value("1_0"), ("non-numeric",), id='value-underscore'),
    pytest.param(_value("1_0", bone="root", nth=1), ("non-numeric",), id='root-value-underscore'),
    pytest.param(_value("²"), ("non-numeric",), id='value-superscript'),
    pytest.param(_value("0x10"), ("non-numeric",), id='value-hex'),
    pytest.param(_value(DIGITS_5000), ("non-finite",), id='value-5000-digits'),
    pytest.param(_value("nan"), ("non-finite",), id='value-nan'),
])
def test_amc_numbers_are_ascii_decimal(tmp_path, edit, words):
    asf, amc, line = _amc_case(tmp_path, edit)
    sk = read_asf(asf)
    _refused(lambda: read_amc(amc, sk), amc, line, *words)


@pytest.mark.parametrize("old, new", [
    ("length 2.47672", "length 2_4"),
    ("length 2.47672", "length 2²"),
    ("length 2.47672", "length ²"),
    ("length 2.47672", "length 0x10"),
    ("length 2.47672", f"length {DIGITS_5000}"),
    ("direction 0.635348 -0.713158 0.296208", "direction 0.635348 -0.713158 1_0"),
    ("position 0 0 0", "position 0 0 1_0"),
    ("axis 0 0 20  XYZ", "axis 0 0 2_0  XYZ"),
    ("length 0.45", "length 4_5"),
])
def test_asf_numbers_are_ascii_decimal(tmp_path, old, new):
    text = synth.asf_text()
    assert old in text
    path = tmp_path / "01.asf"
    path.write_bytes(text.replace(old, new, 1).encode("latin-1"))
    _refused(lambda: read_asf(path), path, _line_of(text, old))


def _bvh_row_value(token: str):
    def edit(text):
        lines = text.splitlines()
        at = _line_of(text, "Frame Time") + 2  # 0-based index of row 3
        toks = lines[at].split()
        toks[4] = token
        lines[at] = " ".join(toks)
        return "\n".join(lines) + "\n", at + 1
    return edit


def _bvh_replace(old: str, new: str):
    def edit(text):
        assert old in text
        return text.replace(old, new, 1), _line_of(text, old)
    return edit


@pytest.mark.parametrize("edit, words", [
    pytest.param(_bvh_row_value("1_0"), ("non-numeric",), id='row-underscore'),
    pytest.param(_bvh_row_value("²"), ("non-numeric",), id='row-superscript'),
    pytest.param(_bvh_row_value("0x10"), ("non-numeric",), id='row-hex'),
    pytest.param(_bvh_row_value(DIGITS_5000), ("non-finite",), id='row-5000-digits'),
    pytest.param(_bvh_replace("OFFSET 0.000000", "OFFSET 1_0"), ("OFFSET",), id='offset-underscore'),
    pytest.param(_bvh_replace("OFFSET 0.000000", "OFFSET ²"), ("OFFSET",), id='offset-superscript'),
    pytest.param(_bvh_replace("Frame Time: 0.0083333", "Frame Time: 0.008_3"), ("Frame Time",), id='frame-time-underscore'),
    pytest.param(_bvh_replace("Frame Time: 0.0083333", "Frame Time: ²"), ("Frame Time",), id='frame-time-superscript'),
    pytest.param(_bvh_replace("Frames: 6", "Frames: ²"), ("Frames",), id='frames-superscript'),
    pytest.param(_bvh_replace("Frames: 6", "Frames: 6²"), ("Frames",), id='frames-6-superscript'),
    pytest.param(_bvh_replace("Frames: 6", "Frames: 0_6"), ("Frames",), id='frames-underscore'),
    pytest.param(_bvh_replace("CHANNELS 3", "CHANNELS ³"), ("CHANNELS",), id='channels-superscript'),
    pytest.param(_bvh_replace("CHANNELS 6", f"CHANNELS {DIGITS_5000}"), ("CHANNELS",), id='channels-5000-digits'),
])
def test_bvh_numbers_are_ascii_decimal(tmp_path, edit, words):
    text, line = edit(synth.bvh_text("walk", 6, 1))
    path = tmp_path / "a.bvh"
    path.write_bytes(text.encode("latin-1"))
    _refused(lambda: load.read_bvh(path), path, line, *words)


# ------------------------------------------------------------------------------------ found on the way

def test_bvh_without_channels_is_a_format_error(tmp_path):
    """No channels at all: the rows hold nothing (numpy's reshape(-1, 0) raised a bare ValueError)."""
    text = "HIERARCHY\nROOT A\n{\n OFFSET 0 0 0\n CHANNELS 0\n}\nMOTION\nFrames: 2\nFrame Time: 0.5\n\n"
    path = tmp_path / "empty.bvh"
    path.write_text(text)
    _refused(lambda: load.read_bvh(path), path, 8, "holds only 0 row(s)")


@pytest.mark.parametrize("char", ["\x0c", "\x1c", "\x85"])
def test_line_numbers_count_line_ends_only(tmp_path, char):
    """A form feed, \\x1c or \\x85 in a line does not end it (str.splitlines() says it does)."""
    asf_text = synth.asf_text().replace(":name synthetic", f":name synthetic{char}x", 1)
    asf = tmp_path / "01.asf"
    asf.write_bytes(asf_text.replace("length 2.47672", "length 2_4", 1).encode("latin-1"))
    _refused(lambda: read_asf(asf), asf, _line_of(synth.asf_text(), "length 2.47672"))
    bvh_text = synth.bvh_text("walk", 6, 1).replace("ROOT Hips", f"ROOT Hips{char}", 1)
    bvh = tmp_path / "a.bvh"
    bvh.write_bytes(bvh_text.replace("CHANNELS 3", "CHANNELS ³", 1).encode("latin-1"))
    _refused(lambda: load.read_bvh(bvh), bvh, _line_of(synth.bvh_text("walk", 6, 1), "CHANNELS 3"))
