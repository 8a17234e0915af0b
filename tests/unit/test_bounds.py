"""Issue 33: nothing outside a motion file's folder is read, nothing hangs,
nothing grows without bound, and every bad input is one named error.

Each test is the reproduction of one defect (small synthetic files, no shared data)."""
from __future__ import annotations

import base64
import copy
import json
import re
import struct
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from smofinder.motions import load
from smofinder.core.errors import FormatError
from smofinder.formats import gltf as gltf_reader
from smofinder.formats import bvh
from smofinder.formats.gltf import read_gltf_file
from tests.unit import synth


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


# ------------------------------------------------------------------------------------------------ glTF

def gltf_doc(times=(0.0, 0.5, 1.0), uri: str | None = None) -> tuple[dict, bytes]:
    """A small skinless glTF of a chain of three nodes, the top one rotating and moving
    at keyframes ``times`` (s): the JSON document and its buffer's bytes (embedded
    as a data URI unless ``uri`` names the buffer's file)."""
    times = np.asarray(times, dtype=np.float32)
    angles = np.linspace(0, 1, len(times))
    rot = np.stack([np.sin(angles / 2), 0 * angles, 0 * angles, np.cos(angles / 2)], 1).astype(np.float32)
    pos = np.stack([angles, 0 * angles + 1, 0 * angles], 1).astype(np.float32)
    blob = times.tobytes() + rot.tobytes() + pos.tobytes()
    n = len(times)
    views = [{"buffer": 0, "byteOffset": 0, "byteLength": 4 * n}, {"buffer": 0, "byteOffset": 4 * n, "byteLength": 16 * n},
             {"buffer": 0, "byteOffset": 20 * n, "byteLength": 12 * n}]
    doc = {
        "asset": {"version": "2.0"},
        "scenes": [{"nodes": [0]}], "scene": 0,
        "nodes": [{"name": "hips", "children": [1], "translation": [0, 1, 0]},
                  {"name": "spine", "children": [2], "translation": [0, 0.5, 0]},
                  {"name": "head", "translation": [0, 0.5, 0]}],
        "buffers": [{"byteLength": len(blob),
                     "uri": uri or "data:application/octet-stream;base64," + base64.b64encode(blob).decode()}],
        "bufferViews": views,
        "accessors": [{"bufferView": 0, "componentType": 5126, "count": n, "type": "SCALAR",
                       "min": [float(times.min())], "max": [float(times.max())]},
                      {"bufferView": 1, "componentType": 5126, "count": n, "type": "VEC4"},
                      {"bufferView": 2, "componentType": 5126, "count": n, "type": "VEC3"}],
        "animations": [{"samplers": [{"input": 0, "output": 1}, {"input": 0, "output": 2}],
                        "channels": [{"sampler": 0, "target": {"node": 0, "path": "rotation"}},
                                     {"sampler": 1, "target": {"node": 0, "path": "translation"}}]}],
    }
    return doc, blob


def write_gltf(folder: Path, doc: dict, name: str = "take.gltf") -> Path:
    path = folder / name
    path.write_text(json.dumps(doc))
    return path


def write_glb(folder: Path, doc: dict, blob: bytes, name: str = "take.glb") -> Path:
    doc = copy.deepcopy(doc)
    doc["buffers"] = [{"byteLength": len(blob)}]
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    blob += b"\0" * (-len(blob) % 4)
    chunks = struct.pack("<I4s", len(text), b"JSON") + text + struct.pack("<I4s", len(blob), b"BIN\0") + blob
    path = folder / name
    path.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(chunks)) + chunks)
    return path


def _refused(path: Path, *words: str) -> FormatError:
    t0 = time.perf_counter()
    with pytest.raises(FormatError) as info:
        read_gltf_file(path)
    assert time.perf_counter() - t0 < 5
    e = info.value
    assert e.path == str(path) and "\n" not in str(e)
    for w in words:
        assert w in e.problem, str(e)
    return e


def test_the_generated_gltf_reads(tmp_path):
    doc, blob = gltf_doc()
    for path in (write_gltf(tmp_path, doc), write_glb(tmp_path, doc, blob)):
        sk, motion = read_gltf_file(path)
        assert [j.name for j in sk.joints] == ["hips", "spine", "head"]
        assert motion.n_frames == 31  # its 3 keys, 2 a second, sampled at 30 Hz (sparse keys)


