"""Shards and manifest: readable with plain h5py/json as docs/storage.md documents,
and docs/storage.md documents everything they hold (the test fails when a dataset,
attribute or key is missing from the docs, or documented but not written)."""
from __future__ import annotations

import json
import re
from pathlib import Path

import h5py
import numpy as np
import xxhash

from smofinder.index.manifest import file_checksum
from smofinder.index.shard import FORMAT_VERSION, Shard

README = Path(__file__).resolve().parents[2] / "docs" / "storage.md"


def _tables() -> dict[str, set[str]]:
    text = README.read_text()
    out, current = {}, None
    for line in text.splitlines():
        if line.startswith("Root attributes") or line.startswith("Group `/"):
            current = "attrs" if line.startswith("Root") else line.split("`")[1]
            out[current] = set()
        elif re.match(r"#+ `manifest\.json`", line):
            current = "manifest"
            out[current] = set()
        elif line.startswith("#"):
            current = None
        elif current and (m := re.match(r"\| `([^`]+)` \|", line)):
            out[current].add(m.group(1))
    return out


def test_shard_matches_its_documentation(cmu_index):
    docs = _tables()
    path = cmu_index.directory / cmu_index.manifest.shards[0].file
    with h5py.File(path, "r") as f:
        assert set(f.attrs) == docs["attrs"]
        assert set(f) == {"motions", "landmarks", "mtree", "frames"}
        for group in ("motions", "landmarks", "mtree"):
            assert set(f[group]) == docs[f"/{group}"], group
        assert f.attrs["format"] == "smofinder-shard" and f.attrs["format_version"] == FORMAT_VERSION
        first, count = f["motions/lm_start"][0], f["motions/lm_count"][0]
        names = f["motions/name"].asstr()[...]
        assert (f["landmarks/motion"][first:first + count] == 0).all()
        spans = f["landmarks/span"][first:first + count]
        assert spans.sum() == f["motions/n_frames"][0]
        assert f["motions/sha256"].asstr()[0] and len(names) == len(f["motions/id"])
    shard = Shard(path)
    # the page's example reads the first motion's landmarks with plain h5py: run it on this shard
    example = re.search(r"```python\n(.*?)```", README.read_text(), re.S).group(1)
    seen: dict = {}
    exec(example.replace("shards/shard-1a2b3c4d5e6f.h5", str(path)), seen)
    assert seen["landmarks"].dtype == np.float32 and seen["landmarks"].shape == (count, len(shard.spec.weights))
    np.testing.assert_array_equal(seen["landmarks"], shard.features[first:first + count])
    assert len(shard.spec.feature_bones) == 28 and len(shard.spec.weights) == len(shard.spec.feature_columns)
    np.testing.assert_allclose(shard.spec.weights.sum(), 1.0)
    assert shard.tree.size == shard.n_landmarks


def test_manifest_matches_its_documentation(cmu_index):
    raw = json.loads((cmu_index.directory / "manifest.json").read_text())
    assert set(raw) == _tables()["manifest"]
    assert raw["format"] == "smofinder-manifest" and raw["format_version"] == 2
    for entry in raw["shards"]:
        assert set(entry) == {"file", "checksum", "bytes", "motions", "landmarks"}
        assert (cmu_index.directory / entry["file"]).stat().st_size == entry["bytes"]
        assert entry["checksum"] == file_checksum(cmu_index.directory / entry["file"])
        # the page's definition: XXH3-128 of the file's bytes, as the xxhash package writes it
        digest = xxhash.xxh3_128((cmu_index.directory / entry["file"]).read_bytes()).hexdigest()
        assert entry["checksum"] == f"xxh3_128:{digest}"
