"""A few hundred cases of the seeded fuzz bench (bench/fuzz.py: structure-aware
mutations of BVH, ASF, AMC, glTF/GLB, FBX and mapping TOML/JSON, each case in a
worker process with a time and memory limit and an audit hook on ``open``):
every case reads or is refused by a ValueError naming its file, none hangs,
none opens a file outside its folder.  ``python -m bench.fuzz`` runs 10,000
per reader (bench/RESULTS.md)."""
from __future__ import annotations

import pytest

from bench import fuzz

CASES = 60


@pytest.mark.slow  # make test (not test-fast): seconds of work
@pytest.mark.fuzz
def test_the_fuzz_bench_finds_nothing():
    results = fuzz.run_cases(list(fuzz.READERS), CASES, seed=fuzz.SEED, jobs=2)
    assert len(results) == CASES * len(fuzz.READERS)
    summary = fuzz.summary(results)
    bad = [e for s in summary.values() for e in s["examples"]]
    assert not bad, "\n".join(bad)
    assert all(s["accepted"] > 0 and s["refused"] > 0 for s in summary.values()), summary


@pytest.mark.slow  # make test (not test-fast): seconds of work
def test_the_audit_hook_sees_a_file_opened_outside(tmp_path):
    """The hook the bench counts "opened outside" with: a glTF reader that followed
    a buffer URI out of the folder would be seen."""
    import os
    import sys
    import subprocess
    code = ("import bench.fuzz as f, os, sys\n"
            "w = f.Worker(1)\n"
            "w.folder = os.path.realpath(sys.argv[1])\n"
            "open(os.path.join(sys.argv[1], 'in.txt'), 'w').close()\n"
            "open('/etc/hostname').close()\n"
            "print(w.outside)\n")
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    env = dict(os.environ, PYTHONPATH=root, SMOFINDER_FUZZ_DIR=str(tmp_path))
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path)], capture_output=True, text=True, env=env, cwd=root,
                         timeout=300)
    assert out.stdout.strip() == "['/etc/hostname']", out.stderr[-2000:]


@pytest.mark.slow  # make test (not test-fast): two FBX reads
def test_the_fbx_cases_start_from_the_file_itself(tmp_path):
    """The node tree the FBX cases mutate (tests/oracles/fbx_tree.py), written back
    unmutated, is the same take: the same joints and every frame's values."""
    import numpy as np

    from smofinder.motions.load import read_bvh
    from tests.oracles import fbx_tree

    again = tmp_path / "again.fbx"
    again.write_bytes(fbx_tree.write(fbx_tree.read(fuzz.FBX_SOURCE.read_bytes())))
    (sk, m), (sk2, m2) = (read_bvh(p, mapping_file=fuzz.FBX_MAPPING) for p in (fuzz.FBX_SOURCE, again))
    assert [j.name for j in sk.joints] == [j.name for j in sk2.joints]
    assert m.n_frames == m2.n_frames == 400
    assert np.array_equal(m.values, m2.values)
