"""Issue 30, item 4: with 2 jobs this process works beside a loky helper
(smofinder.pipeline.worker.alongside); the index is the one of 1 job, and
joblib's own process pool still works afterwards in the same process."""
from __future__ import annotations

from joblib import Parallel, delayed

import smofinder
from tests.snapshots import contents, copy_trials


def test_two_workers_build_the_index_of_one_and_leave_joblib_working(cmu, tmp_path):
    lib = tmp_path / "lib"
    copy_trials(cmu, lib, "09")
    copy_trials(cmu, lib, "10")
    one, two = tmp_path / "one", tmp_path / "two"
    assert not smofinder.build_index(lib, one, jobs=1, shard_landmarks=150).failures
    progress = []
    report = smofinder.build_index(lib, two, jobs=2, shard_landmarks=150, progress=lambda d, n: progress.append((d, n)))
    assert not report.failures
    assert contents(two) == contents(one)
    n = len(list(lib.rglob("*.amc")))
    assert progress[-1] == (n, n) and len(progress) == n
    assert Parallel(n_jobs=2)(delayed(abs)(-i) for i in range(4)) == [0, 1, 2, 3]
