"""Seeded, structure-aware fuzzing of every reader, each case in a worker
process with a time and memory limit and an audit hook on ``open``:
``python -m bench.fuzz [--cases N] [--seed S] [--jobs J] [--readers bvh,asf,…]``
(or ``python -m bench.run fuzz``; ``--quick``: 200 cases per reader).

Readers: ``bvh`` (tests/unit/synth.py takes, with and without a T-pose row),
``asf`` and ``amc`` (the packaged demo library: an ASF, 60 frames of an AMC),
``gltf`` (a synthetic take written by tests/oracles/gltf_writer.py as
``.gltf`` with an embedded buffer, ``.gltf`` with a ``.bin`` beside it, and
``.glb``), ``fbx`` (:data:`FBX_SOURCE`, a real Blender FBX export, read with its
rig's mapping) and ``mapping`` (the take's mapping as TOML and JSON, read and
applied to the take).  A case mutates its source with the byte- and
line-level mutations of tests/unit/test_fuzz.py and, as often, mutations
that know the format: for BVH, duplicated, deepened or renamed joints, many
children, odd ``Frames:`` and ``Frame Time:`` values; for glTF, any value of
the JSON replaced by an index out of range, a node's own or its ancestor's
index, a huge count, a zero scale, a far keyframe or a URI leaving the
folder, the GLB's binary chunk flipped; for FBX (its node tree read and
written again by tests/oracles/fbx_tree.py), any scalar property an odd
value, key times and values odd, cut short, emptied or reversed, names
emptied, repeated or long, nodes dropped or repeated, connections to a
missing object or to its own; for mappings, deep arrays, dotted-key
bombs, wrong types, unknown bones.

A case's outcome: *accepted* (read, features finite), *refused* (a
``ValueError`` whose message names the case's file), *other* (any other
exception, a ``ValueError`` naming no file, or features that are not finite
and not refused), *hang* (over :data:`CASE_SECONDS`; a worker silent for
:data:`KILL_SECONDS` is killed), *memory* (``MemoryError`` under the
:data:`CASE_BYTES` limit above the worker's size after its warm-up).
*Outside*: cases in which a file outside the case's folder was opened (the
audit hook, installed after the warm-up; Python's own files, and numba's
reads of the package's sources and kernel cache, excepted).
"""
from __future__ import annotations

import argparse
import base64
import json
import math
import os
import random
import re
import resource
import select
import signal
import struct
import subprocess
import sys
import tempfile
import time
import warnings
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
READERS = ("bvh", "asf", "amc", "gltf", "fbx", "mapping")
CASE_SECONDS = 10.0
KILL_SECONDS = 30.0
CASE_BYTES = 2 * 2**30
SEED = 4243
#: The FBX cases' source: a real Blender export, 400 frames of a kick, and its rig's mapping (the
#: automatic mapping of the whole take, ``smofinder mapping`` of rigs/files/bl_ad_asf_frontkick001.fbx:
#: this rig's rest pose holds world positions, so the mapping is found in frames spread over a take, and
#: these 400 frames alone are refused as not upright).
FBX_SOURCE = ROOT / "tests" / "data" / "blender_frontkick001_400_every_key.fbx"
FBX_MAPPING = ROOT / "tests" / "data" / "blender_frontkick001.toml"


# ------------------------------------------------------------------------------------------------ mutations

