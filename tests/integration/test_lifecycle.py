"""The index over time: ingest, reindex of a growing folder, bad input,
damaged shards, the writer lock and readers during a reindex."""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from click.testing import CliRunner, Result

import smofinder
from smofinder.core.constants import DEFAULT_FEATURE
from smofinder.cli import EXIT_BUSY, main
from smofinder.pipeline.worker import process_motion
from smofinder.pipeline.lock import writer_lock
from tests.snapshots import answers, contents, copy_trials, Run, run_cli

SHARD = ["--shard-landmarks", "150"]  # small shards: several per index, so compaction and fan-out happen


def cli(*args) -> Result:
    return CliRunner().invoke(main, [str(a) for a in args])


def clips(cmu: Path) -> list[tuple[Path, int, int]]:
    """Clips from outside the library folder (their skeleton beside them in data/cmu)."""
    return [(cmu / "09" / "09_12.amc", 100, 400), (cmu / "10" / "10_01.amc", 100, 400),
            (cmu / "64" / "64_01.amc", 50, 300), (cmu / "09" / "09_03.amc", 1, 128)]


def manifest(shards: Path) -> dict:
    return json.loads((shards / "manifest.json").read_text())


@pytest.fixture
def lib(cmu, tmp_path) -> Path:
    lib = tmp_path / "lib"
    copy_trials(cmu, lib, "09")
    copy_trials(cmu, lib, "10")
    return lib


def test_reindex_of_a_growing_library_answers_as_a_fresh_index(cmu, lib, tmp_path):
    """The 'done when' test: after each step of growth, reindex; the index then
    holds and answers exactly what a fresh 'smofinder index' of the folder does."""
    live = tmp_path / "live"
    third = (cmu / "09" / "09_03.amc").read_bytes().splitlines(keepends=True)

    def add_files():
        copy_trials(cmu, lib, "64")

    def change_one():  # a re-exported take: the first 100 of its 128 frames
        frame_101 = third.index(b"101\n") if b"101\n" in third else third.index(b"101\r\n")
        (lib / "09" / "09_03.amc").write_bytes(b"".join(third[:frame_101]))

    def delete_one():
        (lib / "10" / "10_02.amc").unlink()

    def add_broken_one():
        (lib / "09" / "09_99.amc").write_bytes(b"".join(third[:500]) + b"lfemur 1.0 2.0\n")

    steps = [("start", lambda: None), ("add", add_files), ("change", change_one), ("delete", delete_one),
             ("broken", add_broken_one)]
    shards_before: set[str] = set()
    for i, (step, change) in enumerate(steps):
        change()
        result = cli("reindex", lib, "--shards", live, *SHARD)
        assert result.exit_code == (1 if step == "broken" else 0), result.output
        assert len(result.stdout.splitlines()) == 1 and result.stdout.startswith("reindex: ")
        fresh = tmp_path / f"fresh-{i}"
        built = cli("index", lib, "--shards", fresh, "--quiet")
        assert built.exit_code == result.exit_code, built.output
        assert contents(live) == contents(fresh), step
        assert answers(live, clips(cmu)) == answers(fresh, clips(cmu)), step
        if step == "broken":
            assert result.stderr == built.stderr and f"{lib / '09' / '09_99.amc'}:" in result.stderr
            assert result.stdout.startswith("reindex: no change") and "1 failed" in result.stdout
        shards_now = {s["file"] for s in manifest(live)["shards"]}
        if step == "delete":  # only the shard that held 10_02 (and small ones) were rewritten
            assert shards_before & shards_now
        shards_before = shards_now
        # a second run has nothing to do, says so, and writes nothing
        before = (live / "manifest.json").read_bytes()
        again = cli("reindex", lib, "--shards", live, *SHARD)
        assert again.exit_code == result.exit_code and "reindex: no change" in again.stdout, again.output
        assert (live / "manifest.json").read_bytes() == before
    assert manifest(live)["generation"] == len(steps) - 1  # a broken file alone changes nothing


