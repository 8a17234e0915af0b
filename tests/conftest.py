"""Shared fixtures: the real data sets (unpacked by `make data` into data/)."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("SMOFINDER_DATA", ROOT / "data"))
SKIP_REASON = f"the shared data sets are not unpacked in {DATA} (run 'make data' with ../shared beside the repo)"


def _need(sub: str) -> Path:
    path = DATA / sub
    if not path.is_dir():
        pytest.skip(SKIP_REASON)
    return path


@pytest.fixture(scope="session")
def cmu() -> Path:
    return _need("cmu")


@pytest.fixture(scope="session")
def hdm05() -> Path:
    return _need("hdm05")


@pytest.fixture(scope="session")
def bvh() -> Path:
    return _need("bvh")


@pytest.fixture(scope="session")
def rig_dir() -> Path:
    """The multi-rig set (BVH, glTF/GLB, FBX of many rigs)."""
    return _need("rigs")


@pytest.fixture(scope="session")
def cmu_index(cmu, tmp_path_factory):
    """An index of the whole shared CMU set, built once per test session
    (small shards, so that the fan-out over shards is exercised)."""
    import smofinder

    shards = tmp_path_factory.mktemp("cmu-index")
    report = smofinder.build_index(cmu, shards, jobs=2, shard_landmarks=4000)
    assert not report.failures, report.failures
    return smofinder.open_index(shards)