def _bvh_structure(rng: random.Random, text: str) -> str:
    """One mutation that knows the BVH format."""
    lines = text.split("\n")
    joints = [k for k, line in enumerate(lines) if line.strip().startswith(("JOINT", "ROOT"))]
    at = rng.choice(joints)
    kind = rng.randrange(8)
    if kind == 0:  # a long name
        lines[at] = lines[at].split()[0] + " " + "n" * rng.choice((255, 256, 257, 5000, 100_000))
    elif kind == 1:  # many children without channels
        n = rng.choice((10, 300, 3000, 6000))
        kids = "".join(f"JOINT f{i}\n{{\nOFFSET {rng.choice((0, 1, 5))} -1 0\nEnd Site\n{{\nOFFSET 0 -1 0\n}}\n}}"
                       "\n" for i in range(n))
        lines.insert(at + 2, kids.rstrip("\n"))
    elif kind == 2:  # a deep chain
        n = rng.choice((50, 2000, 12_000))
        lines.insert(at + 2, "".join(f"JOINT d{i}\n{{\nOFFSET 0 0 0\n" for i in range(n)) + "End Site\n{\nOFFSET 0 1 0\n}"
                     + "\n}" * n)
    elif kind == 3:  # a joint's block duplicated (names twice, channels off)
        depth, end = 0, at
        for end in range(at + 1, len(lines)):
            depth += lines[end].count("{") - lines[end].count("}")
            if depth == 0 and "}" in lines[end]:
                break
        lines[end + 1:end + 1] = lines[at:end + 1]
    elif kind == 4:  # Frames:
        k = next((k for k, line in enumerate(lines) if line.lower().startswith("frames")), None)
        if k is not None:
            lines[k] = "Frames: " + rng.choice(("0", "1", "2", "10", "999999999", "-1", "1e3", str(10**30)))
    elif kind == 5:  # Frame Time:
        k = next((k for k, line in enumerate(lines) if line.lower().startswith("frame time")), None)
        if k is not None:
            lines[k] = "Frame Time: " + rng.choice(("0.00001", "0.0000099", "1e-300", "0", "3000", "1e300", "-0.01"))
    elif kind == 6:  # huge values in the rows (root translation)
        k = next((k for k, line in enumerate(lines) if line.lower().startswith("frame time")), None)
        if k is not None and k + 1 < len(lines):
            row = lines[k + 1].split()
            if row:
                row[rng.randrange(min(3, len(row)))] = rng.choice(("1e154", "1e300", "-1e200", "1e30"))
                lines[k + 1] = " ".join(row)
    else:  # lone CR line ends in the hierarchy only
        head, _, rest = "\n".join(lines).partition("MOTION")
        return head.replace("\n", "\r") + "MOTION" + rest
    return "\n".join(lines)


def _json_places(value, out: list, parent=None, key=None) -> list:
    """Every ``(container, key)`` of a JSON value."""
    if parent is not None:
        out.append((parent, key))
    if isinstance(value, dict):
        for k in list(value):
            _json_places(value[k], out, value, k)
    elif isinstance(value, list):
        for k in range(len(value)):
            _json_places(value[k], out, value, k)
    return out


_URIS = ("../outside.bin", "../../../../etc/passwd", "/etc/passwd", "%2E%2E/outside.bin", "sub/../../outside.bin",
         "file:///etc/passwd", "C:/x.bin", "link.bin", "missing.bin", "")