def test_ingest_adds_skips_and_replaces(cmu, lib, tmp_path):
    shards = tmp_path / "shards"
    assert cli("reindex", lib, "--shards", shards).exit_code == 0
    first = manifest(shards)
    ids_before = {m["path"]: m["id"] for m in smofinder.open_index(shards).motions()}
    # a new trial: a new shard of its own, found by queries as soon as the command returns
    new = tmp_path / "new" / "64"
    copy_trials(cmu, new.parent, "64", ["64_01"])
    result = cli("ingest", new / "64_01.amc", "--shards", shards)
    assert result.exit_code == 0 and "1 added" in result.stdout, result.output
    after = manifest(shards)
    assert [s["file"] for s in after["shards"][:-1]] == [s["file"] for s in first["shards"]]
    assert after["shards"][-1]["motions"] == 1 and after["generation"] == first["generation"] + 1
    top = smofinder.open_index(shards).query(cmu / "64" / "64_01.amc", 50, 300, k=1)[0]
    assert top.path == str((new / "64_01.amc").resolve())
    # the same content again: skipped, nothing written
    again = cli("ingest", new.parent, lib, "--shards", shards)
    assert again.exit_code == 0 and again.stdout.startswith("ingest: no change"), again.output
    assert manifest(shards) == after
    # a changed file replaces its old version; its old landmarks are never returned again
    amc = lib / "10" / "10_01.amc"
    shutil.copy(cmu / "10" / "10_03.amc", amc)
    result = cli("ingest", amc, "--shards", shards)
    assert result.exit_code == 0 and "1 replaced" in result.stdout, result.output
    index = smofinder.open_index(shards)
    rows = [m for m in index.motions() if m["path"] == str(amc.resolve())]
    assert len(rows) == 1 and rows[0]["sha256"] == process_motion(str(amc), str(lib / "10" / "10.asf"), "angles28",
                                                                  0.1, 120).sha256
    assert rows[0]["id"] not in ids_before.values() and rows[0]["n_frames"] == 362
    old_clip = index.query(cmu / "10" / "10_01.amc", 400, 700, k=10)
    assert all(not (m.path == str(amc.resolve()) and m.end > 362) for m in old_clip)
    # motion ids of untouched motions never change
    assert all(ids_before[m["path"]] == m["id"] for m in index.motions() if m["path"] != str(amc.resolve())
               and m["path"] in ids_before)
    # ingest leaves alone what it is not given: 10_02 deleted from disk stays indexed
    (lib / "10" / "10_02.amc").unlink()
    assert cli("ingest", amc, "--shards", shards).stdout.startswith("ingest: no change")
    assert str((lib / "10" / "10_02.amc").resolve()) in {m["path"] for m in smofinder.open_index(shards).motions()}


def test_bad_input_at_scale(cmu, tmp_path):
    """Every good file indexed, every bad one listed as file:line: reason, no partial motion."""
    lib = tmp_path / "lib"
    copy_trials(cmu, lib, "09")
    good = sorted(p.name for p in (lib / "09").glob("*.amc"))
    text = (cmu / "09" / "09_01.amc").read_text(errors="replace").splitlines()
    frame_50 = text.index("50")
    bad = {
        "truncated": "\n".join(text[:frame_50 + 10]) + "\n",           # ends inside frame 50
        "garbage": "\n".join(text[:frame_50]) + "\n%%%% ~~ garbage ~~\n",
        "counts": "\n".join(text[:frame_50] + ["50", "root 1 2 3"]) + "\n",
        "nan": "\n".join(text[:frame_50 + 1] + ["root nan 2 3 4 5 6"] + text[frame_50 + 2:]) + "\n",
        "empty": "",
        "noframes": ":FULLY-SPECIFIED\n:DEGREES\n",
    }
    for name, body in bad.items():
        (lib / "09" / f"09_{name}.amc").write_text(body)
    (lib / "09" / "09_binary.amc").write_bytes(bytes(range(256)) * 40)
    (lib / "orphan").mkdir()
    shutil.copy(cmu / "09" / "09_02.amc", lib / "orphan" / "x_01.amc")
    shards = tmp_path / "shards"
    result = cli("reindex", lib, "--shards", shards, "--jobs", "2")
    assert result.exit_code == 1
    skipped = [line for line in result.stderr.splitlines() if line.startswith("skipped: ")]
    assert len(skipped) == len(bad) + 2, result.stderr
    for name in list(bad) + ["binary"]:
        line = next(line for line in skipped if f"09_{name}.amc" in line)
        assert line.startswith(f"skipped: {lib / '09' / f'09_{name}.amc'}:")
    for name in ("truncated", "garbage", "counts", "nan"):  # these name the line
        line = next(line for line in skipped if f"09_{name}.amc" in line)
        assert line.split(f"09_{name}.amc:")[1].split(":")[0].isdigit(), line
    assert any("x_01.amc: missing skeleton" in line for line in skipped)
    indexed = {m["name"]: m for m in smofinder.open_index(shards).motions()}
    assert sorted(indexed) == [Path(g).stem for g in good]
    for g in good:  # whole motions only
        assert indexed[Path(g).stem]["n_frames"] == smofinder.read_amc(lib / "09" / g, smofinder.read_asf(lib / "09" / "09.asf")).n_frames
    # cron: the failures are reported again, and nothing else happens
    again = cli("reindex", lib, "--shards", shards)
    assert again.exit_code == 1 and "no change" in again.stdout and "8 failed" in again.stdout


