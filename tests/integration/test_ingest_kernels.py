"""The compiled ingest kernels: the one-pass AMC reader, the bone-angle pass
and the segmentation loop give what the plain, line-by-line or numpy
computations give (the AMC values bit for bit, as ``float()``)."""
from __future__ import annotations

import importlib
import random
import warnings

import numpy as np
import pytest

import smofinder
from smofinder.formats import amc as amc_module
from smofinder.formats.amc import _read_lines
from smofinder.core.errors import SkeletonMismatch
from smofinder.feature.angles import plane_angles
from smofinder.kinematics.asf import forward

features_module = importlib.import_module("smofinder.feature.kinds")
angles_module = importlib.import_module("smofinder.feature.angles")
segment_module = importlib.import_module("smofinder.feature.segment")


def _chans(sk):
    return {"root": sk.root_order, **{b.name: b.dof for b in sk.bones if b.dof}}


def _line_reader_only(monkeypatch):
    """Make the fast path the only way: a fall back to the line reader fails the test."""
    def refuse(*args, **kwargs):
        raise AssertionError("read_amc fell back to the line-by-line reader")
    monkeypatch.setattr(amc_module, "_read_lines", refuse)


def test_fast_path_reads_the_shared_files(cmu, hdm05, monkeypatch):
    """Real files (CRLF and LF, Latin-1 headers, e-015 exponents) take the compiled path."""
    _line_reader_only(monkeypatch)
    sk = smofinder.read_asf(cmu / "02" / "02.asf")
    for trial in ("02_01", "02_05"):
        assert smofinder.read_amc(cmu / "02" / f"{trial}.amc", sk).n_frames > 0
    sk = smofinder.read_asf(hdm05 / "asf" / "HDM_bd.asf")
    amc = sorted(hdm05.rglob("HDM_bd_*.amc"))[0]
    assert smofinder.read_amc(amc, sk).n_frames > 0


# Tokens of every kind the number grammar takes, inside and outside the
# parser's exact range (more than 15 significant digits, exponents beyond ±22).
_TOKENS = ["0", "-0", "+0", "0.0", "-0.000", "5.", ".5", "-.5", "+1.5", "007", "-28.0191", "1.02078",
           "-1.6201e-014", "1.43125E-14", "2e+3", "3E2", "1e22", "1e23", "1e-22", "1e-23", "-4.9e-324",
           "1.7976931348623157e308", "123456789012345", "1234567890123456", "0.1234567890123456789",
           "12345678901234567890", "0.000000000000000000001", "9007199254740993", "2.2250738585072014e-308",
           "1" + "0" * 30, "0." + "0" * 30 + "1", "-99999999999999999999.5e-5"]


def _random_token(rng: random.Random) -> str:
    if rng.random() < 0.5:
        return rng.choice(_TOKENS)
    sign = rng.choice(["", "-", "+"])
    whole = "".join(rng.choice("0123456789") for _ in range(rng.randint(0, 9)))
    frac = "".join(rng.choice("0123456789") for _ in range(rng.randint(0 if whole else 1, 12)))
    text = sign + whole + ("." + frac if frac or rng.random() < 0.2 else "")
    if not whole and not frac:
        text += "1"
    if rng.random() < 0.3:
        text += rng.choice("eE") + rng.choice(["", "-", "+"]) + str(rng.randint(0, 40)).zfill(rng.randint(1, 3))
    return text