def _gltf_structure(rng: random.Random, doc: dict) -> None:
    """One mutation of a glTF document (in place) that knows the format."""
    nodes = doc.get("nodes") or []
    kind = rng.randrange(10)
    if kind == 0 and nodes:  # a child that is the node itself, an ancestor, a node of another parent, or out of range
        i = rng.randrange(len(nodes))
        nodes[i].setdefault("children", []).append(rng.choice((i, 0, rng.randrange(len(nodes)), len(nodes), -1, 10**9)))
    elif kind == 1 and doc.get("accessors"):
        acc = rng.choice(doc["accessors"])
        acc[rng.choice(("count", "byteOffset", "bufferView", "componentType", "type"))] = rng.choice(
            (0, -1, 1, 2, 10**20, 2**31, 2**63, 1e20, "SCALAR", "MAT4", 5121, 9999, None, 1.5))
    elif kind == 2 and nodes:
        node = rng.choice(nodes)
        node[rng.choice(("scale", "translation", "rotation", "matrix"))] = rng.choice(
            ([0, 0, 0], [0, 1, 1], [1e308, 1e308, 1e308], [0, 0, 0, 0], [1, 2], [0] * 16, list(range(16)), "x",
             [float("inf"), 0, 0]))
    elif kind == 3:  # a far keyframe, or a time that is not finite
        acc = (doc.get("accessors") or [{}])[0]
        acc["max"] = [rng.choice((3000.0, 1e9, 1e300))]
    elif kind == 4:
        for buffer in doc.get("buffers") or []:
            buffer["uri"] = rng.choice(_URIS)
    elif kind == 5:
        doc["images"] = [{"uri": rng.choice(_URIS)}]
    elif kind == 6 and doc.get("animations"):
        anim = doc["animations"][0]
        thing = rng.choice(anim["channels"] + anim["samplers"])
        key = rng.choice([k for k in thing if k != "target"] or ["sampler"])
        thing[key] = rng.choice((-1, 0, 10**6, 2**40, None, "0", len(anim["samplers"])))
    elif kind == 7:
        doc["skins"] = [{"joints": [rng.choice((0, 1, len(nodes), -5, 10**12)) for _ in range(rng.randint(1, 5))]}]
    elif kind == 8 and nodes:  # a cycle: a node becomes the child of a node below it
        chain = [0]
        while len(chain) < 50 and isinstance(nodes[chain[-1]], dict):
            kids = nodes[chain[-1]].get("children")
            if not (isinstance(kids, list) and kids and isinstance(kids[0], int) and 0 <= kids[0] < len(nodes)):
                break
            chain.append(kids[0])
        if isinstance(nodes[chain[-1]], dict):
            nodes[chain[-1]]["children"] = [rng.choice(chain)]
    else:  # any value
        places = _json_places(doc, [])
        if places:
            parent, key = rng.choice(places)
            parent[key] = rng.choice((-1, 0, 1, 10**20, 1e308, float("nan"), "", "x" * 1000, None, [], {}, True,
                                      [parent[key]] * 3, rng.randrange(100)))


def _mapping_structure(rng: random.Random, table: dict, toml: bool) -> str:
    """A mapping file's text (TOML or JSON) after one mutation that knows mappings."""
    kind = rng.randrange(7)
    if kind == 0:  # deep arrays (as text: too deep for json to build)
        table[rng.choice(list(table))] = "<deep>"
        depth = rng.choice((10, 100, 1000, 5000))
        return (_toml(table) if toml else json.dumps(table)).replace('"<deep>"', "[" * depth + '"x"' + "]" * depth)
    elif kind == 1 and toml:
        return _toml(table) + ".".join(["a"] * rng.choice((9, 100, 20_000))) + " = 1\n"
    elif kind == 2:
        table[rng.choice(list(table))] = rng.choice((1, 1.5, True, [], [1, 2], {"a": "b"}, "", "x" * 100_000, None))
    elif kind == 3:
        table[rng.choice(("nobone", "ends", "Root", "lfemur ", ""))] = rng.choice(("Hips", {"head": "Head"}, 3))
    elif kind == 4:
        table.pop(rng.choice(list(table)))
    elif kind == 5:  # joints swapped: a mapping that resolves, wrongly
        a, b = rng.sample([k for k in table if isinstance(table[k], str)], 2)
        table[a], table[b] = table[b], table[a]
    else:
        table["ends"] = {rng.choice(("head", "lfoot", "root")): rng.choice(("Hips", "Head", "LeftFoot:end", "x"))}
    return _toml(table) if toml else json.dumps(table)


def _toml(table: dict) -> str:
    """A table as TOML: strings and lists as JSON literals, tables as sections (None left out)."""
    def literal(v):
        return json.dumps(v) if not isinstance(v, bool) else str(v).lower()
    plain = [f"{json.dumps(k)} = {literal(v)}" for k, v in table.items() if not isinstance(v, dict) and v is not None]
    sections = [f"[{json.dumps(k)}]\n" + "".join(f"{json.dumps(a)} = {literal(b)}\n" for a, b in v.items() if b is not None)
                for k, v in table.items() if isinstance(v, dict)]
    return "\n".join(plain) + "\n" + "\n".join(sections)