def test_damaged_shard_is_named_and_the_rest_answer(cmu, lib, tmp_path):
    shards = tmp_path / "shards"
    assert cli("reindex", lib, "--shards", shards, *SHARD).exit_code == 0
    entries = manifest(shards)["shards"]
    assert len(entries) >= 3
    victim = shards / entries[1]["file"]
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0xFF
    victim.write_bytes(bytes(data))

    result = cli("verify", "--shards", shards)
    assert result.exit_code == 1
    assert f"DAMAGED  {victim}: damaged shard: its checksum" in result.output
    assert sum(line.startswith("ok ") for line in result.output.splitlines()) == len(entries) - 1
    index = smofinder.open_index(shards)
    assert len(index.damaged) == 1 and str(victim) in index.damaged[0]
    assert index.stats()["motions"] == sum(e["motions"] for e in entries) - entries[1]["motions"]
    query = cli("query", "--shards", shards, cmu / "09" / "09_12.amc", "--frames", "100:400", "--json")
    assert query.exit_code == 0 and json.loads(query.stdout)
    assert f"warning: {victim}" in query.stderr
    # a missing shard is named too
    (shards / entries[2]["file"]).unlink()
    assert f"{shards / entries[2]['file']}: shard file missing" in cli("verify", "--shards", shards).output
    # reindex rebuilds them from the source files
    result = cli("reindex", lib, "--shards", shards, *SHARD)
    assert result.exit_code == 0 and "2 damaged shard(s) rebuilt" in result.stdout, result.output
    assert result.stderr.count("damaged: ") == 2
    assert cli("verify", "--shards", shards).exit_code == 0
    assert cli("index", lib, "--shards", tmp_path / "fresh").exit_code == 0
    assert contents(shards) == contents(tmp_path / "fresh")


def test_an_index_keeps_its_settings(lib, tmp_path):
    shards = tmp_path / "shards"
    assert cli("reindex", lib, "--shards", shards, "--delta", "0.2").exit_code == 0
    assert manifest(shards)["delta"] == 0.2
    result = cli("reindex", lib, "--shards", shards, "--delta", "0.1")
    assert result.exit_code == 1 and "has delta 0.2, not 0.1" in result.output
    result = cli("ingest", lib, "--shards", shards, "--feature", "posH93")
    assert result.exit_code == 1 and f"has feature {DEFAULT_FEATURE}, not posH93" in result.output
    assert cli("reindex", lib, "--shards", shards).stdout.startswith("reindex: no change")


