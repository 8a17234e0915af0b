"""docs/storage.md names exactly what an index holds, with the right types.

A tiny index of the demo library that ships in the package (no shared data
needed) is opened with plain h5py and json, and compared with the tables of
docs/storage.md: the root attributes of a shard, the datasets of /motions,
/landmarks, /mtree and /frames, the keys of manifest.json (first column, in
backticks), their dtypes and shapes where the table gives them, and the
format version numbers the page states."""
from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np
import pytest

import smofinder
from smofinder.demo import unpack_demo_library

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "storage.md"
ROW = re.compile(r"^\| `([^`]+)` \| ([^|]*) \| (.*) \|\s*$")
SHAPE = re.compile(r"`\(([^)]*)\)`")
DTYPES = {"int64": np.int64, "float64": np.float64, "float32": np.float32, "bool": np.bool_, "uint16": np.uint16}
JSON_TYPES = {"str": str, "int": int, "float": float, "list": list, "dict": dict, "bool": bool}
GROUP_SHAPES = {"/motions": ("n_motions",), "/landmarks": ("n_landmarks",)}  # stated above each table


@dataclass
class Row:
    name: str
    type: str  # the second column: 'int64', 'str array', 'float64 `(D,)`', …
    meaning: str

    @property
    def base(self) -> str:
        return self.type.split("`")[0].strip()

    @property
    def shape(self) -> tuple[str, ...] | None:
        m = SHAPE.search(self.type)
        return None if m is None else tuple(s.strip() for s in m.group(1).split(",") if s.strip())


def _tables() -> dict[str, dict[str, Row]]:
    """"manifest", "attrs" and each shard group -> name -> row."""
    out: dict[str, dict[str, Row]] = {}
    current = None
    for line in DOC.read_text(encoding="utf-8").splitlines():
        if re.match(r"#+ `manifest\.json`", line):
            current = "manifest"
        elif line.startswith("Root attributes"):
            current = "attrs"
        elif m := re.match(r"Group `(/\w+)`", line):
            current = m.group(1)
        elif line.startswith("#"):
            current = None
        elif current and (m := ROW.match(line)):
            out.setdefault(current, {})[m.group(1)] = Row(m.group(1), m.group(2).strip(), m.group(3).strip())
    return out


def _version(pattern: str) -> int:
    m = re.search(pattern, DOC.read_text(encoding="utf-8"))
    assert m, f"docs/storage.md does not state {pattern!r}"
    return int(m.group(1))


@pytest.fixture(scope="module")
def library(tmp_path_factory) -> Path:
    """The demo library of the package: a dozen CMU trials with their skeletons."""
    return unpack_demo_library(tmp_path_factory.mktemp("storage-doc-library"))


@pytest.fixture(scope="module")
def index(library, tmp_path_factory) -> Path:
    shards = tmp_path_factory.mktemp("storage-doc") / "shards"
    report = smofinder.build_index(library, shards, jobs=1)
    assert not report.failures, report.failures
    return shards


@pytest.fixture(scope="module")
def manifest(index) -> dict:
    return json.loads((index / "manifest.json").read_text())


def test_the_page_has_every_table():
    assert set(_tables()) == {"manifest", "attrs", "/motions", "/landmarks", "/mtree", "/frames"}


def test_manifest_keys_and_types(manifest):
    table = _tables()["manifest"]
    assert set(manifest) == set(table), "manifest.json keys differ from the table of docs/storage.md"
    for name, row in table.items():
        assert isinstance(manifest[name], JSON_TYPES[row.type]), (name, row.type, manifest[name])
    shard_keys = set(re.findall(r"`(\w+)`", table["shards"].meaning))
    for entry in manifest["shards"]:
        assert set(entry) == shard_keys, "the keys of a manifest's shard entry differ from docs/storage.md"
    assert manifest["retired"] == []  # a new index has retired nothing


