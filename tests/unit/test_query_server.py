"""``smofinder-query --server URL`` asks a running ``smofinder serve`` and prints
what the same query prints without it."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

import smofinder
from smofinder.cli import query_main
from smofinder.demo import unpack_demo_library
from smofinder.web import App
from tests.web_helpers import running


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    root = tmp_path_factory.mktemp("served")
    library = unpack_demo_library(root)
    shards = root / "shards"
    smofinder.build_index(library, shards, jobs=1)
    return library, shards


def _relative(matches: list[dict], library) -> list[dict]:
    """The matches of a local query as the server gives them: files relative to its library root."""
    return [dict(m, path=Path(m["path"]).relative_to(library.resolve()).as_posix()) for m in matches]


def test_the_server_answers_as_the_local_query_does(demo):
    library, shards = demo
    clip = [str(library / "49" / "49_06.amc"), "--frames", "120:360", "-k", "4", "--json"]
    local = CliRunner().invoke(query_main, ["--shards", str(shards), *clip])
    assert local.exit_code == 0, local.output
    with running(App(shards, library)) as server:
        url = server.url
        served = CliRunner().invoke(query_main, ["--server", url, *clip])
        assert served.exit_code == 0, served.output
        assert json.loads(served.output) == _relative(json.loads(local.output), library)
        table = CliRunner().invoke(query_main, ["--server", url, *clip[:-1]])
        assert table.exit_code == 0 and "49_06" in table.output and "rank" in table.output
        bad = CliRunner().invoke(query_main, ["--server", url, str(library / "49" / "49_06.amc"), "--frames", "1:99999"])
        assert bad.exit_code == 1 and "outside" in bad.output and "Traceback" not in bad.output


def test_per_motion_and_others_reach_the_server_and_the_page_s_api(demo):
    """``--per-motion`` and ``--others`` answer the same locally and through a
    server, and ``POST /api/query`` takes them as ``per_motion`` and ``exclude_motion``."""
    library, shards = demo
    clip = [str(library / "16" / "16_15.amc"), "--frames", "100:340", "-k", "8", "--json"]
    app = App(shards, library)
    with running(app) as server:
        for extra in (["--per-motion", "1"], ["--others"]):
            local = CliRunner().invoke(query_main, ["--shards", str(shards), *clip, *extra])
            served = CliRunner().invoke(query_main, ["--server", server.url, *clip, *extra])
            assert local.exit_code == 0 and served.exit_code == 0, (local.output, served.output)
            matches = json.loads(local.output)
            assert json.loads(served.output) == _relative(matches, library)
            names = [m["motion"] for m in matches]
            if extra == ["--others"]:
                assert "16_15" not in names
            else:
                assert names[0] == "16_15" and len(set(names)) == len(names)
        motion_id = next(m["id"] for m in smofinder.open_index(shards).motions() if m["name"] == "16_15")
        answer = app.query({"motion_id": motion_id, "start": 100, "end": 340, "k": 8, "exclude_motion": True})
        assert answer["results"] and all(r["motion"] != "16_15" for r in answer["results"])
        assert answer["query"]["exclude_motion"] is True


def test_no_server_is_a_one_line_error(demo, tmp_path):
    library, _ = demo
    result = CliRunner().invoke(query_main, ["--server", "http://127.0.0.1:9", str(library / "49" / "49_06.amc"),
                                             "--frames", "120:360"])
    assert result.exit_code == 1 and "no SMoFinder server answers at http://127.0.0.1:9" in result.output


def test_the_server_reads_only_indexed_or_library_files(demo, tmp_path):
    library, shards = demo
    outside = tmp_path / "elsewhere.amc"
    outside.write_bytes((library / "49" / "49_06.amc").read_bytes())
    with running(App(shards, library / "49")) as server:
        url = server.url
        result = CliRunner().invoke(query_main, ["--server", url, str(outside), "--frames", "1:100",
                                                 "--asf", str(library / "49" / "49.asf")])
        assert result.exit_code == 1 and "no such file in the library" in result.output
        assert str(outside) not in result.output and str(library) not in result.output


def test_a_server_with_a_token_is_asked_with_smofinder_token(demo):
    library, shards = demo
    clip = [str(library / "49" / "49_06.amc"), "--frames", "120:360", "-k", "2", "--json"]
    with running(App(shards, library), token="cli-token-123") as server:
        refused = CliRunner().invoke(query_main, ["--server", server.url, *clip])
        assert refused.exit_code == 1 and "needs its token" in refused.output
        served = CliRunner().invoke(query_main, ["--server", server.url, *clip], env={"SMOFINDER_TOKEN": "cli-token-123"})
        assert served.exit_code == 0 and json.loads(served.output)[0]["path"] == "49/49_06.amc", served.output
