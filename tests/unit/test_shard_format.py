"""Shard format 2 stores the M-tree's projection tables, so that opening a
shard computes nothing, format 3 the motions' frame samples for the query's
second stage, and format 4 the landmarks' points in the tree's entry order
(memory-mapped at open) instead of their unscaled features; shards of
formats 1 to 3 under a manifest of format 1 (the index as older versions
wrote it) still open and answer (formats 1 and 2 from the first stage alone),
and the next reindex rewrites them in format 4."""
from __future__ import annotations

import dataclasses
import json
import mmap
import subprocess
import sys

import h5py
import numpy as np
import pytest

import smofinder
from smofinder.index.manifest import file_sha256
from smofinder.index.mtree import TABLE_NAMES, MTree
from smofinder.index.shard import FORMAT_VERSION, Shard, shard_layout
from smofinder.pipeline.lifecycle import build_from_records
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


def _answers_on_landmarks(shards, clips):
    """The answers of the first stage alone as a shard without frame samples
    gives them: scored on the landmarks."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Shard, "samples", property(lambda self: None))
        with smofinder.open_index(shards) as index:
            return [[(m.path, m.start, m.end, m.distance) for m in index.query(p, a, b, k=5)] for p, a, b in clips]


def _buffer(array: np.ndarray):
    """What an array's memory belongs to, past the arrays it is a view of."""
    while isinstance(array, np.ndarray):
        array = array.base
    return array.obj if isinstance(array, memoryview) else array


def _downgrade(shards, version: int) -> None:
    """Rewrite every shard as format 3 (the unscaled features instead of the
    points), 2 (no frame samples either) or 1 (no projection tables either),
    and the manifest as format 1 (SHA-256 checksums)."""
    manifest = json.loads((shards / "manifest.json").read_text())
    for entry in manifest["shards"]:
        path = shards / entry["file"]
        features = Shard(path).features
        with h5py.File(path, "r+") as f:
            del f["mtree"]["points"]
            f["landmarks"]["features"] = features
            if version <= 2:
                del f["frames"]
            if version == 1:
                for name in TABLE_NAMES:
                    del f["mtree"][name]
            f.attrs["format_version"] = version
        del entry["checksum"]
        entry["sha256"], entry["bytes"] = file_sha256(path), path.stat().st_size
    manifest["format_version"] = 1
    (shards / "manifest.json").write_text(json.dumps(manifest))