def test_retired_entries(library, tmp_path):
    """A second build of the same folder retires the first one's shard: its entry has the documented keys."""
    shards = tmp_path / "shards"
    for _ in range(2):
        smofinder.build_index(library, shards, jobs=1)
    retired = json.loads((shards / "manifest.json").read_text())["retired"]
    documented = set(re.findall(r"`(\w+)`", _tables()["manifest"]["retired"].meaning.split("(")[0]))
    assert retired and all(set(entry) == documented for entry in retired), (retired, documented)


def test_manifest_format_and_version(manifest):
    table = _tables()["manifest"]
    assert manifest["format"] == json.loads(table["format"].meaning.strip("`"))
    assert manifest["format_version"] == int(table["format_version"].meaning)
    assert manifest["format_version"] == _version(r"`manifest\.json` \(format version (\d+)\)")


def _shards(index: Path, manifest: dict) -> list[Path]:
    paths = [index / entry["file"] for entry in manifest["shards"]]
    assert paths and all(re.fullmatch(r"shard-[0-9a-f]{12}\.h5", p.name) for p in paths), paths
    return paths


def test_shard_root_attributes(index, manifest):
    table = _tables()["attrs"]
    for path in _shards(index, manifest):
        with h5py.File(path, "r") as f:
            attrs = dict(f.attrs)
        assert set(attrs) == set(table), f"{path.name}: root attributes differ from docs/storage.md"
        dim = len(attrs["feature_columns"])
        for name, row in table.items():
            value = attrs[name]
            if row.base == "str":
                assert isinstance(value, str), (name, type(value))
            elif row.base == "str array":
                assert isinstance(value, np.ndarray) and all(isinstance(v, str) for v in value.tolist()), name
            else:
                assert np.asarray(value).dtype == DTYPES[row.base], (name, np.asarray(value).dtype, row.base)
            if row.shape == ("D",):
                assert np.shape(value) == (dim,), (name, np.shape(value))
        assert attrs["format"] == json.loads(table["format"].meaning.strip("`"))
        assert attrs["format_version"] == int(table["format_version"].meaning)
        assert attrs["format_version"] == _version(r"Shard files \([^)]*format version (\d+)\)")
        np.testing.assert_allclose(attrs["weights"].sum(), 1.0)


@pytest.mark.parametrize("group", ["/motions", "/landmarks", "/mtree", "/frames"])
def test_shard_datasets(index, manifest, group):
    table = _tables()[group]
    for entry, path in zip(manifest["shards"], _shards(index, manifest)):
        with h5py.File(path, "r") as f:
            assert set(f) == {"motions", "landmarks", "mtree", "frames"}
            datasets = {name: (ds.dtype, ds.shape) for name, ds in f[group].items()}
            meta = f["mtree/meta"][...]
            dim = len(f.attrs["feature_columns"])
        assert set(datasets) == set(table), f"{path.name}: datasets of {group} differ from docs/storage.md"
        sizes = {"n_motions": entry["motions"], "n_landmarks": entry["landmarks"], "D": dim}
        if group == "/frames":
            with h5py.File(path, "r") as f:
                count, stride = f["frames/count"][...], f["frames/stride"][...]
                n_frames = f["motions/n_frames"][...]
            np.testing.assert_array_equal(count, -(-n_frames // stride))  # ⌈n_frames / stride⌉
        for name, row in table.items():
            dtype, shape = datasets[name]
            if row.base == "str":
                assert h5py.check_string_dtype(dtype) is not None, (group, name, dtype)
            else:
                assert dtype == DTYPES[row.base], (group, name, dtype, row.base)
            symbols = row.shape or GROUP_SHAPES.get(group)
            if symbols is None:
                continue
            assert len(shape) == len(symbols), (group, name, shape, symbols)
            for size, symbol in zip(shape, symbols):
                expected = int(symbol) if symbol.isdigit() else sizes.setdefault(symbol, size)
                assert size == expected, (group, name, shape, symbols, sizes)
        if group == "/mtree":
            assert meta[0] == _version(r"M-tree format version is (\d+)")
            assert meta[2] == entry["landmarks"]
