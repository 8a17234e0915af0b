"""Fuzzing the readers: small real files, mutated at random (seeded), read.

Every case either reads — then its features are finite (or the ingest
worker's check refuses them with the file's error) and a BVH motion has the
rows its ``Frames:`` says, less a dropped T-pose row — or is refused by a
``ValueError`` (a :class:`FormatError` for the readers) whose message names
the file, a FormatError with a line number within the file or ``None``.
Nothing else (OverflowError, IndexError, UnicodeError, RecursionError …),
and no case takes more than :data:`CASE_SECONDS`.

The sources: an ASF and the first 60 frames of an AMC of the packaged demo
library, and BVH files of tests/unit/synth.py (with and without a T-pose
row; the small ``other/bvhio/example.bvh`` of the shared set too, when it
is unpacked).  ``SMOFINDER_FUZZ_CASES`` (default 300) sets the cases per
reader, ``SMOFINDER_FUZZ_SEED`` the seed; ``SMOFINDER_FUZZ_REPORT=file``
writes the counts (cases, accepted, refused by kind of message) as JSON.
A failing case is named ``reader#number``; ``SMOFINDER_FUZZ_ONLY=reader#number``
runs that one alone.
"""
from __future__ import annotations

import json
import os
import random
import re
import time
import warnings
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

import smofinder
from smofinder.motions import load
from smofinder.demo import unpack_demo_library
from smofinder.core.errors import FormatError
from smofinder.feature.kinds import checked_features
from smofinder.formats.amc import read_amc
from smofinder.formats.asf import read_asf
from tests.unit import synth

CASES = int(os.environ.get("SMOFINDER_FUZZ_CASES", "300"))
SEED = int(os.environ.get("SMOFINDER_FUZZ_SEED", "20240611"))
ONLY = os.environ.get("SMOFINDER_FUZZ_ONLY", "")
REPORT = os.environ.get("SMOFINDER_FUZZ_REPORT", "")
CASE_SECONDS = 5.0
AMC_FRAMES = 60
SHARED_BVH = Path(__file__).resolve().parents[2] / "data" / "bvh" / "other" / "bvhio" / "example.bvh"

#: What a number of a file is replaced by.
ODD_TOKENS = ("nan", "inf", "-inf", "1e999", "1e-320", "²", "³", "1_0", "0x10", "1" * 5000, "", "-", ".", "e5",
              "1e", "+", "1.2.3", "٣", "0", "-0", "1e308", "-1e308", "99999999999999999999", "\xa0", "\x00")