@pytest.mark.parametrize("seed", range(4))
def test_every_number_as_float_parses_it(cmu, tmp_path, monkeypatch, seed):
    """Values of all forms (many outside the exact range, so more than the
    first batch of hard tokens) read bit for bit as ``float()`` reads them."""
    sk = smofinder.read_asf(cmu / "02" / "02.asf")
    chans = _chans(sk)
    rng = random.Random(seed)
    lines, want = [":FULLY-SPECIFIED", ":DEGREES"], {name: [] for name in chans}
    for t in range(40):
        lines.append(str(t + 1))
        for name, ch in chans.items():
            toks = [_random_token(rng) for _ in ch]
            want[name].append([float(x) for x in toks])
            sep = rng.choice([" ", "  ", "\t", " \t "])
            lines.append(name + sep + sep.join(toks) + rng.choice(["", " ", "\r"]))
    path = tmp_path / "numbers.amc"
    path.write_bytes(("\n".join(lines) + "\n").encode())
    first, slow, _ = _read_lines(path.read_bytes(), chans, str(path))
    _line_reader_only(monkeypatch)
    monkeypatch.setattr(amc_module, "MAX_VALUE", float("inf"))  # the parser, not the reader's ±1e9 bound
    m = smofinder.read_amc(path, sk)
    assert m.first_frame == first == 1 and m.n_frames == 40
    for name in chans:
        np.testing.assert_array_equal(m.values[name], np.array(want[name]))
        np.testing.assert_array_equal(m.values[name], slow[name])
        # bit for bit, -0.0 included
        assert m.values[name].tobytes() == np.array(want[name]).tobytes()


@pytest.mark.parametrize("change", ["frame number 2.0", "frame number skips", "bone order", "value with text",
                                    "one value too many", "trailing bone", "nan", "1e999"])
def test_files_the_fast_path_leaves_to_the_line_reader(cmu, tmp_path, change):
    """A file that does not repeat its first frame's layout exactly reads as
    the line-by-line reader reads it, or fails as it fails."""
    sk = smofinder.read_asf(cmu / "02" / "02.asf")
    lines = (cmu / "02" / "02_01.amc").read_text().splitlines()[: 3 + 30 * 4]
    if change == "frame number 2.0":
        lines[3 + 30] = "2.0"
    elif change == "frame number skips":
        lines[3 + 30] = "5"
    elif change == "bone order":
        lines[3 + 31], lines[3 + 32] = lines[3 + 32], lines[3 + 31]
    elif change == "value with text":
        lines[40] = lines[40] + "x"
    elif change == "one value too many":
        lines[40] = lines[40] + " 1.0"
    elif change == "trailing bone":
        lines.append("lfemur 1 2 3")
    elif change in ("nan", "1e999"):
        toks = lines[50].split()
        lines[50] = " ".join([toks[0], change] + toks[2:])
    path = tmp_path / "changed.amc"
    path.write_text("\n".join(lines) + "\n")
    try:
        first, slow, _ = _read_lines(path.read_bytes(), _chans(sk), str(path))
    except smofinder.FormatError as e:
        with pytest.raises(smofinder.FormatError) as info:
            smofinder.read_amc(path, sk)
        assert (info.value.line, info.value.problem) == (e.line, e.problem)
        return
    m = smofinder.read_amc(path, sk)
    assert m.first_frame == first
    for name, v in slow.items():
        np.testing.assert_array_equal(m.values[name], v)


def test_fast_path_reads_tokens_not_lines(cmu, tmp_path, monkeypatch):
    """As before the one-pass reader: the fast path checks the sequence of
    tokens, so a bone line's values wrapped onto the next line read as if unwrapped."""
    sk = smofinder.read_asf(cmu / "02" / "02.asf")
    lines = (cmu / "02" / "02_01.amc").read_text().splitlines()[: 3 + 30 * 4]
    (tmp_path / "plain.amc").write_text("\n".join(lines) + "\n")
    name, rest = lines[40].split(" ", 1)
    lines[40:41] = [name + " " + rest.rsplit(" ", 1)[0], rest.rsplit(" ", 1)[1]]
    (tmp_path / "wrapped.amc").write_text("\n".join(lines) + "\n")
    plain = smofinder.read_amc(tmp_path / "plain.amc", sk)
    _line_reader_only(monkeypatch)
    wrapped = smofinder.read_amc(tmp_path / "wrapped.amc", sk)
    for bone, v in plain.values.items():
        np.testing.assert_array_equal(wrapped.values[bone], v)


def _reference_angles(sk, motion):
    g, p = forward(sk, motion)
    return features_module.pose_features(sk, features_module.bone_directions(sk, g), p)


