"""The Dask backend, for real: a dask.distributed LocalCluster with worker
processes runs reindex, ingest and the query fan-out, and gives exactly the
results of the local backends."""
from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from smofinder.core.backend import Backend
from smofinder.cli import main
from smofinder.index.shard import shared_shard
from tests.snapshots import answers, contents, copy_trials
from tests.integration.test_lifecycle import SHARD, clips

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c, \
            distributed.Client(c) as client:
        yield c.scheduler_address, client


def _task_names(stream) -> str:
    return " ".join(t["key"] if isinstance(t["key"], str) else str(t["key"]) for t in stream.data)


def test_reindex_and_ingest_on_a_cluster_equal_local(cmu, cluster, tmp_path):
    address, client = cluster
    lib = tmp_path / "lib"
    copy_trials(cmu, lib, "09")
    copy_trials(cmu, lib, "10")
    local, remote = tmp_path / "local", tmp_path / "remote"
    assert CliRunner().invoke(main, ["reindex", str(lib), "--shards", str(local), *SHARD]).exit_code == 0
    with distributed.get_task_stream(client) as stream:
        result = CliRunner().invoke(main, ["reindex", str(lib), "--shards", str(remote), *SHARD,
                                           "--backend", "dask", "--scheduler", address])
    assert result.exit_code == 0, result.output
    assert "_process_safely" in _task_names(stream)  # the motions were processed by the cluster's workers
    assert contents(remote) == contents(local)
    # the scheduler from the environment, as a cron job would have it
    copy_trials(cmu, lib, "64")
    for shards in (local, remote):
        env = {"SMOFINDER_SCHEDULER": address} if shards == remote else {}
        result = CliRunner().invoke(main, ["ingest", str(lib / "64"), "--shards", str(shards), *SHARD], env=env)
        assert result.exit_code == 0 and "8 added" in result.stdout, result.output
    assert contents(remote) == contents(local)


def test_query_fan_out_on_a_cluster_equals_threads(cmu, cmu_index, cluster):
    address, client = cluster
    with Backend("dask", scheduler=address) as backend:
        assert answers(cmu_index.directory, clips(cmu), backend=backend) == answers(cmu_index.directory, clips(cmu))
    # the workers read the shards themselves, from the shared folder
    cached = client.run(lambda: shared_shard.cache_info().currsize)
    assert sum(cached.values()) >= len(cmu_index.shards)
    with Backend("loky", jobs=2) as backend:
        assert answers(cmu_index.directory, clips(cmu), backend=backend) == answers(cmu_index.directory, clips(cmu))
    args = ["query", "--shards", str(cmu_index.directory), str(cmu / "16" / "16_15.amc"), "--frames", "100:340", "--json"]
    on_cluster = CliRunner().invoke(main, [*args, "--scheduler", address])
    assert on_cluster.exit_code == 0, on_cluster.output
    assert json.loads(on_cluster.stdout) == json.loads(CliRunner().invoke(main, args).stdout)


def test_resident_shards_equal_local_and_survive_a_lost_worker(cmu, tmp_path):
    """Issue 30, item 6: 8 shards resident on a real LocalCluster of 2 worker
    processes answer as the local path does; after one worker's process is
    killed, its shards are opened on a live worker and the next query answers
    the same."""
    import os
    import signal

    import smofinder

    shards = tmp_path / "shards"
    files = sorted(str(f) for f in (cmu / "09").glob("*.amc"))
    written = sum(smofinder.ingest([str(f) for f in part], shards, jobs=1).written  # one shard an ingest
                  for part in np.array_split(files, 8))
    assert written == 8 and len(smofinder.open_index(shards).shards) == 8
    queries = clips(cmu)[:2] + [(cmu / "09" / "09_03.amc", 1, 128)]  # the last: an indexed motion's own frames
    local = answers(shards, queries)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c, \
            distributed.Client(c) as client, Backend("dask", scheduler=c.scheduler_address) as backend, \
            smofinder.open_index(shards, backend=backend) as index:
        resident = index._resident
        assert sorted(resident.placed) == list(range(8)) and len(set(resident.placed.values())) == 2
        ask = lambda: [[(m.path, m.start, m.end, m.distance) for m in index.query(a, s, e, k=10)]  # noqa: E731
                       for a, s, e in queries]
        assert ask() == local
        victim = sorted(set(resident.placed.values()))[0]
        os.kill(client.run(os.getpid)[victim], signal.SIGKILL)
        assert ask() == local
        assert resident.recoveries == 1 and victim not in resident.placed.values()
        assert sorted(resident.placed) == list(range(8))
        # motions ingested through the opened index: its new shard is resident too, and it answers as the local path
        index.ingest([str(cmu / "10")])
        assert sorted(index._resident.placed) == list(range(len(index.shards))) and len(index.shards) > 8
        assert ask() == answers(shards, queries)