_NUMBER = re.compile(rb"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


# ------------------------------------------------------------------------------------------------ mutations

def _flip(rng: random.Random, data: bytes) -> bytes:
    at = rng.randrange(len(data))
    byte = data[at] ^ (1 << rng.randrange(8)) if rng.random() < 0.5 else rng.randrange(256)
    return data[:at] + bytes([byte]) + data[at + 1:]


def _insert(rng: random.Random, data: bytes) -> bytes:
    at = rng.randrange(len(data) + 1)
    return data[:at] + bytes(rng.randrange(256) for _ in range(rng.randint(1, 4))) + data[at:]


def _delete(rng: random.Random, data: bytes) -> bytes:
    at = rng.randrange(len(data))
    return data[:at] + data[at + rng.randint(1, 16):]


def _truncate(rng: random.Random, data: bytes) -> bytes:
    return data[:rng.randrange(len(data))]


def _lines(data: bytes) -> list[bytes]:
    return data.split(b"\n")


def _duplicate_line(rng: random.Random, data: bytes) -> bytes:
    lines = _lines(data)
    at = rng.randrange(len(lines))
    lines.insert(at, lines[at])
    return b"\n".join(lines)


def _swap_lines(rng: random.Random, data: bytes) -> bytes:
    lines = _lines(data)
    i, j = rng.randrange(len(lines)), rng.randrange(len(lines))
    lines[i], lines[j] = lines[j], lines[i]
    return b"\n".join(lines)


def _odd_number(rng: random.Random, data: bytes) -> bytes:
    numbers = list(_NUMBER.finditer(data[:200_000]))
    if not numbers:
        return _flip(rng, data)
    m = rng.choice(numbers)
    return data[:m.start()] + rng.choice(ODD_TOKENS).encode("utf-8") + data[m.end():]


def _line_ends(rng: random.Random, data: bytes) -> bytes:
    data = data.replace(b"\r\n", b"\n")
    end = rng.choice((b"\r\n", b"\r", b"mixed"))
    if end != b"mixed":
        return data.replace(b"\n", end)
    return b"".join(line + rng.choice((b"\n", b"\r\n", b"\r")) for line in _lines(data))


MUTATIONS = (_flip, _insert, _delete, _truncate, _duplicate_line, _swap_lines, _odd_number, _line_ends)
#: How often each is drawn: flips and odd numbers most (they reach the numbers), truncation least.
WEIGHTS = (4, 2, 2, 1, 2, 2, 5, 1)

# Mutations that keep the file's meaning: its values must read exactly as before.
_DECIMAL = re.compile(rb"(?<![\w.+-])([-+]?)(\d*)\.(\d*)(?![\w.+-])")


def _respell(rng: random.Random, data: bytes) -> bytes:
    """A number with a decimal point (a value: counts and frame numbers have none)
    written another way with the same value: ``1.5`` as ``1.50``, ``+1.5``,
    ``01.5``, ``15e-1``, ``0.15E1``, ``1.5e0``, or with 20 more zeros."""
    numbers = list(_DECIMAL.finditer(data[:200_000]))
    numbers = [m for m in numbers if m.group(2) or m.group(3)]
    if not numbers:
        return data
    m = rng.choice(numbers)
    sign, whole, frac = m.groups()
    spellings = [sign + whole + b"." + frac + b"0", (sign or b"+") + whole + b"." + frac, sign + b"0" + whole + b"." + frac,
                 sign + whole + frac + b"e-%d" % len(frac), sign + b"0." + whole + frac + b"E%d" % len(whole),
                 sign + whole + b"." + frac + b"e0", sign + whole + b"." + frac + b"0" * 20,
                 sign + b"0" * 20 + whole + frac + b"e-%d" % len(frac)]
    return data[:m.start()] + rng.choice(spellings) + data[m.end():]


def _whitespace(rng: random.Random, data: bytes) -> bytes:
    """Spaces or tabs after a space, tab or line end, or a blank line after a line end."""
    places = [i + 1 for i in range(min(len(data), 200_000)) if data[i] in b" \t\n"]
    if not places:
        return data
    at = rng.choice(places)
    add = b"\n" if data[at - 1] == 10 and rng.random() < 0.3 else rng.choice((b" ", b"\t", b"  \t"))
    return data[:at] + add + data[at:]


def _all_line_ends(rng: random.Random, data: bytes) -> bytes:
    return data.replace(b"\r\n", b"\n").replace(b"\n", rng.choice((b"\r\n", b"\r")))


SAME = (_respell, _whitespace, _all_line_ends)
SAME_WEIGHTS = (6, 3, 1)
#: The share of cases whose mutations keep the values.
SAME_SHARE = 0.15


def mutate(rng: random.Random, data: bytes) -> tuple[bytes, bool]:
    """The mutated bytes, and whether they mean what ``data`` did."""
    same = rng.random() < SAME_SHARE
    kinds, weights = (SAME, SAME_WEIGHTS) if same else (MUTATIONS, WEIGHTS)
    for _ in range(rng.choice((1, 1, 1, 2, 3))):
        if not data:
            break
        data = rng.choices(kinds, weights)[0](rng, data)
    return data, same


# ------------------------------------------------------------------------------------------------ the sources

@pytest.fixture(scope="module")
def sources(tmp_path_factory) -> dict:
    library = unpack_demo_library(tmp_path_factory.mktemp("fuzz-demo"))
    asf = library / "16" / "16.asf"
    amc = (library / "16" / "16_01.amc").read_bytes()
    amc = amc[:re.search(rb"(?m)^%d\s*$" % (AMC_FRAMES + 1), amc).start()]
    bvhs = [synth.bvh_text("walk", 40, 7, tpose=True).encode(), synth.bvh_text("run", 40, 8).encode()]
    if SHARED_BVH.is_file():
        bvhs.append(SHARED_BVH.read_bytes())
    src = {"asf": asf.read_bytes(), "skeleton": read_asf(asf), "amc": amc, "bvh": bvhs}
    folder = tmp_path_factory.mktemp("fuzz-warm-up")
    with warnings.catch_warnings():  # compile (or load) the compiled code once, outside the cases' time
        warnings.simplefilter("ignore")
        (folder / "a.amc").write_bytes(amc)
        motion = read_amc(folder / "a.amc", src["skeleton"])
        checked_features(src["skeleton"], motion)
        src["values"] = {"asf": {src["asf"]: _asf_values(src["skeleton"])}, "amc": {amc: _amc_values(motion)},
                         "bvh": {}}
        for k, data in enumerate(bvhs):
            (folder / f"{k}.bvh").write_bytes(data)
            sk, motion = load.read_bvh(folder / f"{k}.bvh")
            src["values"]["bvh"][data] = _bvh_values(sk, motion)
        checked_features(*load.read_bvh(folder / "0.bvh"))
    return src


# The numbers a file's reading holds, to compare a file that means the same with its source.

def _asf_values(sk) -> bytes:
    return b"".join(np.concatenate([b.direction, [b.length], b.axis]).tobytes() for b in sk.bones) + \
        np.concatenate([sk.root_position, sk.root_orientation, [sk.length_unit]]).tobytes()


def _amc_values(motion) -> bytes:
    return b"".join(np.ascontiguousarray(motion.values[k]).tobytes() for k in sorted(motion.values))


def _bvh_values(sk, motion) -> bytes:
    return motion.values.tobytes() + b"".join(j.offset.tobytes() for j in sk.joints) + repr(motion.fps).encode()


# ------------------------------------------------------------------------------------------------ one case

class CaseFailure(AssertionError):
    pass


def _check_refusal(e: Exception, files: dict[Path, bytes]) -> str:
    """The kind of a refusal (its message with the file, numbers and quoted
    parts taken out), or :class:`CaseFailure` if it is not a proper one."""
    message = str(e)
    if not isinstance(e, ValueError):
        raise CaseFailure(f"{type(e).__name__} is not a ValueError: {message[:300]}") from e
    named = [p for p in files if str(p) in message]
    if not named:
        raise CaseFailure(f"{type(e).__name__} does not name the file: {message[:300]}") from e
    if isinstance(e, FormatError):
        if e.line is not None:
            n_lines = len(files[Path(e.path)].splitlines()) if Path(e.path) in files else None
            if not isinstance(e.line, int) or e.line < 1 or (n_lines is not None and e.line > n_lines + 1):
                raise CaseFailure(f"line {e.line!r} is not a line of the file: {message[:300]}") from e
        message = e.problem
    else:
        for p in named:
            message = message.replace(str(p), "FILE")
    kind = re.sub(r"'[^']*'|\"[^\"]*\"|\([^)]*\)", "…", message)
    kind = re.sub(r"[-+]?\d[\d.e+-]*", "N", kind)
    return f"{type(e).__name__}: {kind[:90]}"


def _features_ok(sk, motion, files: dict[Path, bytes]) -> str:
    """``"accepted"`` if the features are finite; else the worker's check must refuse them."""
    try:
        f = smofinder.features(sk, motion, "angles28")
    except Exception as e:
        return "features " + _check_refusal(e, files)
    if np.isfinite(f).all():
        return "accepted"
    try:
        checked_features(sk, motion)
    except Exception as e:
        return "not finite, refused " + _check_refusal(e, files)
    raise CaseFailure("features are not finite, and checked_features does not refuse them")


def _run_asf(path: Path, data: bytes, src: dict) -> tuple[str, bytes]:
    sk = read_asf(path)
    amc = path.with_name("good.amc")
    if not amc.exists():
        amc.write_bytes(src["amc"])
    files = {path: data, amc: src["amc"]}
    try:
        motion = read_amc(amc, sk)
    except Exception as e:
        return "read, its AMC " + _check_refusal(e, files), _asf_values(sk)
    return _features_ok(sk, motion, files), _asf_values(sk)


def _run_amc(path: Path, data: bytes, src: dict) -> tuple[str, bytes]:
    motion = read_amc(path, src["skeleton"])
    return _features_ok(src["skeleton"], motion, {path: data}), _amc_values(motion)


_FRAMES = re.compile(rb"(?i)frames\s*:?[ \t]*([0-9]+)")


def _run_bvh(path: Path, data: bytes, src: dict) -> tuple[str, bytes]:
    sk, motion = load.read_bvh(path)
    body = re.sub(rb"\r\n?", b"\n", data)  # lines end at LF, CRLF or a lone CR, mixed, as the reader takes them
    at = re.search(rb"(?im)^[ \t]*MOTION\b", body)
    frames = _FRAMES.search(body, at.end())
    if frames is None:
        raise CaseFailure("read, but no Frames: line found")
    want = int(frames.group(1)) - motion.tpose_dropped
    if motion.n_frames != want or motion.values.shape != (want, sk.n_channels):
        raise CaseFailure(f"{motion.n_frames} frames ({motion.values.shape}) read, Frames: says {want} "
                          f"(T-pose dropped: {motion.tpose_dropped})")
    if motion.first_frame != 1 + motion.tpose_dropped or not np.isfinite(motion.values).all():
        raise CaseFailure("first frame or values wrong")
    return _features_ok(sk, motion, {path: data}), _bvh_values(sk, motion)


READERS = {"asf": (_run_asf, ".asf"), "amc": (_run_amc, ".amc"), "bvh": (_run_bvh, ".bvh")}


def run_case(reader: str, number: int, src: dict, folder: Path) -> str:
    """Case ``number`` of ``reader``: its outcome's kind, or :class:`CaseFailure`."""
    rng = random.Random(f"{SEED}:{reader}:{number}")
    run, suffix = READERS[reader]
    original = rng.choice(src["bvh"]) if reader == "bvh" else src[reader]
    data, same = mutate(rng, original)
    path = folder / f"case{suffix}"
    path.write_bytes(data)
    t0 = time.perf_counter()
    values = None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            try:
                outcome, values = run(path, data, src)
            except CaseFailure:
                raise
            except Exception as e:
                outcome = "refused " + _check_refusal(e, {path: data})
    finally:
        seconds = time.perf_counter() - t0
    if seconds > CASE_SECONDS:
        raise CaseFailure(f"took {seconds:.1f} s")
    if same:  # written another way: it reads, to the same numbers
        if values is None:
            raise CaseFailure(f"a file that means what its source does is refused: {outcome}")
        if values != src["values"][reader][original]:
            raise CaseFailure("a file that means what its source does reads to other numbers")
        return "same values, " + outcome
    return outcome


@pytest.mark.slow  # make test (not test-fast): seconds of work
@pytest.mark.parametrize("reader", list(READERS))
def test_fuzz(reader, sources, tmp_path):
    cases = range(CASES)
    if ONLY:
        name, _, number = ONLY.partition("#")
        if name != reader:
            pytest.skip(f"SMOFINDER_FUZZ_ONLY={ONLY}")
        cases = [int(number)]
    outcomes: Counter[str] = Counter()
    failures = []
    t0 = time.perf_counter()
    for number in cases:
        try:
            outcomes[run_case(reader, number, sources, tmp_path)] += 1
        except CaseFailure as e:
            failures.append(f"{reader}#{number}: {e}")
    seconds = time.perf_counter() - t0
    accepted = sum(n for k, n in outcomes.items() if k.endswith("accepted"))
    if REPORT:
        path = Path(REPORT)
        report = json.loads(path.read_text()) if path.exists() else {}
        report[reader] = {"seed": SEED, "cases": len(cases), "accepted": accepted, "seconds": round(seconds, 1),
                          "failures": failures, "outcomes": dict(outcomes.most_common())}
        path.write_text(json.dumps(report, indent=1, ensure_ascii=False))
    assert not failures, f"{len(failures)} of {len(cases)} cases failed:\n" + "\n".join(failures[:20])
    assert accepted > 0 or len(cases) < 50, "no case read: the mutations are too rough to test the happy path"
