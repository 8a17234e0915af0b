"""Issue 33: nothing outside a motion file's folder is read, nothing hangs,
nothing grows without bound, and every bad input is one named error.

Each test is the reproduction of one defect (small synthetic files, no shared data)."""
from __future__ import annotations

import base64
import copy
import json
import struct
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from smofinder import load
from smofinder.errors import FormatError
from smofinder.formats import gltf as gltf_reader
from smofinder.formats.gltf import read_gltf_file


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
        assert [j.name for j in sk.joints] == ["hips", "spine", "head"] and motion.n_frames == 3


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
    assert read_gltf_file(write_gltf(tmp_path, doc))[1].n_frames == 3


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
    elif how == "scale":
        nodes[1]["scale"] = [0, 0, 0]
    elif how == "nan":
        nodes[1]["translation"] = [0, float("inf"), 0]


@pytest.mark.parametrize("how, words", [
    ("self", ("'spine' lists itself",)), ("cycle", ("cycle", "hips")), ("two parents", ("'head' has two parents",)),
    ("child", ("'spine' lists child 7",)), ("skin", ("skin 0", "joint 99")), ("sampler", ("sampler 5",)),
    ("target", ("node -1",)), ("accessor", ("accessor 9",)), ("view", ("buffer view 4",)),
    ("count", ("accessor 1", "do not fit")), ("too many", ("4 values do not fit",)), ("scale", ("'spine' has a zero scale",)),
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