@pytest.mark.parametrize("where", ["parent", "absolute", "escaped", "symlink"])
def test_a_buffer_outside_the_folder_is_not_read(tmp_path, where):
    """A buffer URI of ``../secret.bin``, ``/…/secret.bin``, ``%2E%2E/secret.bin``, or a link
    in the folder to a file outside it, is refused before anything is opened."""
    doc, blob = gltf_doc()
    (tmp_path / "secret.bin").write_bytes(blob)  # a file a take should never pull in
    folder = tmp_path / "library"
    folder.mkdir()
    uri = {"parent": "../secret.bin", "absolute": str(tmp_path / "secret.bin"), "escaped": "%2E%2E/secret.bin",
           "symlink": "link.bin"}[where]
    if where == "symlink":
        (folder / "link.bin").symlink_to(tmp_path / "secret.bin")
    doc["buffers"][0]["uri"] = uri
    _refused(write_gltf(folder, doc), "outside the file's folder")


def test_a_buffer_beside_the_file_is_read(tmp_path):
    doc, blob = gltf_doc()
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "take data.bin").write_bytes(blob)
    doc["buffers"][0]["uri"] = "sub/take%20data.bin"
    assert read_gltf_file(write_gltf(tmp_path, doc))[1].n_frames == 31


def test_an_image_outside_the_folder_is_refused(tmp_path):
    doc, _ = gltf_doc()
    doc["images"] = [{"uri": "../../../../etc/passwd"}]
    _refused(write_gltf(tmp_path, doc), "image 0", "outside")


def _graph(doc: dict, how: str) -> None:
    nodes = doc["nodes"]
    if how == "self":
        nodes[1]["children"] = [2, 1]
    elif how == "cycle":
        nodes[2]["children"] = [0]  # 0 → 1 → 2 → 0
        doc["scenes"] = [{"nodes": []}]
    elif how == "two parents":
        nodes[0]["children"] = [1, 2]
    elif how == "child":
        nodes[1]["children"] = [7]
    elif how == "skin":
        doc["skins"] = [{"joints": [0, 1, 99]}]
    elif how == "sampler":
        doc["animations"][0]["channels"][0]["sampler"] = 5
    elif how == "target":
        doc["animations"][0]["channels"][0]["target"]["node"] = -1
    elif how == "accessor":
        doc["animations"][0]["samplers"][0]["output"] = 9
    elif how == "view":
        doc["accessors"][1]["bufferView"] = 4
    elif how == "count":
        doc["accessors"][1]["count"] = 10 ** 20
    elif how == "too many":
        doc["accessors"][1]["count"] = 4
    elif how == "type":
        doc["accessors"][1]["type"] = "SCALAR"
    elif how == "values":
        doc["accessors"][2]["count"] = 2
    elif how == "null":
        doc["accessors"].insert(1, None)
    elif how == "scale":
        nodes[1]["scale"] = [0, 0, 0]
    elif how == "nan":
        nodes[1]["translation"] = [0, float("inf"), 0]


@pytest.mark.parametrize("how, words", [
    ("self", ("'spine' lists itself",)), ("cycle", ("cycle", "hips")), ("two parents", ("'head' has two parents",)),
    ("child", ("'spine' lists child 7",)), ("skin", ("skin 0", "joint 99")), ("sampler", ("sampler 5",)),
    ("target", ("node -1",)), ("accessor", ("accessor 9",)), ("view", ("buffer view 4",)),
    ("count", ("accessor 1", "do not fit")), ("type", ("rotation of node 'hips'", "type SCALAR (want VEC4)")),
    ("values", ("sampler 1: 2 values for 3 keyframe times",)), ("null", ("accessors hold None at 1, not an object",)), ("too many", ("4 values do not fit",)), ("scale", ("'spine' has a zero scale",)),
    ("nan", ("'spine'", "translation")),
])
def test_a_broken_node_graph_is_one_named_error(tmp_path, how, words):
    """Self-children (which looped forever), cycles, two parents, indices out of
    range (IndexError), counts that overflow (OverflowError) or exceed the buffer, a
    zero scale (ZeroDivisionError): one FormatError naming the file and the node."""
    doc, blob = gltf_doc()
    _graph(doc, how)
    _refused(write_gltf(tmp_path, doc), *words)
    _refused(write_glb(tmp_path, doc, blob), *words)