_ODD_NUMBERS = (0.0, -1.0, 1e-300, 1e300, -1e300, float("nan"), float("inf"), -float("inf"), 2.0 ** 31 - 1, -2.0 ** 31)


def _whole(value: float, lo: int, hi: int) -> int | None:
    """``value`` clamped to ``lo … hi`` as an integer; ``None`` for a NaN or an infinity."""
    return int(max(lo, min(hi, value))) if math.isfinite(value) else None


def _fbx_structure(rng: random.Random, tree) -> None:
    """One mutation of an FBX node tree (:mod:`tests.oracles.fbx_tree`, in place) that knows the format:
    a scalar property an odd value (a unit scale, a frame rate, a rest rotation, an object id), an array
    (key times, key values, attribute flags) odd values, cut short, emptied or reversed, a name or string
    emptied, repeated or made long, a node dropped or repeated, a connection to a missing or its own object."""
    import numpy as np

    places = [(parent, node) for parent in tree.walk() for node in parent.children]
    kind = rng.randrange(6)
    if kind < 2:
        props = [(n, i) for _, n in places for i, (code, _) in enumerate(n.props)
                 if (code in b"fdli" if kind else code in b"YCIFDL")]
        if not props:
            return
        node, i = rng.choice(props)
        code, value = node.props[i]
        if kind == 0:
            odd = rng.choice(_ODD_NUMBERS)
            if code in b"YIL":
                bits = {b"Y": 15, b"I": 31, b"L": 63}[code]
                odd = _whole(odd, -2 ** bits, 2 ** bits - 1)
                if odd is None:
                    odd = rng.choice((0, -1, 2 ** bits - 1))
            elif code == b"C":
                odd = bool(odd)
            node.props[i] = (code, odd)
            return
        how = rng.randrange(4)
        if how == 0 and len(value):
            value = value.copy()
            odd = rng.choice(_ODD_NUMBERS)
            at = rng.randrange(len(value))
            if value.dtype.kind == "i":  # an integer array: the odd value within its type's range
                info = np.iinfo(value.dtype)
                odd = _whole(odd, info.min, info.max)
                odd = -1 if odd is None else odd
            elif value.dtype.kind == "b":
                odd = bool(odd)
            value[at] = odd
        elif how == 1:
            value = value[:rng.randrange(len(value) + 1)]
        elif how == 2:
            value = value[::-1].copy()
        else:
            value = value[:0]
        node.props[i] = (code, value)
    elif kind == 2:
        strings = [(n, i) for _, n in places for i, (code, _) in enumerate(n.props) if code == b"S"]
        if strings:
            node, i = rng.choice(strings)
            other = rng.choice(strings)
            node.props[i] = (b"S", rng.choice((b"", other[0].props[other[1]][1], b"x" * 10_000, b"\x00\x01Model",
                                               bytes(rng.randrange(256) for _ in range(8)))))
    elif kind == 3:
        parent, node = rng.choice(places)
        if rng.random() < 0.5:
            parent.children.remove(node)
        else:
            parent.children.insert(parent.children.index(node), node)
    else:
        links = [n for _, n in places if n.name == b"C" and len(n.props) >= 3]
        if links:
            link = rng.choice(links)
            ids = [v for _, v in link.props[1:3]]
            link.props[rng.choice((1, 2))] = (b"L", rng.choice((0, -1, ids[0], ids[1], 2 ** 62)))


def glb_bytes(doc: dict, blob: bytes) -> bytes:
    text = json.dumps(doc).encode()
    text += b" " * (-len(text) % 4)
    blob += b"\0" * (-len(blob) % 4)
    chunks = struct.pack("<I4s", len(text), b"JSON") + text + struct.pack("<I4s", len(blob), b"BIN\0") + blob
    return struct.pack("<4sII", b"glTF", 2, 12 + len(chunks)) + chunks


# ------------------------------------------------------------------------------------------------ a worker

class _Timeout(BaseException):
    """The case's time is up (raised by the interval timer, not catchable as an Exception)."""