def test_a_new_shard_stores_the_tables_the_search_would_compute(built):
    _, shards, _ = built
    for path in sorted(shards.glob("shard-*.h5")):
        shard = Shard(path)
        assert shard.format_version == FORMAT_VERSION == 4
        with h5py.File(path) as f:
            stored = {name: f["mtree"][name][...] for name in TABLE_NAMES}
            arrays = {k: v[...] for k, v in f["mtree"].items() if k not in TABLE_NAMES}
            assert "features" not in f["landmarks"]
        np.testing.assert_array_equal(arrays["points"], shard.scaled[arrays["entry_object"]])
        for array in (shard.tree.entry_points, shard.motion, shard.frame, shard.span, shard.motions["id"]):
            assert isinstance(_buffer(array), mmap.mmap) and array.flags.aligned  # read where it lies in the file
        recomputed = MTree.from_arrays(shard.scaled, arrays).tables()  # without the stored tables
        for name in TABLE_NAMES:
            np.testing.assert_array_equal(stored[name], recomputed[name], err_msg=name)
        q = shard.scaled[len(shard.scaled) // 2] + 0.01
        fresh = MTree.from_arrays(shard.scaled, arrays)
        for a, b in zip(shard.tree.knn_query(q, 7), fresh.knn_query(q, 7)):
            np.testing.assert_array_equal(a, b)


def _short_tables(f) -> None:
    data = f["mtree"]["entry_proj"][...]
    del f["mtree"]["entry_proj"]
    f["mtree"]["entry_proj"] = data[:-1]
    f.attrs["layout"] = shard_layout(f)


def _layout_past_the_end(f) -> None:
    layout = json.loads(f.attrs["layout"])
    layout["mtree/points"][0] = f.id.get_filesize()
    f.attrs["layout"] = json.dumps(layout)


@pytest.mark.parametrize("edit, says", [(_short_tables, "entry_proj"), (_layout_past_the_end, "layout")])
def test_damaged_stored_tables_or_layout_are_refused(built, tmp_path, edit, says):
    _, shards, _ = built
    path = sorted(shards.glob("shard-*.h5"))[0]
    copy = tmp_path / path.name
    copy.write_bytes(path.read_bytes())
    with h5py.File(copy, "r+") as f:
        edit(f)
    with pytest.raises(smofinder.core.errors.ShardError, match=f"damaged shard.*{says}"):
        Shard(copy)


@pytest.mark.parametrize("version", [1, 2, 3])
def test_older_shards_answer_and_reindex_upgrades_them(built, tmp_path, version):
    lib, shards, clips = built
    before, on_landmarks = _answers(shards, clips), _answers_on_landmarks(shards, clips)
    old = tmp_path / "old"
    old.mkdir()
    for p in shards.iterdir():
        (old / p.name).write_bytes(p.read_bytes())
    _downgrade(old, version)
    assert {Shard(p).format_version for p in old.glob("shard-*.h5")} == {version}
    assert all((Shard(p).samples is None) == (version < 3) for p in old.glob("shard-*.h5"))
    assert _answers(old, clips) == (on_landmarks if version < 3 else before)
    report = smofinder.reindex(lib, old, jobs=1, shard_landmarks=60)
    assert report.upgraded == report.retired >= 2 and report.added == report.removed == 0
    assert report.replaced == report.motions  # read again from the files: the samples come from there
    assert {Shard(p).format_version for p in old.glob("shard-*.h5")
            if p.name in {s["file"] for s in json.loads((old / "manifest.json").read_text())["shards"]}} == {4}
    assert json.loads((old / "manifest.json").read_text())["format_version"] == 2
    assert _answers(old, clips) == before
    assert not smofinder.reindex(lib, old, jobs=1, shard_landmarks=60).changed  # nothing left to do


@pytest.mark.slow  # make test (not test-fast): seconds of work
def test_an_index_of_more_shards_than_the_open_files_limit_opens(built, tmp_path):
    """Every opened shard's memory map holds a file descriptor: opening raises a low limit."""
    _, shards, _ = built
    first = Shard(sorted(shards.glob("shard-*.h5"))[0])
    record = first.records()[0]
    copies = [dataclasses.replace(record, name=f"copy_{i}", path=f"/nowhere/copy_{i}.amc") for i in range(60)]
    many = tmp_path / "many"
    build_from_records(copies, many, first.spec, shard_landmarks=1)  # one motion a shard
    script = ("import resource, numpy, smofinder; resource.setrlimit(resource.RLIMIT_NOFILE, (40, resource.getrlimit("
              "resource.RLIMIT_NOFILE)[1])); ix = smofinder.open_index(%r); clip = ix.shards[0].features[:8]; "
              "print(len(ix.shards), len(ix.damaged), len(ix.query_features(clip.astype(float), k=3)))") % str(many)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["60", "0", "3"]


def test_paths_are_fixed_length_utf8_and_read_back_as_written(built, tmp_path):
    """The one string column read at open is stored fixed-length; any UTF-8 path survives it."""
    _, shards, _ = built
    first = Shard(sorted(shards.glob("shard-*.h5"))[0])
    names = ["/bibliothèque/ダンス/01_01.amc", "/a.amc", "/" + "x" * 300 + ".amc"]
    records = [dataclasses.replace(first.records()[0], name=f"m{i}", path=p) for i, p in enumerate(names)]
    build_from_records(records, tmp_path / "utf8", first.spec)
    with smofinder.open_index(tmp_path / "utf8") as index:
        assert sorted(m["path"] for m in index.motions()) == sorted(names) and not index.damaged
        assert index.indexed(names[0])["name"] == "m0"
    (file,) = (tmp_path / "utf8").glob("shard-*.h5")
    with h5py.File(file) as f:
        info = h5py.check_string_dtype(f["motions/path"].dtype)
        assert (info.encoding, info.length) == ("utf-8", len(names[2].encode()))
        assert sorted(f["motions/path"].asstr()[...]) == sorted(names)


def test_the_layout_attribute_is_where_hdf5_put_the_datasets(built):
    """Readers map the datasets through the root attribute ``layout``: it must say what HDF5 says."""
    _, shards, _ = built
    for path in sorted(shards.glob("shard-*.h5")):
        with h5py.File(path) as f:
            layout = json.loads(f.attrs["layout"])
            datasets = {}
            f.visititems(lambda name, obj: datasets.__setitem__(name, obj) if isinstance(obj, h5py.Dataset) else None)
            assert set(layout) == set(datasets)
            for name, ds in datasets.items():
                offset, dtype, shape = layout[name]
                assert tuple(shape) == ds.shape, name
                if h5py.check_string_dtype(ds.dtype) is not None and ds.dtype.kind == "O":
                    assert offset is None and dtype is None, name  # variable-length strings: read with h5py
                    continue
                assert (offset, np.dtype(dtype)) == (ds.id.get_offset(), ds.dtype), name
                values = np.frombuffer(path.read_bytes(), np.dtype(dtype), int(np.prod(shape)), offset).reshape(shape)
                np.testing.assert_array_equal(values, ds[...], err_msg=name)