def test_a_changed_skeleton_reindexes_its_motions(cmu, lib, tmp_path):
    shards = tmp_path / "shards"
    assert cli("reindex", lib, "--shards", shards).exit_code == 0
    asf = lib / "10" / "10.asf"
    asf.write_text(asf.read_text().replace("length 2.", "length 2.5"))  # re-exported with other lengths
    result = cli("reindex", lib, "--shards", shards)
    assert result.exit_code == 0 and "4 replaced" in result.stdout, result.output
    assert cli("index", lib, "--shards", tmp_path / "fresh").exit_code == 0
    assert contents(shards) == contents(tmp_path / "fresh")


def test_retired_shards_stay_for_the_grace_period(cmu, lib, tmp_path):
    shards = tmp_path / "shards"
    assert cli("reindex", lib, "--shards", shards, *SHARD).exit_code == 0
    (lib / "10" / "10_02.amc").unlink()
    assert cli("reindex", lib, "--shards", shards, *SHARD).exit_code == 0
    retired = manifest(shards)["retired"]
    assert retired and all((shards / r["file"]).exists() for r in retired)
    live = {s["file"] for s in manifest(shards)["shards"]}
    # the leftovers of a killed writer: a temporary file and a shard no manifest names
    (shards / ".shard-0123456789ab.h5.tmp-99999").write_bytes(b"half")
    shutil.copy(shards / next(iter(live)), shards / "shard-aaaaaaaaaaaa.h5")
    assert "2 leftover file(s)" in cli("verify", "--shards", shards).output
    # a writer within the grace period keeps the retired files and deletes the leftovers
    assert cli("reindex", lib, "--shards", shards, *SHARD).stdout.startswith("reindex: no change")
    assert all((shards / r["file"]).exists() for r in retired)
    assert not (shards / "shard-aaaaaaaaaaaa.h5").exists() and not list(shards.glob(".*.tmp-*"))
    # once it has passed, the next writer deletes them (a housekeeping write: same generation)
    generation = manifest(shards)["generation"]
    assert cli("reindex", lib, "--shards", shards, *SHARD, "--grace", "0").stdout.startswith("reindex: no change")
    assert not any((shards / r["file"]).exists() for r in retired)
    assert manifest(shards)["retired"] == [] and manifest(shards)["generation"] == generation
    assert sorted(p.name for p in shards.iterdir()) == sorted(live | {"manifest.json", "writer.lock"})


def test_a_second_writer_waits_or_exits(lib, tmp_path):
    shards = tmp_path / "shards"
    assert cli("reindex", lib, "--shards", shards).exit_code == 0
    with writer_lock(shards, "test holder"):
        result = run_cli("reindex", lib, "--shards", shards, "--no-wait")
        assert result.returncode == EXIT_BUSY, result.stderr
        assert "another writer is working on" in result.stderr and "'test holder'" in result.stderr
        waiting = Run("reindex", lib, "--shards", shards)
        waiting.wait_for_stderr("waiting for the writer lock")  # however long its imports take
        assert waiting.poll() is None  # still waiting for the lock
    done = waiting.wait(60)
    assert done.returncode == 0 and "waiting for the writer lock" in done.stderr and "no change" in done.stdout


def test_two_writers_at_once(cmu, lib, tmp_path):
    shards = tmp_path / "shards"
    assert cli("reindex", lib, "--shards", shards).exit_code == 0
    copy_trials(cmu, lib, "64")
    (lib / "10" / "10_02.amc").unlink()
    writers = [Run("reindex", lib, "--shards", shards, *SHARD) for _ in range(2)]
    done = [w.wait(120) for w in writers]
    assert [d.returncode for d in done] == [0, 0], done
    summaries = sorted(d.stdout.strip().split(";")[0] for d in done)
    assert summaries[0].startswith("reindex: 8 added") and summaries[1].startswith("reindex: no change"), done
    assert cli("index", lib, "--shards", tmp_path / "fresh").exit_code == 0
    assert contents(shards) == contents(tmp_path / "fresh")
    assert cli("verify", "--shards", shards).exit_code == 0