class Worker:
    """The sources, warmed up once; then cases, each in a fresh folder."""

    def __init__(self, seed: int):
        warnings.simplefilter("ignore")
        from smofinder.motions import load
        from smofinder.demo import unpack_demo_library
        from smofinder.formats.asf import read_asf
        from smofinder.kinematics.mapping import to_toml
        from tests.oracles.gltf_writer import write_gltf
        from tests.unit import synth
        from tests.unit import test_fuzz

        self.seed, self.fuzz = seed, test_fuzz
        self.base = Path(tempfile.mkdtemp(prefix="worker-", dir=os.environ.get("SMOFINDER_FUZZ_DIR")))
        self.folder, self.outside = "", []
        signal.signal(signal.SIGALRM, self._alarm)
        library = unpack_demo_library(self.base / "demo")
        asf = library / "16" / "16.asf"
        amc = (library / "16" / "16_01.amc").read_bytes()
        amc = amc[:re.search(rb"(?m)^61\s*$", amc).start()]
        self.asf, self.amc, self.skeleton = asf.read_bytes(), amc, read_asf(asf)
        self.bvhs = [synth.bvh_text("walk", 40, 7, tpose=True), synth.bvh_text("run", 40, 8)]
        src = self.base / "src"
        src.mkdir()
        (src / "take.bvh").write_text(synth.bvh_text("walk", 20, 3))
        sk, motion = load.read_bvh(src / "take.bvh")
        self.take = (src / "take.bvh").read_bytes()
        self.mapping = {k: v for k, v in _toml_table(to_toml(sk, sk.mapping)).items()}
        write_gltf(sk, motion, src / "take.gltf")
        self.gltf = json.loads((src / "take.gltf").read_text())
        uri = self.gltf["buffers"][0]["uri"]
        self.blob = base64.b64decode(uri.split(",", 1)[1])
        from tests.oracles import fbx_tree
        self.fbx_tree = fbx_tree
        self.fbx, self.fbx_mapping = FBX_SOURCE.read_bytes(), FBX_MAPPING.read_bytes()
        for reader in READERS:  # every reader and lazy import once, the sources unchanged, before the audit hook
            folder = self.base / f"warm-up-{reader}"
            folder.mkdir()
            assert self.run(reader, self.source(reader, folder), folder) == "accepted", reader
        self.allowed = tuple({os.path.realpath(p) for p in (sys.prefix, sys.base_prefix, sys.exec_prefix)})
        self.package = os.path.realpath(ROOT / "smofinder") + os.sep
        sys.addaudithook(self._audit)
        vm = int(next(line.split()[1] for line in open("/proc/self/status") if line.startswith("VmSize"))) * 1024
        resource.setrlimit(resource.RLIMIT_AS, (vm + CASE_BYTES, vm + CASE_BYTES))

    def _alarm(self, *_):
        raise _Timeout()

    def _audit(self, event: str, args: tuple) -> None:
        if event != "open" or not self.folder or not isinstance(args[0], (str, bytes)):
            return
        path = os.path.realpath(os.fsdecode(args[0]))
        if path.startswith(self.folder + os.sep) or path.startswith(self.allowed):
            return
        if path.startswith(self.package) and (path.endswith(".py") or f"{os.sep}__pycache__" in path):
            return  # numba compiling or caching a kernel for a new type (its source and cache files)
        self.outside.append(path)

    def source(self, reader: str, folder: Path) -> Path:
        """The files of ``reader``'s source as they are, written to ``folder``; the file to read first."""
        main = folder / {"bvh": "case.bvh", "asf": "case.asf", "amc": "case.amc", "gltf": "case.glb",
                         "fbx": "case.fbx", "mapping": "case.toml"}[reader]
        main.write_bytes({"bvh": self.bvhs[0].encode(), "asf": self.asf, "amc": self.amc, "fbx": self.fbx,
                          "gltf": glb_bytes(_without_uri(self.gltf), self.blob), "mapping": _toml(self.mapping).encode()}[reader])
        (folder / "fbx.toml").write_bytes(self.fbx_mapping)
        (folder / "good.amc").write_bytes(self.amc)
        (folder / "take.bvh").write_bytes(self.take)
        return main

    def files(self, reader: str, number: int, folder: Path) -> tuple[Path, dict[Path, bytes]]:
        """Case ``number`` of ``reader``: its files, written to ``folder``; the file to read first."""
        rng = random.Random(f"{self.seed}:{reader}:{number}")
        structured = rng.random() < 0.5
        out: dict[Path, bytes] = {}
        if reader == "bvh":
            text = rng.choice(self.bvhs)
            data = _bvh_structure(rng, text).encode("latin-1") if structured else self.fuzz.mutate(rng, text.encode())[0]
            main = folder / "case.bvh"
        elif reader in ("asf", "amc"):
            data = self.fuzz.mutate(rng, self.asf if reader == "asf" else self.amc)[0]
            main = folder / f"case.{reader}"
            if reader == "asf":
                out[folder / "good.amc"] = self.amc
        elif reader == "gltf":
            doc = json.loads(json.dumps(self.gltf))
            form = rng.choice(("gltf", "bin", "glb"))
            if form == "bin":
                doc["buffers"][0]["uri"] = "take.bin"
                out[folder / "take.bin"] = self.blob
            for _ in range(rng.choice((1, 1, 1, 2))):
                try:
                    _gltf_structure(rng, doc)
                except (TypeError, KeyError, AttributeError, IndexError, ValueError):
                    pass  # a mutation that does not fit what an earlier one left (a list made a number)
            blob = self.blob
            if form == "glb" and rng.random() < 0.3:
                blob = self.fuzz.mutate(rng, blob)[0]
            data = glb_bytes(_without_uri(doc), blob) if form == "glb" else json.dumps(doc).encode()
            if not structured:
                data = self.fuzz.mutate(rng, data)[0]
            main = folder / ("case.glb" if form == "glb" else "case.gltf")
        elif reader == "fbx":
            if structured:
                tree = self.fbx_tree.read(self.fbx)
                for _ in range(rng.choice((1, 1, 2, 3))):
                    _fbx_structure(rng, tree)
                data = self.fbx_tree.write(tree)
            else:
                data = self.fuzz.mutate(rng, self.fbx)[0]
            main = folder / "case.fbx"
            out[folder / "fbx.toml"] = self.fbx_mapping
        else:
            toml = rng.random() < 0.5
            table = json.loads(json.dumps(self.mapping))
            text = _mapping_structure(rng, table, toml) if structured else (_toml(table) if toml else json.dumps(table))
            data = text.encode("utf-8", "surrogatepass") if structured else self.fuzz.mutate(rng, text.encode())[0]
            main = folder / ("case.toml" if toml else "case.json")
            out[folder / "take.bvh"] = self.take
        out[main] = data
        for path, content in out.items():
            path.write_bytes(content)
        return main, out

    def run(self, reader: str, main: Path, folder: Path) -> str:
        """Read the case (and its features): ``accepted`` or raises."""
        import numpy as np

        import smofinder
        from smofinder.motions import load
        from smofinder.formats.amc import read_amc
        from smofinder.formats.asf import read_asf
        from smofinder.kinematics.rigs import load_mapping

        if reader == "asf":
            sk = read_asf(main)
            motion = read_amc(folder / "good.amc", sk)
        elif reader == "amc":
            sk, motion = self.skeleton, read_amc(main, self.skeleton)
        elif reader == "mapping":
            load_mapping(main)
            sk, motion = load.read_bvh(folder / "take.bvh", mapping_file=main)
        elif reader == "fbx":  # the source's mapping given: the automatic one needs the whole take (FBX_MAPPING)
            sk, motion = load.read_bvh(main, mapping_file=folder / "fbx.toml")
        else:
            sk, motion = load.read_bvh(main)
        f = smofinder.features(sk, motion, "angles28")
        if not np.isfinite(f).all():
            raise _NotFinite()
        return "accepted"

    def case(self, reader: str, number: int) -> dict:
        folder = self.base / f"case-{reader}-{number}"
        folder.mkdir()
        main, files = self.files(reader, number, folder)
        self.folder, self.outside = os.path.realpath(folder), []
        t0 = time.perf_counter()
        signal.setitimer(signal.ITIMER_REAL, CASE_SECONDS)
        try:
            outcome, kind = self.run(reader, main, folder), ""
        except _Timeout:
            outcome, kind = "hang", ""
        except MemoryError:
            outcome, kind = "memory", ""
        except _NotFinite:
            outcome, kind = "other", "features not finite, not refused"
        except Exception as e:
            named = any(str(p) in str(e) for p in files)
            outcome = "refused" if isinstance(e, ValueError) and named else "other"
            kind = f"{type(e).__name__}{'' if named else ' naming no file'}: {' '.join(str(e).split())[:200]}"
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            self.folder = ""
        seconds = time.perf_counter() - t0
        for path in files:
            path.unlink()
        for extra in folder.iterdir():
            extra.unlink()
        folder.rmdir()
        return {"reader": reader, "number": number, "outcome": outcome, "kind": kind,
                "seconds": round(seconds, 3), "outside": sorted(set(self.outside))[:5]}


