"""Crash safety: a real reindex process is SIGKILLed at named points (and
once from outside, as it writes); the index still opens and answers as
before (or, once the manifest is swapped, as after), nothing indexed before
is lost, and the next run cleans up and finishes the job."""
from __future__ import annotations

import re
import shutil
import signal
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

import smofinder
from smofinder.cli import main
from smofinder.pipeline.lifecycle import leftovers
from tests.snapshots import answers, contents, copy_trials, Run, run_cli
from tests.integration.test_lifecycle import SHARD, clips

POINTS = [("shard-temp", "before"), ("shard-written", "before"), ("compaction", "before"),
          ("before-manifest", "before"), ("manifest-temp", "before"), ("after-manifest", "after")]


def cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.fixture(scope="module")
def states(cmu, tmp_path_factory):
    """A library folder in state 'after' (trials added, one changed, one deleted),
    an index of it in state 'before', and what each state holds and answers."""
    root = tmp_path_factory.mktemp("crash")
    lib = root / "lib"
    copy_trials(cmu, lib, "09")
    copy_trials(cmu, lib, "10")
    before = root / "before"
    assert cli("reindex", lib, "--shards", before, *SHARD).exit_code == 0
    copy_trials(cmu, lib, "64")
    shutil.copy(cmu / "09" / "09_04.amc", lib / "09" / "09_03.amc")
    (lib / "10" / "10_02.amc").unlink()
    after = root / "after-fresh"
    assert cli("index", lib, "--shards", after).exit_code == 0
    expect = {name: (contents(d), answers(d, clips(cmu))) for name, d in (("before", before), ("after", after))}
    return lib, before, expect


def _check(shards: Path, cmu: Path, expect: tuple) -> None:
    assert contents(shards) == expect[0]
    assert answers(shards, clips(cmu)) == expect[1]
    assert cli("verify", "--shards", shards).exit_code == 0


def _recover(shards: Path, lib: Path, cmu: Path, expect: tuple) -> None:
    """The next run finishes the job and leaves no leftovers; the one after has nothing to do."""
    result = cli("reindex", lib, "--shards", shards, *SHARD)
    assert result.exit_code == 0, result.output
    _check(shards, cmu, expect)
    assert leftovers(shards, smofinder.open_index(shards).manifest) == []
    assert cli("reindex", lib, "--shards", shards, *SHARD).stdout.startswith("reindex: no change")


@pytest.mark.parametrize("point, state", POINTS)
def test_kill_at_a_named_point(cmu, states, tmp_path, point, state):
    lib, before, expect = states
    shards = tmp_path / "shards"
    shutil.copytree(before, shards)
    result = run_cli("reindex", lib, "--shards", shards, *SHARD, "--jobs", "1", env={"SMOFINDER_CRASH_AT": point})
    assert result.returncode == -signal.SIGKILL, (result.stdout, result.stderr)
    _check(shards, cmu, expect[state])
    if point in ("shard-temp", "shard-written", "manifest-temp"):
        assert leftovers(shards, smofinder.open_index(shards).manifest)
    _recover(shards, lib, cmu, expect["after"])


def test_kill_during_compaction_of_small_shards(cmu, tmp_path):
    """Small shards from one-file ingests: reindex only compacts them; killed
    after the first compacted shard, nothing is lost; the next run compacts."""
    lib = tmp_path / "lib"
    copy_trials(cmu, lib, "64")
    shards = tmp_path / "shards"
    for amc in sorted((lib / "64").glob("*.amc")):
        assert cli("ingest", amc, "--shards", shards).exit_code == 0
    assert len(smofinder.open_index(shards).manifest.shards) == 8
    expect = (contents(shards), answers(shards, clips(cmu)[2:]))
    args = ["reindex", lib, "--shards", shards, "--shard-landmarks", "60"]
    result = run_cli(*args, env={"SMOFINDER_CRASH_AT": "compaction:2"})
    assert result.returncode == -signal.SIGKILL, (result.stdout, result.stderr)
    assert contents(shards) == expect[0] and answers(shards, clips(cmu)[2:]) == expect[1]
    result = cli(*args)
    assert result.exit_code == 0 and re.search(r"8 shard\(s\) compacted; [3-9] shard\(s\) written", result.stdout), \
        result.output
    assert contents(shards) == expect[0] and answers(shards, clips(cmu)[2:]) == expect[1]
    assert cli(*args).stdout.startswith("reindex: no change")


def test_kill_from_outside_while_writing(cmu, states, tmp_path):
    """kill -9 from outside as soon as the writer's first new file appears."""
    lib, before, expect = states
    shards = tmp_path / "shards"
    shutil.copytree(before, shards)
    old = set(p.name for p in shards.iterdir())
    proc = Run("reindex", lib, "--shards", shards, *SHARD)
    deadline = time.monotonic() + 60
    while proc.poll() is None and time.monotonic() < deadline:
        if set(p.name for p in shards.iterdir()) - old:
            proc.kill()
            break
        time.sleep(0.001)
    assert proc.wait(60).returncode == -signal.SIGKILL
    state = "after" if smofinder.open_index(shards).manifest.generation > 1 else "before"
    _check(shards, cmu, expect[state])
    _recover(shards, lib, cmu, expect["after"])


def _children(pid: int) -> set[int]:
    try:
        return {int(x) for x in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()}
    except OSError:
        return set()


@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="reads a process's children from Linux's /proc")
def test_kill_of_a_two_worker_writer_takes_its_helpers_and_its_lock(cmu, tmp_path):
    """kill -9 of an ingest with 2 jobs while its forked helper parses: the helper dies
    with it (it held a copy of the writer lock's descriptor, which would have kept the
    lock), the lock is free at once, and the next run indexes the library."""
    from smofinder.pipeline.lock import writer_lock

    lib, shards = tmp_path / "lib", tmp_path / "shards"
    for subject in ("16", "09", "10", "64"):
        copy_trials(cmu, lib, subject)
    proc = Run("index", lib, "--shards", shards, "--jobs", "2")
    deadline = time.monotonic() + 60
    while not _children(proc.proc.pid):
        assert proc.poll() is None and time.monotonic() < deadline, "no helper was started"
        time.sleep(0.005)
    helpers = _children(proc.proc.pid)
    proc.kill()
    assert proc.wait(60).returncode == -signal.SIGKILL
    deadline = time.monotonic() + 10
    while any(Path(f"/proc/{h}").exists() and "zombie" not in Path(f"/proc/{h}/status").read_text()
              for h in helpers):
        assert time.monotonic() < deadline, "a helper outlived its writer"
        time.sleep(0.01)
    with writer_lock(shards, "test", wait=0):  # LockBusy if anything still held it
        pass
    result = cli("index", lib, "--shards", shards)
    assert result.exit_code == 0, result.output
    assert smofinder.open_index(shards).stats()["motions"] == len(list(lib.rglob("*.amc")))