def test_bone_angle_pass_equals_forward_kinematics(cmu, hdm05):
    """angles28 from the one-pass kernel equals G, p of forward() then the
    angles (to rounding), for fast-path, line-reader, sliced and edited motions."""
    cases = [(cmu / "02" / "02.asf", cmu / "02" / "02_01.amc"), (cmu / "16" / "16.asf", cmu / "16" / "16_15.amc"),
             (hdm05 / "asf" / "HDM_bd.asf", sorted(hdm05.rglob("HDM_bd_*.amc"))[0])]
    for asf, amc in cases:
        sk = smofinder.read_asf(asf)
        fast = smofinder.read_amc(amc, sk)
        first, values, unit = _read_lines(amc.read_bytes(), _chans(sk), str(amc))
        by_line = smofinder.Motion(str(amc), values, unit or sk.angle_unit, first)
        edited = smofinder.Motion(str(amc), dict(fast.values), fast.angle_unit, fast.first_frame)
        edited.values["root"] = fast.values["root"] + np.array([100.0, 0, -50, 0, 30, 0])
        for m in (fast, by_line, fast.slice(17, 260), edited):
            f = smofinder.features(sk, m, "angles28")
            assert f.shape == (m.n_frames, 28)
            np.testing.assert_allclose(f, _reference_angles(sk, m), rtol=0, atol=1e-11)
        np.testing.assert_array_equal(smofinder.features(sk, by_line, "angles28"), smofinder.features(sk, fast, "angles28"))


def test_bone_angle_tables_follow_replaced_bones(cmu):
    """The per-skeleton tables are cached, and computed again when the bones are replaced."""
    sk = smofinder.read_asf(cmu / "05" / "05.asf")
    m = smofinder.read_amc(cmu / "05" / "05_03.amc", sk).slice(0, 50)
    before = smofinder.features(sk, m, "angles28")
    assert angles_module._direction_tables(sk) is angles_module._direction_tables(sk)
    i = sk.bone_index["lhumerus"]
    b = sk.bones[i]
    sk.bones = list(sk.bones)
    sk.bones[i] = type(b)(b.name, -b.direction, b.length, b.axis, b.axis_order, b.dof, b.line)
    after = smofinder.features(sk, m, "angles28")
    np.testing.assert_allclose(after, _reference_angles(sk, m), atol=1e-11)
    col = sk.feature_bones.index("lhumerus")
    np.testing.assert_allclose(after[:, col], np.pi - before[:, col], atol=1e-9)


def test_degenerate_bone_warns_every_time(cmu):
    sk = smofinder.read_asf(cmu / "05" / "05.asf")
    m = smofinder.read_amc(cmu / "05" / "05_03.amc", sk).slice(0, 10)
    i = sk.bone_index["lhand"]
    b = sk.bones[i]
    sk.bones = list(sk.bones)
    sk.bones[i] = type(b)(b.name, b.direction, 0.0, b.axis, b.axis_order, b.dof, b.line)
    for _ in range(2):
        with pytest.warns(UserWarning, match="lhand"):
            f = smofinder.features(sk, m, "angles28")
        assert np.all(f[:, sk.feature_bones.index("lhand")] == np.pi / 2)


@pytest.mark.parametrize("columns", [1, 5, 8, 28, 93, 128, 200])
def test_segment_kernel_equals_numpy_windows(columns):
    """The compiled loop sums as numpy does: the same landmarks, ties at δ included."""
    rng = np.random.default_rng(columns)
    w = rng.random(columns)
    w /= w.sum()
    for n in (0, 1, 2, 300, 5000):
        f = np.cumsum(rng.normal(0, 0.02, (n, columns)), axis=0)
        for delta in (0.01, 0.05, 0.2):
            frames, spans = smofinder.segment(f, w, delta)
            assert frames.tolist() == segment_module._landmarks_numpy(f, w, delta).tolist()
            assert spans.sum() == n
    # distances exactly at δ start a landmark
    f = np.zeros((6, columns))
    f[2:, 0] = 1.0
    delta = float(smofinder.distance(f[2], f[0], w))
    assert smofinder.segment(f, w, delta)[0].tolist() == [0, 2]