class _NotFinite(Exception):
    pass


def _without_uri(doc: dict) -> dict:
    """A GLB's document: its first buffer is the binary chunk (a URI a mutation gave it kept)."""
    doc = json.loads(json.dumps(doc))
    if doc.get("buffers") and isinstance(doc["buffers"], list) and isinstance(doc["buffers"][0], dict):
        if doc["buffers"][0].get("uri", "").startswith("data:"):
            doc["buffers"][0].pop("uri")
    return doc


def _toml_table(text: str) -> dict:
    import tomllib
    return tomllib.loads(text)


def worker_main(seed: int) -> None:
    """Read ``reader number`` lines on stdin, answer one JSON line each on stdout."""
    worker = Worker(seed)
    out = sys.stdout
    sys.stdout = sys.stderr  # anything a reader prints stays off the answers
    print("ready", file=out, flush=True)
    for line in sys.stdin:
        reader, number = line.split()
        print(json.dumps(worker.case(reader, int(number))), file=out, flush=True)


# ------------------------------------------------------------------------------------------------ the pool

class _Process:
    def __init__(self, seed: int):
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        self.proc = subprocess.Popen([sys.executable, "-m", "bench.fuzz", "--worker", "--seed", str(seed)], cwd=ROOT,
                                     env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                     text=True, bufsize=1)
        if self.proc.stdout.readline().strip() != "ready":
            raise RuntimeError("a fuzz worker did not start")
        self.job: tuple[str, int] | None = None
        self.since = 0.0

    def send(self, job: tuple[str, int]) -> None:
        self.job, self.since = job, time.monotonic()
        self.proc.stdin.write(f"{job[0]} {job[1]}\n")
        self.proc.stdin.flush()

    def kill(self) -> None:
        self.proc.kill()
        self.proc.wait()


