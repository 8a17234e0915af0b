"""Fixtures several unit test modules share (synthetic data only)."""
from __future__ import annotations

import pytest

from tests.unit import synth


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """A synthetic ASF, an AMC walk of it and a BVH walk with a T-pose row: export sources."""
    root = tmp_path_factory.mktemp("export-src")
    asf = synth.write_asf(root / "07" / "07.asf")
    amc = synth.write_amc(root / "07" / "07_01.amc", "walk", 200, seed=3)
    bvh = synth.write_bvh(root / "b" / "walk.bvh", "walk", 150, seed=4, tpose=True)
    return asf, amc, bvh