def test_a_keyframe_far_away_is_no_bomb(tmp_path):
    """A last keyframe at 3000 s with the others 1/120 s apart would be sampled
    into 360,001 frames: refused, with the limit (docs/rigs.md)."""
    times = list(np.arange(60) / 120) + [3000.0]
    doc, blob = gltf_doc(times)
    e = _refused(write_glb(tmp_path, doc, blob), "360,001 frames", "at most 10,000")
    assert "61 keyframe times" in e.problem
    # the limit grows with the keyframes: 100 per keyframe time
    assert gltf_reader.FRAMES_PER_KEYFRAME == 100 and gltf_reader.FREE_FRAMES == 10_000
    sk, motion = read_gltf_file(write_glb(tmp_path, *gltf_doc(np.arange(200) / 120), name="ok.glb"), fps=1200)
    assert motion.n_frames == 1991


# ------------------------------------------------------------------------------------------------ BVH

def _bvh_with(insert: str = "", rename: bool = False, under: str = "JOINT") -> str:
    """A synthetic BVH walk with ``insert`` placed after the CHANNELS line of the
    ROOT or the first JOINT (extra children of it, no channels), every joint renamed ``q0 …``
    when ``rename`` (so that no shipped mapping fits and the automatic one runs)."""
    import re
    head, motion = synth.bvh_text("walk", 10, 1).split("MOTION")
    at = head.index("\n", head.index("CHANNELS", head.index(under))) + 1
    head = head[:at] + insert + head[at:]
    if rename:
        count = iter(range(10 ** 6))
        head = re.sub(r"(ROOT|JOINT) (\S+)", lambda m: f"{m.group(1)} q{next(count)}", head)
    return head + "MOTION" + motion


def _timed_read(path: Path, seconds: float):
    t0 = time.perf_counter()
    try:
        return load.read_bvh(path)
    finally:
        assert time.perf_counter() - t0 < seconds, f"{path.name} took {time.perf_counter() - t0:.1f} s"


def test_a_long_root_name_is_refused_at_once(tmp_path):
    """A ROOT name of 400,000 characters took minutes (a quadratic common prefix):
    names are at most MAX_NAME characters."""
    text = _bvh_with()
    root = text.split("ROOT ")[1].split()[0]
    path = tmp_path / "long.bvh"
    path.write_text(text.replace("ROOT " + root, "ROOT " + "x" * 400_000, 1))
    with pytest.raises(FormatError, match=r":2: ROOT name 'x+…' \(400000 characters\): at most 256 characters"):
        _timed_read(path, 5)
    path.write_text(text.replace("ROOT " + root, "ROOT " + "x" * bvh.MAX_NAME, 1))
    assert _timed_read(path, 10)[0].joints[0].name == "x" * bvh.MAX_NAME


def test_the_common_prefix_is_linear():
    """``common_prefix`` of names of 400,000 characters (as a caller may build a skeleton) in well under a second."""
    from smofinder.formats.bvh import BVHSkeleton, Joint
    from smofinder.kinematics.mapping import common_prefix
    long = "a" * 200_000 + ":"
    joints = [Joint(long + "x" * 200_000, -1, np.zeros(3), (), 0, 1), Joint(long + "y", 0, np.zeros(3), (), 0, 2),
              Joint("b" * 400_000, 1, np.zeros(3), (), 0, 3)]
    t0 = time.perf_counter()
    assert common_prefix(BVHSkeleton("x.bvh", joints[:2], 0)) == long
    assert common_prefix(BVHSkeleton("x.bvh", joints, 0)) == ""
    assert time.perf_counter() - t0 < 0.5


