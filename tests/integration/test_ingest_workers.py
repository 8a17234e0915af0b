"""Issue 30, item 4: with 2 jobs this process works beside a helper process
(smofinder.pipeline.worker.alongside: forked on Linux, else loky); the index is the one of 1 job, and
joblib's own process pool still works afterwards in the same process."""
from __future__ import annotations

import sys

import pytest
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


def _helper_state(fd: int) -> tuple[bool, int]:
    """In a helper: whether ``fd`` is open, and its parent-death signal (Linux's PR_GET_PDEATHSIG)."""
    import ctypes
    import os

    try:
        os.fstat(fd)
        is_open = True
    except OSError:
        is_open = False
    sig = ctypes.c_int(0)
    ctypes.CDLL(None).prctl(2, ctypes.byref(sig))
    return is_open, sig.value


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="forked helpers are Linux's")
def test_a_forked_helper_holds_no_copy_of_the_writer_lock_and_dies_with_its_writer(tmp_path):
    """The helpers are forked from the writer, which holds the writer lock: each closes its
    copy of the lock's descriptor (a copy would keep the lock after the writer's kill -9)
    and asks for SIGKILL when the writer dies."""
    import signal

    from smofinder.pipeline import lock
    from smofinder.pipeline.worker import forked_helpers

    with lock.writer_lock(tmp_path, "test"):
        (fd,) = lock._held
        executor = forked_helpers(1)
        try:
            assert executor.submit(_helper_state, fd).result(timeout=60) == (False, int(signal.SIGKILL))
        finally:
            executor.shutdown()
    assert not lock._held