@pytest.mark.parametrize("grace", ["3600", "0"])
def test_queries_during_reindex_see_the_old_or_the_new_index(cmu, lib, tmp_path, grace):
    """A writer switches the folder between two states and reindexes, again and
    again, while queries run: every answer is state A's or state B's.  With
    grace 0 a reader can find a shard gone and must read the newer manifest."""
    spare = tmp_path / "spare"
    spare.mkdir()
    queries = clips(cmu)[:2]

    def state_b():
        copy_trials(cmu, lib, "64")
        shutil.move(lib / "10" / "10_02.amc", spare / "10_02.amc")

    def state_a():
        shutil.rmtree(lib / "64")
        shutil.move(spare / "10_02.amc", lib / "10" / "10_02.amc")

    expected = []
    for i, change in enumerate([lambda: None, state_b]):
        change()
        assert cli("index", lib, "--shards", tmp_path / f"fresh-{i}", "--quiet").exit_code == 0
        expected.append(answers(tmp_path / f"fresh-{i}", queries, k=5))
    state_a()
    assert expected[0] != expected[1]
    shards = tmp_path / "shards"
    assert cli("reindex", lib, "--shards", shards, *SHARD).exit_code == 0

    stop, errors = threading.Event(), []

    def writer():
        try:
            for i in range(4):
                (state_b if i % 2 == 0 else state_a)()
                result = run_cli("reindex", lib, "--shards", shards, *SHARD, "--grace", grace, "--jobs", "1")
                if result.returncode:
                    errors.append(result.stderr)
        finally:
            stop.set()

    thread = threading.Thread(target=writer)
    thread.start()
    seen = []
    while not stop.is_set():
        got = answers(shards, queries, k=5)
        seen.append(expected.index(got) if got in expected else got)
        time.sleep(0.05)  # leave the writer some of the two cores
    thread.join()
    assert not errors, errors
    assert all(s in (0, 1) for s in seen), [s for s in seen if s not in (0, 1)][:1]
    assert len(seen) > 10 and {0, 1} <= set(seen)


def test_the_cron_job(lib, tmp_path):
    """pipeline/crontab runs pipeline/reindex.sh: one time-stamped line on stdout, nothing on stderr."""
    root = Path(__file__).resolve().parents[2]
    line = next(ln for ln in (root / "pipeline" / "crontab").read_text().splitlines() if ln and not ln.startswith("#"))
    fields = line.split()
    assert len(fields) >= 8 and fields[5].endswith("/pipeline/reindex.sh") and fields[-2] == ">>"
    script, shards = root / "pipeline" / "reindex.sh", tmp_path / "shards"
    env = {**os.environ, "SMOFINDER": str(Path(sys.executable).parent / "smofinder")}
    for expect in ("reindex: 15 added", "reindex: no change"):
        done = subprocess.run([script, lib, shards], capture_output=True, text=True, env=env, timeout=120)
        assert done.returncode == 0 and done.stderr == "", done.stderr
        assert re.fullmatch(rf"\d{{4}}-\d\d-\d\dT\d\d:\d\d:\d\dZ {expect}[^\n]*\n", done.stdout), done.stdout
    with writer_lock(shards, "test holder"):
        done = subprocess.run([script, lib, shards], capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == EXIT_BUSY and done.stdout == "" and "another writer" in done.stderr


def test_an_index_of_other_feature_weights_refuses_new_motions_and_says_why(cmu, tmp_path, monkeypatch):
    """An index keeps the weights it was built with; motions of a version whose
    weights for that feature differ are refused with the reason, and the index
    keeps what it had."""
    from smofinder.feature import weights

    lib, shards = tmp_path / "lib", tmp_path / "shards"
    copy_trials(cmu, lib, "09")
    assert cli("index", lib, "--shards", shards, "--backend", "threading").exit_code == 0
    before = contents(shards)
    copy_trials(cmu, lib, "10")
    monkeypatch.setitem(weights.UP_SHARES, "angles", weights.UP_SHARES["angles"] / 2)  # as another version's
    result = cli("ingest", lib, "--shards", shards, "--backend", "threading")
    assert f"the index's {DEFAULT_FEATURE} weights or feature revision are not this version's" in result.output, result.output
    assert "build a new index with 'smofinder index'" in result.output
    assert contents(shards) == before