def test_twenty_thousand_nodes_are_refused(tmp_path):
    """A 1 MB BVH of 20,000 zero-channel nodes was read (and its positions were 231 MB of JSON)."""
    n = 20_000
    path = tmp_path / "nodes.bvh"
    path.write_text(_bvh_with("".join(f"JOINT z{i}\n{{\nOFFSET 0 0 0\n" for i in range(n))
                              + "End Site\n{\nOFFSET 0 1 0\n}\n" + "}\n" * n))
    with pytest.raises(FormatError, match=r"more than 10,000 nodes \(End Sites included\) in the hierarchy"):
        _timed_read(path, 5)
    assert bvh.MAX_NODES == 10_000


@pytest.mark.slow  # make test (not test-fast): seconds of work
@pytest.mark.parametrize("children", [400, 4000])
def test_a_joint_with_thousands_of_children_is_mapped_in_seconds(tmp_path, children):
    """The automatic mapping tried every pair of a joint's branches: a joint with 400 leg-like
    chains (or 4,000 End Sites) took minutes; now the humanoid is found in seconds."""
    if children == 400:
        one = "JOINT c{i}a\n{{\nOFFSET 1 -1 0\nJOINT c{i}b\n{{\nOFFSET 0 -2 0\nJOINT c{i}c\n{{\nOFFSET 0 -2 0\n" \
              "End Site\n{{\nOFFSET 0 -1 0\n}}\n}}\n}}\n}}\n"
    else:
        one = "JOINT k{i}\n{{\nOFFSET 0 0 0\nEnd Site\n{{\nOFFSET 0 1 0\n}}\n}}\n"
    path = tmp_path / "children.bvh"
    path.write_text(_bvh_with("".join(one.format(i=i) for i in range(children)), rename=True,
                              under="JOINT" if children == 400 else "ROOT"))
    sk, motion = _timed_read(path, 20)
    if children == 400:  # 400 chains like legs below the left hip: no humanoid, said in one line
        assert sk.mapping is None and "not a humanoid" in sk.mapping_problem
    else:  # 4,000 short bones on the root: the humanoid as before
        assert sk.mapping is not None and sk.mapping.name == "auto"


def test_cr_only_hierarchy_with_lf_rows_is_read(tmp_path):
    """CR-only hierarchy lines and LF motion lines were refused ("OFFSET needs 3 numbers, found 13")."""
    text = _bvh_with()
    head, motion = text.split("MOTION")
    plain = tmp_path / "plain.bvh"
    plain.write_text(text)
    mixed = tmp_path / "mixed.bvh"
    mixed.write_bytes((head.replace("\n", "\r") + "MOTION" + motion).encode())
    a, b = load.read_bvh(plain), load.read_bvh(mixed)
    assert np.array_equal(a[1].values, b[1].values) and a[0].joint_names == b[0].joint_names
    broken = tmp_path / "broken.bvh"
    broken.write_bytes((head.replace("\n", "\r") + "MOTION" + motion.replace("Frames", "Framez")).encode())
    with pytest.raises(FormatError, match=r"broken.bvh:%d: expected Frames:" % (head.count("\n") + 2)):
        load.read_bvh(broken)


# ------------------------------------------------------------------------------------------------ mapping files

def _synth_bvh(tmp_path: Path, name: str = "walk.bvh", text: str | None = None) -> Path:
    path = tmp_path / name
    path.write_text(text or _bvh_with())
    return path


@pytest.mark.parametrize("suffix, text, words", [
    (".toml", "a." * 20_000 + "b = 1\n", "nested 20000 deep"),
    (".toml", "root = " + "[" * 5000 + "]" * 5000 + "\n", "nested 5000 deep"),
    (".json", '{"root": ' + "[" * 5000 + "]" * 5000 + "}", "nested 5001 deep"),
    (".toml", "root = 'x'\n# " + "y" * 300_000 + "\n", "over 262,144 bytes"),
])
def test_a_bomb_of_a_mapping_file_is_refused_before_parsing(tmp_path, suffix, text, words):
    """20,000-deep dotted keys took 11 s and 1.6 GB; deep arrays raised RecursionError."""
    from smofinder.kinematics.rigs import load_mapping
    path = tmp_path / f"map{suffix}"
    path.write_text(text)
    t0 = time.perf_counter()
    with pytest.raises(FormatError) as info:
        load_mapping(path)
    assert time.perf_counter() - t0 < 2
    assert info.value.path == str(path) and words in info.value.problem, str(info.value)


