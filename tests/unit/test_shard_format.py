"""Shard format 2 stores the M-tree's projection tables, so that opening a
shard computes nothing, and format 3 the motions' frame samples for the
query's second stage; shards of formats 1 and 2 still open and answer (from
the first stage alone), and the next reindex rewrites them in format 3."""
from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

import smofinder
from smofinder.index.manifest import file_sha256
from smofinder.index.mtree import TABLE_NAMES, MTree
from smofinder.index.shard import FORMAT_VERSION, Shard
from tests.unit import synth


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("fmt")
    motions = synth.write_library(root / "lib", per_type=1, seed=11, subject="01", frames=(200, 300))
    shards = root / "shards"
    report = smofinder.build_index(root / "lib", shards, jobs=1, shard_landmarks=60)
    assert not report.failures and report.shards >= 2
    clips = [(m.path, 20, 140) for m in motions[:3]]
    return root / "lib", shards, clips


def _answers(shards, clips):
    with smofinder.open_index(shards) as index:
        return [[(m.path, m.start, m.end, m.distance) for m in index.query(p, a, b, k=5)] for p, a, b in clips]


def _answers_first_stage(shards, clips):
    with smofinder.open_index(shards) as index:
        return [[(m.path, m.start, m.end, m.distance) for m in index.query(p, a, b, k=5, refine=False)]
                for p, a, b in clips]


def _downgrade(shards, version: int) -> None:
    """Rewrite every shard as format 2 (no frame samples) or 1 (no projection
    tables either) and fix the manifest's checksums."""
    manifest = json.loads((shards / "manifest.json").read_text())
    for entry in manifest["shards"]:
        path = shards / entry["file"]
        with h5py.File(path, "r+") as f:
            del f["frames"]
            if version == 1:
                for name in TABLE_NAMES:
                    del f["mtree"][name]
            f.attrs["format_version"] = version
        entry["sha256"], entry["bytes"] = file_sha256(path), path.stat().st_size
    (shards / "manifest.json").write_text(json.dumps(manifest))


def test_a_new_shard_stores_the_tables_the_search_would_compute(built):
    _, shards, _ = built
    for path in sorted(shards.glob("shard-*.h5")):
        shard = Shard(path)
        assert shard.format_version == FORMAT_VERSION == 3
        with h5py.File(path) as f:
            stored = {name: f["mtree"][name][...] for name in TABLE_NAMES}
            arrays = {k: v[...] for k, v in f["mtree"].items() if k not in TABLE_NAMES}
        recomputed = MTree.from_arrays(shard.scaled, arrays).tables()  # without the stored tables
        for name in TABLE_NAMES:
            np.testing.assert_array_equal(stored[name], recomputed[name], err_msg=name)
        q = shard.scaled[len(shard.scaled) // 2] + 0.01
        fresh = MTree.from_arrays(shard.scaled, arrays)
        for a, b in zip(shard.tree.knn_query(q, 7), fresh.knn_query(q, 7)):
            np.testing.assert_array_equal(a, b)


def test_damaged_stored_tables_are_refused(built, tmp_path):
    _, shards, _ = built
    path = sorted(shards.glob("shard-*.h5"))[0]
    copy = tmp_path / path.name
    copy.write_bytes(path.read_bytes())
    with h5py.File(copy, "r+") as f:
        data = f["mtree"]["entry_proj"][...]
        del f["mtree"]["entry_proj"]
        f["mtree"]["entry_proj"] = data[:-1]
    with pytest.raises(smofinder.errors.ShardError, match="damaged shard.*entry_proj"):
        Shard(copy)


@pytest.mark.parametrize("version", [1, 2])
def test_older_shards_answer_from_the_first_stage_and_reindex_upgrades_them(built, tmp_path, version):
    lib, shards, clips = built
    before, first_stage = _answers(shards, clips), _answers_first_stage(shards, clips)
    old = tmp_path / "old"
    old.mkdir()
    for p in shards.iterdir():
        (old / p.name).write_bytes(p.read_bytes())
    _downgrade(old, version)
    assert {Shard(p).format_version for p in old.glob("shard-*.h5")} == {version}
    assert all(Shard(p).samples is None for p in old.glob("shard-*.h5"))
    assert _answers(old, clips) == first_stage
    report = smofinder.reindex(lib, old, jobs=1, shard_landmarks=60)
    assert report.upgraded == report.retired >= 2 and report.added == report.removed == 0
    assert report.replaced == report.motions  # read again from the files: the samples come from there
    assert {Shard(p).format_version for p in old.glob("shard-*.h5")
            if p.name in {s["file"] for s in json.loads((old / "manifest.json").read_text())["shards"]}} == {3}
    assert _answers(old, clips) == before
    assert not smofinder.reindex(lib, old, jobs=1, shard_landmarks=60).changed  # nothing left to do
