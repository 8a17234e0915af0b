"""The command line, through click's CliRunner: success and failure paths."""
from __future__ import annotations

import json
import shutil

import pytest
from click.testing import CliRunner

from smofinder.cli import main, query_main
from smofinder.core.constants import DEFAULT_FEATURE
from smofinder.feature.kinds import default_delta


@pytest.fixture(scope="module")
def small_index(cmu, tmp_path_factory):
    lib = tmp_path_factory.mktemp("lib")
    for trial in ("16_15", "16_21", "16_35", "16_01", "16_02"):
        (lib / "16").mkdir(exist_ok=True)
        shutil.copy(cmu / "16" / f"{trial}.amc", lib / "16")
    shutil.copy(cmu / "16" / "16.asf", lib / "16")
    shards = tmp_path_factory.mktemp("shards")
    result = CliRunner().invoke(main, ["index", str(lib), "--shards", str(shards), "--jobs", "1", "--quiet"])
    assert result.exit_code == 0, result.output
    assert "indexed 5 motions" in result.output
    return lib, shards


def test_query_table_and_json(small_index):
    lib, shards = small_index
    amc = str(lib / "16" / "16_15.amc")
    result = CliRunner().invoke(query_main, ["--shards", str(shards), amc, "--frames", "100:340", "-k", "3"])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert lines[0].split() == ["rank", "motion", "frames", "seconds", "distance"]
    assert lines[1].split()[:2] == ["1", "16_15"]
    result = CliRunner().invoke(main, ["query", "--shards", str(shards), amc, "--frames", "100:340", "-k", "3", "--json"])
    assert result.exit_code == 0, result.output
    rows = json.loads(result.output)
    assert 1 <= len(rows) <= 3 and rows[0]["motion"] == "16_15" and rows[0]["rank"] == 1
    assert {"rank", "motion", "path", "start", "end", "distance"} <= set(rows[0])
    assert abs(rows[0]["start"] - 100) <= 5 and abs(rows[0]["end"] - 340) <= 5
    assert rows[0]["path"].endswith("16_15.amc")


def test_stats(small_index):
    _, shards = small_index
    result = CliRunner().invoke(main, ["stats", "--shards", str(shards), "--json"])
    assert result.exit_code == 0, result.output
    stats = json.loads(result.output)
    assert stats["motions"] == 5 and stats["shards"] == 1 and stats["feature"] == DEFAULT_FEATURE
    assert stats["landmarks"] < stats["frames"] and stats["bytes"] > 0 and stats["delta"] == default_delta(DEFAULT_FEATURE)
    text = CliRunner().invoke(main, ["stats", "--shards", str(shards)]).output
    assert "motions: 5" in text


@pytest.mark.parametrize("frames, message", [("300:100", "START is after END"), ("abc", "is not START:END"),
                                             ("100:99999", "outside"), ("0:50", "outside")])
def test_query_frame_errors(small_index, frames, message):
    lib, shards = small_index
    result = CliRunner().invoke(query_main, ["--shards", str(shards), str(lib / "16" / "16_15.amc"), "--frames", frames])
    assert result.exit_code != 0 and message in result.output
    assert "Traceback" not in result.output


def test_query_without_index_or_skeleton(small_index, tmp_path):
    lib, shards = small_index
    amc = lib / "16" / "16_15.amc"
    result = CliRunner().invoke(query_main, ["--shards", str(tmp_path / "none"), str(amc), "--frames", "1:100"])
    assert result.exit_code == 1 and "no SMoFinder index" in result.output
    lone = tmp_path / "lone.amc"
    shutil.copy(amc, lone)
    result = CliRunner().invoke(query_main, ["--shards", str(shards), str(lone), "--frames", "1:100"])
    assert result.exit_code == 1 and "missing skeleton" in result.output and str(lone) in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)


def test_index_reports_bad_files_and_exits_1(cmu, tmp_path):
    lib = tmp_path / "lib" / "16"
    lib.mkdir(parents=True)
    shutil.copy(cmu / "16" / "16.asf", lib)
    shutil.copy(cmu / "16" / "16_35.amc", lib)
    (lib / "16_99.amc").write_text("1\nroot 1 2 3\n")
    result = CliRunner().invoke(main, ["index", str(lib.parent), "--shards", str(tmp_path / "s"), "-j", "1", "-q"])
    assert result.exit_code == 1
    assert f"{lib / '16_99.amc'}:2: bone 'root' has 3 values, expected 6" in result.output
    assert "indexed 1 motions" in result.output and "1 file(s) skipped" in result.output


def test_help_explains(small_index):
    for args in (["--help"], ["index", "--help"], ["query", "--help"], ["stats", "--help"], ["demo", "--help"]):
        result = CliRunner().invoke(main, args)
        assert result.exit_code == 0 and "Usage" in result.output
    assert "1-based, inclusive" in CliRunner().invoke(query_main, ["--help"]).output


def test_demo_on_a_folder(small_index, tmp_path):
    lib, _ = small_index
    result = CliRunner().invoke(main, ["demo", str(lib), "--shards", str(tmp_path / "d"), "-j", "1"])
    assert result.exit_code == 0, result.output
    assert "query:" in result.output and "16_01" in result.output.split("query:")[1]


def test_builtin_demo(tmp_path):
    """The packaged library (no shared data needed): the cartwheel finds the other cartwheel."""
    result = CliRunner().invoke(main, ["demo", "--shards", str(tmp_path / "demo"), "-j", "1"])
    assert result.exit_code == 0, result.output
    assert "12 motions" in result.output
    ranked = [line.split()[1] for line in result.output.splitlines() if line.strip()[:1].isdigit()]
    assert ranked[:2] == ["49_06", "49_07"]