def test_an_ordinary_mapping_file_loads(tmp_path):
    from smofinder.kinematics.rigs import load_mapping
    shipped = Path(__file__).resolve().parents[1] / "data" / "iclone_cc_base.toml"
    assert load_mapping(shipped).joints["root"]
    path = tmp_path / "m.json"
    path.write_text(json.dumps({"root": "Hips.001", "lfemur": ["A.B[1]", "C"], "ends": {"head": "{x}"}}))
    m = load_mapping(path)
    assert m.joints["lfemur"] == ("A.B[1]", "C") and m.ends["head"] == ("{x}",)
    (tmp_path / "m.toml").write_text('root = "Hips"\n"lfemur" = [\n  "a.b", # a comment [[[[\n  \'c.d\']\n[ends]\nhead = "T"\n')
    assert load_mapping(tmp_path / "m.toml").joints["lfemur"] == ("a.b", "c.d")


def test_a_zero_leg_length_is_a_mapping_error(tmp_path):
    """A skeleton whose left thigh and shin have no length divided by zero in the features."""
    import smofinder
    text = _bvh_with()
    lines = text.split("\n")
    for joint in ("JOINT LeftLeg", "JOINT LeftFoot"):
        at = next(k for k, line in enumerate(lines) if line.strip() == joint)
        lines[at + 2] = lines[at + 2].split("OFFSET")[0] + "OFFSET 0 0 0"
    from smofinder.kinematics.mapping import to_toml
    good = load.read_bvh(_synth_bvh(tmp_path, "good.bvh"))[0]
    (tmp_path / "m.toml").write_text(to_toml(good, good.mapping))
    sk, motion = load.read_bvh(_synth_bvh(tmp_path, text="\n".join(lines)), mapping_file=tmp_path / "m.toml")
    assert sk.mapping is None and "lfemur and ltibia have zero length (the leg length" in sk.mapping_problem
    with pytest.raises(ValueError, match="leg length"):
        smofinder.features(sk, motion, "angles28")


def test_a_mapping_file_that_does_not_fit_is_said(tmp_path):
    """A ``--mapping`` that does not fit was dropped without a word (a shipped mapping read the file)."""
    path = _synth_bvh(tmp_path)
    wrong = tmp_path / "wrong.toml"
    wrong.write_text('root = "NoSuchJoint"\n')
    with warnings.catch_warnings(record=True) as said:
        warnings.simplefilter("always")
        sk, _ = load.read_bvh(path, mapping_file=wrong)
    assert sk.mapping.name == "cgspeed-mb"
    lines = [str(w.message) for w in said if "does not fit" in str(w.message)]
    assert len(lines) == 1 and "\n" not in lines[0]
    assert lines[0].startswith(f"{path}: the mapping file {wrong.resolve()} does not fit this skeleton (no joint for "
                               "root (NoSuchJoint); lhipjoint;")
    assert lines[0].endswith("); read with the cgspeed-mb mapping instead")


# ------------------------------------------------------------------------------------------------ numbers

@pytest.mark.parametrize("value", ["1e154", "1e300", "-2e9"])
def test_an_extreme_root_translation_is_refused_naming_the_channel(tmp_path, value):
    """Root translations of 1e154–1e300 gave NaN features from ``smofinder.features()``."""
    text = _bvh_with()
    lines = text.split("\n")
    row = next(k for k, line in enumerate(lines) if line.startswith("Frame Time")) + 3  # frame row 3
    numbers = lines[row].split()
    numbers[1] = value
    lines[row] = " ".join(numbers)
    path = _synth_bvh(tmp_path, text="\n".join(lines))
    with pytest.raises(FormatError, match=rf"walk.bvh:{row + 1}: Yposition of 'Hips' in frame row 3 is "
                                          rf"{re.escape(f'{float(value):.6g}')}: beyond ±1e\+09"):
        load.read_bvh(path)


