"""Shards and manifest: readable with plain h5py/json as docs/storage.md documents,
and docs/storage.md documents everything they hold (the test fails when a dataset,
attribute or key is missing from the docs, or documented but not written)."""
from __future__ import annotations

import json
import re
from pathlib import Path

import h5py
import numpy as np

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
        # read a motion's landmarks with plain h5py, as docs/storage.md shows
        names = f["motions/name"].asstr()[...]
        first, count = f["motions/lm_start"][0], f["motions/lm_count"][0]
        lm = f["landmarks/features"][first:first + count]
        assert lm.dtype == np.float32 and lm.shape == (count, len(f.attrs["feature_columns"]))
        assert (f["landmarks/motion"][first:first + count] == 0).all()
        spans = f["landmarks/span"][first:first + count]
        assert spans.sum() == f["motions/n_frames"][0]
        assert f["motions/sha256"].asstr()[0] and len(names) == len(f["motions/id"])
    shard = Shard(path)
    assert len(shard.spec.feature_bones) == 28 and len(shard.spec.weights) == len(shard.spec.feature_columns)
    np.testing.assert_allclose(shard.spec.weights.sum(), 1.0)
    assert shard.tree.size == shard.n_landmarks


def test_manifest_matches_its_documentation(cmu_index):
    raw = json.loads((cmu_index.directory / "manifest.json").read_text())
    assert set(raw) == _tables()["manifest"]
    assert raw["format"] == "smofinder-manifest" and raw["format_version"] == 1
    for entry in raw["shards"]:
        assert set(entry) == {"file", "sha256", "bytes", "motions", "landmarks"}
        assert (cmu_index.directory / entry["file"]).stat().st_size == entry["bytes"]