def run_cases(readers: list[str], cases: int, seed: int = SEED, jobs: int = 2, log: str | None = None) -> list[dict]:
    """Run cases ``0 … cases-1`` of each reader in ``jobs`` worker processes (their files
    in a temporary folder, removed after); one result per case, each also a line of ``log``."""
    todo = [(r, n) for n in range(cases) for r in readers]
    todo.reverse()
    results: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="smofinder-fuzz-") as scratch:
        os.environ["SMOFINDER_FUZZ_DIR"] = scratch
        try:
            _run_pool(todo, seed, jobs, results, open(log, "a") if log else None)
        finally:
            os.environ.pop("SMOFINDER_FUZZ_DIR")
    return results


def _run_pool(todo: list[tuple[str, int]], seed: int, jobs: int, results: list[dict], log) -> None:
    pool = [_Process(seed) for _ in range(min(jobs, len(todo)))]
    try:
        while todo or any(p.job for p in pool):
            for p in pool:
                if p.job is None and todo:
                    p.send(todo.pop())
            busy = [p for p in pool if p.job]
            ready, _, _ = select.select([p.proc.stdout for p in busy], [], [], 1.0)
            for p in busy:
                if p.proc.stdout in ready:
                    line = p.proc.stdout.readline()
                    if line:
                        results.append(json.loads(line))
                    else:  # died (a crash, or killed by the memory limit outside Python)
                        results.append({"reader": p.job[0], "number": p.job[1], "outcome": "other",
                                        "kind": f"worker died (rc {p.proc.wait()})", "seconds": 0, "outside": []})
                        pool[pool.index(p)] = p = _Process(seed)
                    p.job = None
                    if log:
                        log.write(json.dumps(results[-1]) + "\n")
                        log.flush()
                elif time.monotonic() - p.since > KILL_SECONDS:
                    results.append({"reader": p.job[0], "number": p.job[1], "outcome": "hang",
                                    "kind": f"killed after {KILL_SECONDS:.0f} s", "seconds": KILL_SECONDS, "outside": []})
                    p.kill()
                    pool[pool.index(p)] = _Process(seed)
    finally:
        for p in pool:
            p.kill()