def test_features_refuse_what_is_not_finite(tmp_path):
    """``smofinder.features()`` (and ``positions``) gave NaN with no word, where indexing refused the file."""
    import smofinder
    sk, motion = load.read_bvh(_synth_bvh(tmp_path))
    motion.values[4:6, :3] = 1e154  # past the reader's check, as a caller may build a motion
    for kind in ("angles28", "angles28up"):
        with pytest.raises(FormatError, match=r"walk.bvh: features are not finite in 2 of 10 frame\(s\) \(frame 5, 6\)"):
            smofinder.features(sk, motion, kind)
    assert np.isfinite(smofinder.positions(sk, motion)).all()  # 1e154 is a place
    motion.values[4:6, 0] = np.inf
    with pytest.raises(FormatError, match=r"walk.bvh: positions are not finite in 2 of 10 frame\(s\) \(frame 5, 6\)"):
        smofinder.positions(sk, motion)


def test_features_refuse_a_zero_length_hip(tmp_path):
    """A zero-length hip gave NaN in every value from ``features()``, with no warning."""
    import smofinder
    from smofinder.core.errors import SkeletonMismatch
    from smofinder.formats.amc import read_amc
    from smofinder.formats.asf import read_asf
    asf = synth.write_asf(tmp_path / "s.asf")
    text = asf.read_text()
    at = text.index("name lhipjoint")
    length = text.index("length", at)
    end = text.index("\n", length)
    asf.write_text(text[:length] + "length 0" + text[end:])
    sk = read_asf(asf)
    motion = read_amc(synth.write_amc(tmp_path / "s.amc", "walk", 10, 1), sk)
    with pytest.raises(SkeletonMismatch, match=r"s.asf: lhipjoint has zero length: the body plane is undefined"):
        smofinder.features(sk, motion, "angles28")


@pytest.mark.parametrize("frame_time", ["0.00001", "0.0083333"])
def test_a_clip_shorter_than_two_samples_is_refused_with_the_minimum(tmp_path, frame_time):
    """1-frame clips found their own frame first 5 of 40 times (2 frames 10 of 40 …, 8 frames 40 of 40);
    at a Frame Time of 0.00001 (100 kHz) a take did not find itself: a clip must span two
    first-stage samples and two frames (8 frames at 120 Hz, 5,002 at 100 kHz)."""
    import smofinder
    from smofinder.core.errors import QueryError
    from smofinder.service import min_clip_frames
    library = tmp_path / "lib"
    library.mkdir()
    for k, kind in enumerate(("walk", "run", "wave")):
        (library / f"{kind}.bvh").write_text(synth.bvh_text(kind, 120, k, frame_time=frame_time))
    smofinder.build_index(library, tmp_path / "shards")
    fps = 1 / float(frame_time) if frame_time == "0.00001" else 120.0
    need = min_clip_frames(fps, 6)
    assert need == (5002 if frame_time == "0.00001" else 8)
    with smofinder.open_index(tmp_path / "shards") as index:
        for n in sorted({1, 2, min(need - 1, 80)}):
            with pytest.raises(QueryError, match=rf"a clip of {n} frame\(s\) at {fps:g} Hz is too short: "
                                                 rf"a query needs at least {need} "):
                index.query(library / "walk.bvh", 40, 40 + n - 1)
        if need < 120:
            for start in range(10, 60, 7):
                best = index.query(library / "walk.bvh", start, start + need - 1, k=1)[0]
                assert (best.motion, best.start, best.end) == ("walk", start, start + need - 1)


# ------------------------------------------------------------------------------------------------ the build

def _cli(*args: str, file_limit: int | None = None):
    """``smofinder ARGS`` in a subprocess, its files limited to ``file_limit`` bytes
    (``ulimit -f``; SIGXFSZ ignored, so that a write past it fails with EFBIG as on a full disk)."""
    import os
    import resource
    import signal
    import subprocess
    import sys

    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (file_limit, file_limit))

    root = Path(__file__).resolve().parents[2]
    env = dict(os.environ, PYTHONPATH=str(root))
    return subprocess.run([sys.executable, "-c", "from smofinder.cli import main; main()", *args], capture_output=True, text=True, env=env,
                          cwd=root, timeout=600, preexec_fn=limit if file_limit is not None else None)


@pytest.fixture
def built(tmp_path):
    """A library of three BVH takes and its index (built without limits)."""
    library = tmp_path / "lib"
    library.mkdir()
    for k, kind in enumerate(("walk", "run", "wave")):
        synth.write_bvh(library / f"{kind}.bvh", kind, 60, k)
    out = _cli("index", str(library), "--shards", str(tmp_path / "shards"), "--jobs", "1")
    assert out.returncode == 0, out.stderr
    return library, tmp_path / "shards"