def test_process_motion_reads_the_file_once(cmu, monkeypatch):
    from smofinder.pipeline import worker as index

    calls = []
    real = amc_module.read_text_bytes

    def spy(path, kind, data=None):
        calls.append(data is not None)
        return real(path, kind, data)

    monkeypatch.setattr(amc_module, "read_text_bytes", spy)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rec = index.process_motion(str(cmu / "02" / "02_01.amc"), str(cmu / "02" / "02.asf"), "angles28", 0.1, 120.0)
    assert calls == [True] and rec.n_frames > 0 and rec.spans.sum() == rec.n_frames


def test_parse_numbers_as_float(tmp_path):
    """The BVH rows' parser (whole white-space-separated tokens) shares the
    AMC reader's grammar and values."""
    from smofinder.formats.textfile import parse_numbers

    rng = random.Random(7)
    toks = [_random_token(rng) for _ in range(3000)]
    buf = np.frombuffer((" ".join(toks) + "\n").encode(), dtype=np.uint8)
    ws = buf <= 32
    starts = np.flatnonzero(~ws & np.concatenate(([True], ws[:-1])))
    ends = np.flatnonzero(~ws & np.concatenate((ws[1:], [True]))) + 1
    out = np.empty(len(starts))
    assert parse_numbers(buf, starts, ends, out) == -1
    assert out.tobytes() == np.array([float(t) for t in toks]).tobytes()
    for bad in ["1e", "1e+", "-", ".", "e5", "1.5.3", "1e5.0", "0x10", "1_000", "inf", "--1", "1-"]:
        buf = np.frombuffer(f"1.5 {bad} 2".encode(), dtype=np.uint8)
        assert parse_numbers(buf, np.array([0, 4, 5 + len(bad)]), np.array([3, 4 + len(bad), 6 + len(bad)]),
                             np.empty(3)) == 1, bad


def test_plain_decimals_eight_bytes_at_a_time_are_float():
    """The AMC reader's short path (:func:`plain_decimal`) reads every
    ``[+-]digits[.digits]`` token of up to 7 digits either side of the point
    as ``float()`` does, -0.0 included, and leaves every other token (longer
    runs, exponents, a lone sign or point, one too near the end of the bytes) to
    :func:`scan_number`."""
    import re

    from smofinder.formats.textfile import POW10, TOKEN_OK, plain_decimal

    rng = random.Random(11)
    plain = re.compile(r"[+-]?(\d{0,7})(\.(\d{0,7}))?")
    toks = [_random_token(rng) for _ in range(3000)] + ["9999999.9999999", "12345678", "1.12345678", "-", ".",
                                                          "+.", "-0.", "0000000.0000000", "7", "-.1234567"]
    taken = 0
    for tok in toks:
        for tail in (" " * 20, "\n", ""):  # room for both words, or too near the end
            buf = np.frombuffer((tok + tail).encode(), dtype=np.uint8)
            status, value, end = plain_decimal(buf, 0, POW10)
            m = plain.fullmatch(tok)
            expect = m is not None and (m.group(1) or m.group(3)) and len(buf) >= 17
            assert (status == TOKEN_OK) == bool(expect), (tok, tail)
            if status == TOKEN_OK:
                assert end == len(tok) and np.float64(value).tobytes() == np.float64(float(tok)).tobytes(), tok
                taken += 1
    assert taken > 1000


def test_hips_on_the_root_are_refused_not_nan(cmu):
    """Hip joints of zero length leave no body plane: the compiled pass gives NaN angles (as the
    numpy formulas do), and features() refuses them in one line (issue 33), not an exception
    from the compiled pass."""
    sk = smofinder.read_asf(cmu / "05" / "05.asf")
    m = smofinder.read_amc(cmu / "05" / "05_03.amc", sk).slice(0, 5)
    sk.bones = [type(b)(b.name, b.direction, 0.0 if b.name in ("lhipjoint", "rhipjoint") else b.length,
                        b.axis, b.axis_order, b.dof, b.line) for b in sk.bones]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert np.isnan(plane_angles(sk, m)[0]).all() and np.isnan(_reference_angles(sk, m)).all()
        with pytest.raises(SkeletonMismatch, match="lhipjoint has zero length"):
            smofinder.features(sk, m, "angles28")