def summary(results: list[dict]) -> dict[str, dict]:
    """Per reader: cases, accepted, refused, other, hang, memory, outside, slowest and the other kinds."""
    out: dict[str, dict] = {}
    for r in results:
        s = out.setdefault(r["reader"], {"cases": 0, "accepted": 0, "refused": 0, "other": 0, "hang": 0, "memory": 0,
                                         "outside": 0, "slowest": 0.0, "kinds": Counter(), "examples": []})
        s["cases"] += 1
        s[r["outcome"]] += 1
        s["outside"] += bool(r["outside"])
        s["slowest"] = max(s["slowest"], r["seconds"])
        if r["outcome"] not in ("accepted", "refused") or r["outside"]:
            s["kinds"][("opened outside, " if r["outside"] else "") + r["outcome"] + " " + r["kind"][:60]] += 1
            if len(s["examples"]) < 10:
                s["examples"].append(f"{r['reader']}#{r['number']}: {r['outcome']} {r['kind'][:200]} {r['outside']}")
    return out


def run(quick: bool = False, cases: int | None = None, seed: int = SEED, jobs: int = 2,
        readers: tuple[str, ...] = READERS, log: str | None = None) -> dict:
    from .common import append_results, table

    cases = cases or (200 if quick else 10_000)
    t0 = time.perf_counter()
    results = run_cases(list(readers), cases, seed, jobs, log)
    seconds = time.perf_counter() - t0
    s = summary(results)
    rows = [[r, f"{v['cases']:,}", f"{v['accepted']:,}", f"{v['refused']:,}", v["other"], v["hang"], v["memory"],
             v["outside"], f"{v['slowest']:.2f}"] for r, v in s.items()]
    body = (f"Seed {seed}, {cases:,} cases per reader (half of them structure-aware), {jobs} worker processes, "
            f"{CASE_SECONDS:.0f} s and {CASE_BYTES // 2**30} GB per case, an audit hook on every open; "
            f"{seconds / 60:.0f} min.\n\n"
            + table(["reader", "cases", "accepted", "refused (named ValueError)", "other exceptions", "hangs",
                     "memory", "opened outside", "slowest case s"], rows))
    kinds = [f"- {r}: {k} ({n})" for r, v in s.items() for k, n in v["kinds"].most_common(8)]
    if kinds:
        body += "\n\nNot clean:\n\n" + "\n".join(kinds)
    append_results("Fuzzing the readers", body, quick)
    return s


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.fuzz")
    parser.add_argument("--cases", type=int, default=None)
    parser.add_argument("--seed", type=int, default=SEED)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--readers", default=",".join(READERS))
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--log", help="append each case's result to this file (JSON lines)")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        worker_main(args.seed)
        return 0
    s = run(args.quick, args.cases, args.seed, args.jobs, tuple(args.readers.split(",")), args.log)
    for v in s.values():
        for line in v["examples"]:
            print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