@pytest.mark.slow  # make test (not test-fast): seconds of work
@pytest.mark.parametrize("command", ["index", "ingest", "reindex"])
def test_a_full_disk_is_one_line_and_the_index_stays(built, command):
    """``ulimit -f`` mid-shard: ingest and reindex died by SIGSEGV after ~28 h5py tracebacks,
    index by a RuntimeError traceback; now one line, exit 1, the previous generation as it was."""
    library, shards = built
    synth.write_bvh(library / "squat.bvh", "squat", 200, 7)
    manifest = (shards / "manifest.json").read_bytes()
    target = [str(library / "squat.bvh")] if command == "ingest" else [str(library)]
    out = _cli(command, *target, "--shards", str(shards), "--jobs", "2", file_limit=4096)
    assert out.returncode == 1, (out.returncode, out.stderr[-2000:])
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in out.stderr, out.stderr[-2000:]
    assert re.fullmatch(rf"Error: no space left on {re.escape(str(shards))} while writing shard-\w+\.h5 "
                        r"\(File too large\)", lines[0]), lines[0]
    assert (shards / "manifest.json").read_bytes() == manifest
    assert sorted(p.name for p in shards.iterdir() if p.name.startswith(".")) == []  # no temporary file left
    verify = _cli("verify", "--shards", str(shards))
    assert verify.returncode == 0, verify.stdout + verify.stderr


@pytest.mark.slow  # make test (not test-fast): seconds of work
def test_no_room_even_for_the_writer_lock_is_one_line(built):
    library, shards = built
    (shards / "writer.lock").unlink()
    out = _cli("reindex", str(library), "--shards", str(shards), file_limit=0)
    assert out.returncode == 1 and "Traceback" not in out.stderr
    assert out.stderr.strip() == f"Error: no space left on {shards} while writing writer.lock (File too large)"


@pytest.mark.slow  # make test (not test-fast): seconds of work
@pytest.mark.parametrize("command", ["index", "reindex"])
def test_a_file_name_that_is_not_utf8_is_skipped(built, command):
    """A motion file whose name is not UTF-8 made index and reindex fail as a whole
    (UnicodeEncodeError, no index written)."""
    import os
    library, shards = built
    bad = os.path.join(os.fsencode(library), b"take\xff\xfe.bvh")
    with open(bad, "wb") as f:
        f.write((library / "walk.bvh").read_bytes())
    synth.write_bvh(library / "squat.bvh", "squat", 60, 7)
    out = _cli(command, str(library), "--shards", str(shards))
    assert out.returncode == 1, out.stderr[-2000:]
    assert "Traceback" not in out.stderr
    assert out.stderr.strip() == (f"skipped: {library}/take\\xff\\xfe.bvh: the file name is not UTF-8 (the index "
                                  "stores names as UTF-8): rename it to index it")
    with __import__("smofinder").open_index(shards) as index:
        assert sorted(m["name"] for m in index.motions()) == ["run", "squat", "walk", "wave"]


@pytest.mark.parametrize("value, shown", [("1e154", r"1e\+154"), ("-3000000000.5", r"-3e\+09")])
def test_an_extreme_amc_root_translation_is_refused_naming_the_channel(tmp_path, value, shown):
    """The same for AMC: a root translation of 1e154 in frame 3 gave NaN features (a plain
    decimal beyond the bound is read by the parser's other path, and refused all the same)."""
    from smofinder.formats.amc import read_amc
    from smofinder.formats.asf import read_asf
    sk = read_asf(synth.write_asf(tmp_path / "s.asf"))
    path = synth.write_amc(tmp_path / "s.amc", "walk", 10, 1)
    lines = path.read_text().split("\n")
    at = lines.index("3") + 1
    assert lines[at].startswith("root ")
    words = lines[at].split()
    words[2] = value  # the root's second channel
    lines[at] = " ".join(words)
    path.write_text("\n".join(lines))
    channel = sk.joint_channels[0][1][1]
    with pytest.raises(FormatError, match=rf"s.amc: root {channel} in frame 3 is {shown}: beyond ±1e\+09"):
        read_amc(path, sk)


