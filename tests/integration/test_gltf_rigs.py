"""glTF input and the built rigs in a mixed library: a shared BVH take
exported to glTF reads back with the same features; AMC, BVH, glTF and the
rigs of tests/rigs.py (driven by a CMU take) index, ingest and reindex
together, and a clip of each file finds itself first."""
from __future__ import annotations

import shutil
import warnings

import numpy as np
import pytest

import smofinder
from smofinder.feature.kinds import features
from smofinder.formats.bvh import read_bvh_file
from tests import rigs
from tests.oracles.gltf_writer import write_gltf

TAKE = "cmu/05/05_01.bvh"


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
@pytest.mark.parametrize("take", [TAKE, "other/cgspeed-daz/05_01.bvh"])
def test_gltf_round_trip(bvh, tmp_path, suffix, take):
    sk, m = read_bvh_file(bvh / take)
    path = write_gltf(sk, m, tmp_path / f"take{suffix}")
    a, b = smofinder.read_bvh(bvh / take, tpose="keep"), smofinder.read_bvh(path)
    assert b[0].mapping.name == a[0].mapping.name and b[0].up == a[0].up
    assert b[1].fps == a[1].fps and b[1].n_frames == a[1].n_frames
    # glTF keeps float32 numbers: positions to a few float32 steps of the largest coordinate (the root's
    # translation: 7.6e-6 units at 242 in the Daz take); posH93 and angles28 to 1e-6 (measured: 8e-8);
    # angles28vel's angles to 1e-6, its velocities to 1e-5 leg lengths/s (measured: 3.7e-6, the root
    # translation's float32 rounding times the centred difference's fps / 2L = 15 / s)
    pa = smofinder.positions(*a)
    np.testing.assert_allclose(smofinder.positions(*b)[:, :len(a[0].joints)], pa,
                               atol=4 * float(np.spacing(np.float32(np.abs(pa).max()))))
    np.testing.assert_allclose(features(*b, "posH93"), features(*a, "posH93"), rtol=0, atol=1e-6)
    np.testing.assert_allclose(features(*b, "angles28"), features(*a, "angles28"), rtol=0, atol=1e-6)
    va, vb = features(*a, "angles28vel"), features(*b, "angles28vel")
    np.testing.assert_allclose(vb[:, :28], va[:, :28], rtol=0, atol=1e-6)
    np.testing.assert_allclose(vb[:, 28:], va[:, 28:], rtol=0, atol=1e-5)


def test_mixed_library_with_gltf_and_rigs(bvh, cmu, tmp_path):
    lib = tmp_path / "lib"
    (lib / "amc").mkdir(parents=True)
    shutil.copy(cmu / "05" / "05.asf", lib / "amc")
    shutil.copy(cmu / "05" / "05_02.amc", lib / "amc")
    shutil.copy(bvh / TAKE, lib / "05_01.bvh")
    sk, m = read_bvh_file(bvh / "cmu/02/02_01.bvh")
    write_gltf(sk, m, lib / "02_01.glb")
    for rig in rigs.RIGS:
        rigs.write(rig, lib, take=bvh / "cmu/09/09_01.bvh", frames=140, name=f"rig_{rig}")
    shards = tmp_path / "shards"
    report = smofinder.build_index(lib, shards, jobs=1)
    assert not report.failures, report.failures
    index = smofinder.open_index(shards)
    assert index.stats()["formats"] == {"amc": 1, "bvh": 1 + len(rigs.RIGS), "gltf": 1}
    found = {}
    for name in ["02_01.glb", "05_01.bvh"] + [f"rig_{r}.bvh" for r in rigs.RIGS]:
        first = index.query(lib / name, 20, 90, k=3)[0]
        found[name] = (first.motion, round(first.distance, 4))
        assert first.path.endswith(name) and first.distance < 0.05 and abs(first.start - 20) <= 5, (name, first)
    print("self-matches (motion, distance):", found)
    # ingest a second glTF take, then reindex: both keep the glTF file as glTF
    sk, m = read_bvh_file(bvh / "cmu/05/05_03.bvh")
    write_gltf(sk, m, tmp_path / "05_03.gltf")
    shutil.copy(tmp_path / "05_03.gltf", lib / "05_03.gltf")
    report = smofinder.ingest([lib / "05_03.gltf"], shards, jobs=1)
    assert report.added == 1 and not report.failures
    report = smofinder.reindex(lib, shards, jobs=1)
    assert not report.failures
    index = smofinder.open_index(shards)
    assert index.stats()["formats"]["gltf"] == 2
    assert index.query(lib / "05_03.gltf", 20, 90, k=1)[0].path.endswith("05_03.gltf")