@pytest.mark.parametrize("rate, n", [(119.996, 20_000), (120.0048, 20_000), (30.0, 40)])
def test_evenly_spaced_keys_are_the_frames_however_long_the_take(tmp_path, rate, n):
    """Keys one a frame at a rate a little off a whole one (Blender writes 1/119.996 s apart
    for 120 Hz) are the frames themselves: the motion reports the rounded rate, but
    frame k is key k, not an interpolation at k / 120 s (3.3 frames off the keys by the
    end of this take at 120 Hz); the frame count is the keys'."""
    times = np.arange(n) / rate
    doc, blob = gltf_doc(times)
    sk, motion = read_gltf_file(write_glb(tmp_path, doc, blob))
    assert motion.fps == round(rate) and motion.n_frames == n
    angles = np.linspace(0, 1, n)  # gltf_doc's rotation about x of the top node, key by key
    got = np.radians(motion.values[:, [sk.joints[0].channels.index(c) for c in ("Xrotation",)]][:, 0])
    assert np.abs(got - angles.astype(np.float32)).max() < 1e-5


@pytest.mark.parametrize("rate, sampled", [(2.0, 30.0), (7.0, 35.0), (0.5, 30.0), (15.0, 30.0), (24.0, 24.0)])
def test_sparse_keys_are_sampled_at_30_hz_or_more_with_the_keys_among_the_frames(tmp_path, rate, sampled):
    """Keys fewer than 20 a second (a hand-keyed or reduced animation) are sampled at the
    least whole multiple of their rate that reaches 30 Hz: every key is a frame as it is,
    and the frames between are the interpolation a player shows; 24 Hz keys are the frames."""
    n = 9
    times = np.arange(n) / rate
    doc, blob = gltf_doc(times)
    sk, motion = read_gltf_file(write_glb(tmp_path, doc, blob))
    m = round(sampled / rate)
    assert motion.fps == sampled and motion.n_frames == m * (n - 1) + 1
    got = np.radians(motion.values[:, sk.joints[0].channels.index("Xrotation")])
    keys = np.linspace(0, 1, n)  # gltf_doc's rotation about x of the top node, key by key
    assert np.abs(got[::m] - keys.astype(np.float32)).max() < 1e-6
    assert np.abs(got - np.interp(np.arange(len(got)) / sampled, times, keys)).max() < 1e-5


def test_sparse_uneven_keys_are_sampled_at_30_hz_or_more(tmp_path):
    """Sparse keys not evenly spaced: sampled from the first on at the least whole multiple of
    their rate (1 / the median step) that reaches 30 Hz, interpolated between them."""
    times = np.array([0.0, 0.4, 0.5, 1.3, 2.0])
    doc, blob = gltf_doc(times)
    sk, motion = read_gltf_file(write_glb(tmp_path, doc, blob))
    keyed = 1 / 0.55  # the median of the steps 0.4, 0.1, 0.8, 0.7
    assert motion.fps == pytest.approx(keyed * 17) and motion.n_frames == int(2.0 * keyed * 17 + 1e-3) + 1
    got = np.radians(motion.values[:, sk.joints[0].channels.index("Xrotation")])
    assert np.abs(got - np.interp(np.arange(len(got)) / motion.fps, times, np.linspace(0, 1, 5))).max() < 1e-5


def test_unevenly_spaced_keys_are_sampled_at_the_rate(tmp_path):
    """Keys of which some lie a tenth of a frame off an even spacing are not the frames:
    the take is sampled at the rate of its keys (1 / the median step), every 1/30 s."""
    times = np.arange(40) / 30.0
    times[5:35:5] += 0.1 / 30
    doc, blob = gltf_doc(times)
    sk, motion = read_gltf_file(write_glb(tmp_path, doc, blob))
    assert motion.fps == 30.0 and motion.n_frames == 40
    angles = np.interp(np.arange(40) / 30.0, times, np.linspace(0, 1, 40))
    got = np.radians(motion.values[:, sk.joints[0].channels.index("Xrotation")])
    assert np.abs(got - angles).max() < 1e-5
