"""The web app's JSON API: answers, parameter checks, traversal attempts, uploads, builds."""
from __future__ import annotations

import http.client
import shutil
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

import smofinder
from smofinder.query.settings import DEFAULTS
from smofinder.web import App
from tests.oracles import naive_bvh
from tests.web_helpers import call, running

MAPPING_FILE = Path(__file__).parents[1] / "data" / "iclone_cc_base.toml"


@pytest.fixture(scope="module")
def server(cmu, cmu_index):
    app = App(cmu_index.directory, library_root=cmu)
    with running(app, max_body=4 << 20) as srv:
        yield srv
    app.close()


@pytest.fixture(scope="module")
def ids(server):
    _, _, res = call(server, "GET", "/api/motions?limit=1000")
    return {m["name"]: m["id"] for m in res["motions"]}


def _error(server, method, path, status, body=None, **kw):
    got, headers, payload = call(server, method, path, body, **kw)
    assert got == status, (path, body, payload)
    assert isinstance(payload, dict) and payload["status"] == status and payload["error"], payload
    return payload["error"]


def test_page_and_static_files(server):
    status, headers, body = call(server, "GET", "/")
    assert status == 200 and headers["Content-Type"].startswith("text/html")
    assert b"/static/app.js" in body and "default-src 'self'" in headers["Content-Security-Policy"]
    for name, kind in (("app.js", "text/javascript"), ("style.css", "text/css")):
        status, headers, body = call(server, "GET", f"/static/{name}")
        assert status == 200 and headers["Content-Type"].startswith(kind) and len(body) > 500
    # Everything the page needs ships with it: no address elsewhere.
    for name in ("/", "/static/app.js", "/static/style.css"):
        text = call(server, "GET", name)[2].decode()
        assert "http://" not in text and "https://" not in text and "//cdn" not in text


def test_index_status_and_motion_list(server, cmu_index):
    status, _, res = call(server, "GET", "/api/index")
    assert status == 200 and res["stats"]["motions"] == cmu_index.stats()["motions"] == 186
    assert res["build"]["state"] == "idle"
    assert res["max_body"] == server.max_body > 0  # the page checks an upload's size against it before sending
    _, _, res = call(server, "GET", "/api/motions?q=cartwheel")
    assert [m["name"] for m in res["motions"]] == ["05_06", "49_06", "49_07"]
    assert res["motions"][1]["description"] == "cartwheel" and res["motions"][1]["n_frames"] == 481
    _, _, res = call(server, "GET", "/api/motions?q=49_0")
    assert res["total"] == 8 and all(m["name"].startswith("49_0") for m in res["motions"])
    _, _, res = call(server, "GET", "/api/motions?q=DANCE%20arabesque")  # every word, any case
    assert res["total"] >= 2 and all("arabesque" in m["description"] for m in res["motions"])
    # A word matches at the start of a word ("ran" is not in "jete en tourant"), or in another form: ran, run.
    _, _, res = call(server, "GET", "/api/motions?q=ran")
    descriptions = [m["description"] for m in res["motions"]]
    assert "run" in descriptions and "run/jog" in descriptions and not any("tourant" in d for d in descriptions)
    _, _, res = call(server, "GET", "/api/motions?q=tour")
    assert res["total"] >= 4 and all("tourant" in m["description"] for m in res["motions"])
    _, _, page = call(server, "GET", "/api/motions?limit=5&offset=10")
    assert page["total"] == 186 and len(page["motions"]) == 5


def test_motion_and_positions(server, ids, cmu):
    mid = ids["49_06"]
    status, _, info = call(server, "GET", f"/api/motions/{mid}")
    assert status == 200 and info["name"] == "49_06" and info["fps"] == 120
    status, _, pos = call(server, "GET", f"/api/motions/{mid}/positions?start=100&end=199&step=4")
    assert status == 200
    assert pos["frames"] == list(range(100, 200, 4))
    n_joints = len(pos["joints"])
    assert n_joints == 31 and len(pos["edges"]) == 30 and len(pos["sides"]) == 30
    assert len(pos["positions"]) == len(pos["frames"]) * n_joints * 3
    import smofinder

    sk = smofinder.read_asf(cmu / "49/49.asf")
    expect = smofinder.positions(sk, smofinder.read_amc(cmu / "49/49_06.amc", sk))[99:199:4]
    assert np.allclose(np.reshape(pos["positions"], expect.shape), expect, atol=1e-3)
    _, _, whole = call(server, "GET", f"/api/motions/{mid}/positions")
    assert whole["start"] == 1 and whole["end"] == 481 and whole["step"] == 4


def test_gzip_when_asked(server, ids):
    conn = http.client.HTTPConnection(*server.server_address[:2])
    conn.request("GET", f"/api/motions/{ids['49_21']}/positions", headers={"Accept-Encoding": "gzip"})
    r = conn.getresponse()
    body = r.read()
    assert r.status == 200 and r.getheader("Content-Encoding") == "gzip"
    import gzip
    import json

    assert len(json.loads(gzip.decompress(body))["frames"]) == len(range(0, 2422, 4))


@pytest.mark.parametrize("path, status", [
    ("/api/motions/abc", 400), ("/api/motions/-1", 400), ("/api/motions/99999", 404),
    ("/api/motions/1.5/positions", 400),
    ("/api/motions/{id}/positions?start=300&end=200", 400),
    ("/api/motions/{id}/positions?start=0", 400),
    ("/api/motions/{id}/positions?end=482", 400),
    ("/api/motions/{id}/positions?step=0", 400),
    ("/api/motions/{id}/positions?step=x", 400),
    ("/api/motions/{id}/positions?start=1&start=2", 400),
    ("/api/motions/{id}/positions?path=/etc/passwd", 400),
    ("/api/motions?limit=0", 400), ("/api/motions?offset=-3", 400), ("/api/motions?sort=name", 400),
    ("/api/index?x=1", 400),
    ("/api/uploads/nothex/positions", 400), ("/api/uploads/0123456789abcdef/positions", 404),
    ("/api/nothing", 404),
])
def test_bad_parameters(server, ids, path, status):
    _error(server, "GET", path.replace("{id}", str(ids["49_06"])), status)


@pytest.mark.parametrize("path", [
    "/static/../server.py", "/static/..%2fserver.py", "/static/%2e%2e%2f%2e%2e%2fcli.py", "/static/",
    "/../../../../etc/passwd", "/static/..%2f..%2f..%2f..%2f..%2fetc%2fpasswd", "/api/motions/..%2f..%2fetc%2fpasswd",
    "/api/motions/%2e%2e/positions", "/api/uploads/..%2f..%2fetc/positions", "/etc/passwd", "//etc/passwd",
    "/static/app.js/../../api.py", "/static/app.js%00.png",
])
def test_traversal_attempts_get_nothing(server, path):
    status, _, payload = call(server, "GET", path)
    assert 400 <= status < 500
    assert isinstance(payload, dict) and "root:" not in str(payload) and "import" not in str(payload)


def test_paths_in_bodies_are_not_files(server):
    assert "motion_id must be an integer" in _error(server, "POST", "/api/query",
                                                    400, {"motion_id": "../../etc/passwd", "start": 1, "end": 2})
    assert "upload id" in _error(server, "POST", "/api/query", 400, {"upload_id": "../../etc/passwd", "start": 1, "end": 2})
    assert "unknown field" in _error(server, "POST", "/api/query", 400, {"path": "/etc/passwd", "start": 1, "end": 2})


def test_query_finds_the_other_cartwheel(server, ids):
    t0 = time.perf_counter()
    status, _, res = call(server, "POST", "/api/query", {"motion_id": ids["49_06"], "start": 120, "end": 360, "k": 5})
    assert status == 200 and time.perf_counter() - t0 < 10
    assert [r["motion"] for r in res["results"][:2]] == ["49_06", "49_07"]
    assert res["results"][1]["description"] == "cartwheel" and res["results"][1]["motion_id"] == ids["49_07"]
    assert res["query"] == {"name": "49_06", "start": 120, "end": 360, "k": 5, "epsilon": DEFAULTS.epsilon, "dtw": "exact",
                            "per_motion": None, "exclude_motion": False}


@pytest.mark.parametrize("change, fragment", [
    ({"k": 0}, "k must be within"), ({"k": "3"}, "k must be an integer"), ({"k": True}, "k must be an integer"),
    ({"k": 101}, "k must be within"), ({"epsilon": -1}, "epsilon must be within"),
    ({"epsilon": "nan"}, "epsilon must be a number"), ({"epsilon": None}, "epsilon must be a number"),
    ({"dtw": "slow"}, "dtw must be"), ({"start": 360, "end": 120}, "reversed"),
    ({"start": 0}, "outside"), ({"end": 100000}, "outside"), ({"start": None}, "start must be an integer"),
    ({"motion_id": 99999}, "no motion 99999"), ({"upload_id": "0123456789abcdef"}, "exactly one"),
    ({"limit": 3}, "unknown field"),
])
def test_query_parameter_errors(server, ids, change, fragment):
    body = {"motion_id": ids["49_06"], "start": 120, "end": 360, **change}
    status, _, payload = call(server, "POST", "/api/query", body)
    assert 400 <= status < 500 and fragment in payload["error"], payload


def test_request_body_errors(server):
    assert "JSON" in _error(server, "POST", "/api/query", 415, raw=b"k=1", headers={"Content-Type": "application/x-www-form-urlencoded"})
    assert "not valid JSON" in _error(server, "POST", "/api/query", 400, raw=b"{nope", headers={"Content-Type": "application/json"})
    assert "JSON object" in _error(server, "POST", "/api/query", 400, raw=b"[1, 2]", headers={"Content-Type": "application/json"})
    # No Content-Length: refused without waiting for a body.
    conn = http.client.HTTPConnection(*server.server_address[:2], timeout=10)
    conn.putrequest("POST", "/api/query")
    conn.putheader("Content-Type", "application/json")
    conn.endheaders()
    assert conn.getresponse().status == 411
    assert "not allowed" in _error(server, "GET", "/api/query", 405)
    assert "not allowed" in _error(server, "POST", "/api/motions", 405, {})
    assert "not allowed" in _error(server, "DELETE", "/api/motions/1", 405)


def test_host_header_must_name_this_machine(server):
    assert "is not this server" in _error(server, "GET", "/api/index", 403, headers={"Host": "attacker.example"})
    assert call(server, "GET", "/api/index", headers={"Host": f"localhost:{server.server_address[1]}"})[0] == 200


def test_align(server, ids):
    _, _, res = call(server, "POST", "/api/query", {"motion_id": ids["49_06"], "start": 120, "end": 360, "k": 2})
    r = res["results"][1]
    status, _, al = call(server, "POST", "/api/align", {"motion_id": ids["49_06"], "start": 120, "end": 360,
                                                        "result": {"motion_id": r["motion_id"], "start": r["start"], "end": r["end"]}})
    assert status == 200
    frames = np.array(al["result_frames"])
    assert len(frames) == 241 and np.all(np.diff(frames) >= 0)
    assert frames[0] == r["start"] and r["start"] <= frames.min() and frames.max() <= r["end"]
    bad = {"motion_id": ids["49_06"], "start": 120, "end": 360, "result": {"motion_id": r["motion_id"], "start": r["start"], "end": 99999}}
    assert "outside" in _error(server, "POST", "/api/align", 400, bad)
    assert "result must be an object" in _error(server, "POST", "/api/align", 400, {**bad, "result": 3})


def test_upload_play_and_query(server, cmu):
    amc = (cmu / "49/49_07.amc").read_bytes().decode("latin-1")
    asf = (cmu / "49/49.asf").read_bytes().decode("latin-1")
    status, _, up = call(server, "POST", "/api/uploads", {"name": "../../mine.amc", "amc": amc, "asf": asf})
    assert status == 201 and up["name"] == "mine" and up["n_frames"] == 471 and len(up["id"]) == 16
    status, _, pos = call(server, "GET", f"/api/uploads/{up['id']}/positions?start=10&end=20&step=1")
    assert status == 200 and pos["frames"] == list(range(10, 21))
    status, _, res = call(server, "POST", "/api/query", {"upload_id": up["id"], "start": 57, "end": 265, "k": 3})
    assert status == 200 and res["results"][0]["motion"] == "49_07" and res["query"]["name"] == "mine"


def test_upload_errors(server, cmu):
    asf = (cmu / "49/49.asf").read_text(encoding="latin-1")
    message = _error(server, "POST", "/api/uploads", 400, {"name": "bad.amc", "amc": "1\nroot 0 0 0 0 0 zero\n", "asf": asf})
    assert message.startswith("upload refused: bad:") and "smofinder-uploads" not in message
    assert "'amc'" in _error(server, "POST", "/api/uploads", 400, {"asf": asf})
    assert "must be a string" in _error(server, "POST", "/api/uploads", 400, {"amc": 5, "asf": asf})
    big = {"name": "big.amc", "amc": "0" * (5 << 20), "asf": asf}
    assert "limit" in _error(server, "POST", "/api/uploads", 413, big)
    assert "of a BVH file ('bvh'), or the bytes of a glTF" in _error(server, "POST", "/api/uploads", 400, {"bvh": "x", "asf": asf})
    assert "unknown field" in _error(server, "POST", "/api/uploads", 400, {"bvh": "x", "path": "/etc/passwd"})
    message = _error(server, "POST", "/api/uploads", 400, {"name": "bad.bvh", "bvh": "HIERARCHY\nROOT A\n{\n"})
    assert message.startswith("upload refused: bad") and "smofinder-uploads" not in message


@pytest.fixture(scope="module")
def mixed(cmu, bvh, tmp_path_factory):
    """A server of a posH93 index of 02_01 as AMC (120 fps), as cgspeed BVH,
    as a Z-up copy of that BVH, and as the 60 fps iClone take (with its mapping)."""
    lib = tmp_path_factory.mktemp("mixed-lib")
    (lib / "amc").mkdir()
    for name in ("02.asf", "02_01.amc"):
        shutil.copy(cmu / "02" / name, lib / "amc")
    shutil.copy(bvh / "cmu/02/02_01.bvh", lib)
    (lib / "z").mkdir()
    (lib / "z/02_01z.bvh").write_text(naive_bvh.z_up((bvh / "cmu/02/02_01.bvh").read_text()))
    shutil.copy(bvh / "other/iclone-cmu/002_01.bvh", lib)
    shards = tmp_path_factory.mktemp("mixed-shards")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        report = smofinder.build_index(lib, shards, feature="posH93", jobs=2,
                                       bvh=smofinder.BVHOptions(mapping_file=str(MAPPING_FILE)))
    assert not report.failures, report.failures
    app = App(shards, library_root=lib)
    with running(app, max_body=4 << 20) as srv:
        _, _, res = call(srv, "GET", "/api/motions")
        yield srv, {(m["name"], m["format"]): m for m in res["motions"]}
    app.close()


@pytest.mark.filterwarnings("ignore:.*(zero length|no joint for)")  # the substitutes, said once
def test_positions_of_an_indexed_z_up_bvh_motion(mixed, bvh):
    srv, motions = mixed
    assert {(k, m["fps"]) for k, m in motions.items()} == {
        (("02_01", "amc"), 120), (("02_01", "bvh"), 120), (("02_01z", "bvh"), 120), (("002_01", "bvh"), 60)}
    _, _, folders = call(srv, "GET", "/api/folders")
    assert folders["folders"] == [".", "amc", "z"]  # BVH files make a library folder too
    z = motions[("02_01z", "bvh")]
    status, _, pos = call(srv, "GET", f"/api/motions/{z['id']}/positions?start=2&end=101")
    assert status == 200 and pos["format"] == "bvh" and pos["step"] == 4 and pos["frames"] == list(range(2, 102, 4))
    joints = pos["joints"]
    assert "Zup" not in joints and joints[0] == "Hips" and len(pos["edges"]) == len(pos["sides"]) == len(joints) - 1
    side = {joints[b]: s for (a, b), s in zip(pos["edges"], pos["sides"])}
    assert side["LeftUpLeg"] == "l" and side["RightArm"] == "r" and side["Head"] == "c"
    points = np.reshape(pos["positions"], (len(pos["frames"]), len(joints), 3))
    sk, m = smofinder.read_bvh(bvh / "cmu/02/02_01.bvh")  # the same take, y up as written
    expect = smofinder.positions(sk, m)[::4][:len(pos["frames"])]
    assert np.allclose(points, expect, atol=2e-3)  # the Z-up copy, turned y-up again
    head, foot = joints.index("Head"), joints.index("LeftFoot")
    assert points[:, head, 1].mean() > points[:, foot, 1].mean() + 20 and pos["ground"] < points[:, foot, 1].min() + 1e-3


@pytest.mark.filterwarnings("ignore:.*(zero length|no joint for)")  # the substitutes, said once
def test_a_bvh_upload_finds_its_take(mixed, bvh):
    srv, motions = mixed
    text = (bvh / "cmu/02/02_01.bvh").read_text(encoding="latin-1")
    status, _, up = call(srv, "POST", "/api/uploads", {"name": "walk.bvh", "bvh": text})
    assert status == 201 and (up["name"], up["format"], up["n_frames"], up["first_frame"], up["fps"]) == \
        ("walk", "bvh", 343, 2, 120)
    status, _, pos = call(srv, "GET", f"/api/uploads/{up['id']}/positions?start=2&end=11&step=1")
    assert status == 200 and pos["frames"] == list(range(2, 12)) and pos["format"] == "bvh"
    status, _, res = call(srv, "POST", "/api/query", {"upload_id": up["id"], "start": 42, "end": 281, "k": 4})
    assert status == 200 and res["query"]["name"] == "walk"
    assert {r["motion"] for r in res["results"][:3]} == {"02_01", "02_01z"}


@pytest.mark.filterwarnings("ignore:.*(zero length|no joint for)")  # the substitutes, said once
def test_align_across_frame_rates(mixed):
    """The 60 fps iClone clip against the 120 fps AMC take: clip row r is AMC
    frame 2r - 1 (the same instant), and the DTW path says so."""
    srv, motions = mixed
    clip, amc = motions[("002_01", "bvh")], motions[("02_01", "amc")]
    body = {"motion_id": clip["id"], "start": 31, "end": 150, "result": {"motion_id": amc["id"], "start": 61, "end": 300}}
    status, _, res = call(srv, "POST", "/api/align", body)
    assert status == 200
    error = np.abs(np.array(res["result_frames"]) - (2 * np.arange(31, 151) - 1))
    assert len(error) == 120 and np.median(error) <= 1 and error.max() <= 12, error
    status, _, res = call(srv, "POST", "/api/query", {"motion_id": clip["id"], "start": 31, "end": 150, "k": 5})
    found = [r for r in res["results"] if r["motion"] == "02_01"]
    assert found and abs(found[0]["start"] - 61) <= 12 and abs(found[0]["end"] - 300) <= 12, found


def _small_library(cmu, folder, trials=True):
    (folder / "49").mkdir(parents=True)
    for name in ("49.asf", "49_06.amc", "49_07.amc"):
        shutil.copy(cmu / "49" / name, folder / "49" / name)
    if trials:
        (folder / "trials.tsv").write_text("trial\tsubject\tdescription\n49_06\t49\tcartwheel\n49_07\t49\tcartwheel\n")
    return folder


def _wait_for_build(srv, timeout=120):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        t0 = time.perf_counter()
        _, _, res = call(srv, "GET", "/api/index")
        assert time.perf_counter() - t0 < 2, "the status call is answered while the build runs"
        if res["build"]["state"] != "running":
            return res
        time.sleep(0.1)
    raise AssertionError("the build did not finish")


def test_build_from_a_library_folder(cmu, tmp_path):
    root = tmp_path / "root"
    _small_library(cmu, root / "lib")
    (root / "empty").mkdir()
    app = App(tmp_path / "shards", library_root=root)
    with running(app) as srv:
        assert "no index" in _error(srv, "GET", "/api/motions", 409)
        _, _, folders = call(srv, "GET", "/api/folders")
        assert folders["folders"] == [".", "lib", "lib/49"]
        assert "outside the library root" in _error(srv, "POST", "/api/index", 400, {"folder": "../"})
        assert "outside the library root" in _error(srv, "POST", "/api/index", 400, {"folder": "/etc"})
        assert "no folder" in _error(srv, "POST", "/api/index", 400, {"folder": "lib/nothing"})
        assert "mode must be" in _error(srv, "POST", "/api/index", 400, {"folder": "lib", "mode": "wipe"})
        status, _, started = call(srv, "POST", "/api/index", {"folder": "lib"})
        assert status == 202 and started["build"]["state"] == "running"
        assert "already running" in _error(srv, "POST", "/api/index", 409, {"folder": "lib"})
        # The page keeps being answered while the build runs.
        assert call(srv, "GET", "/")[0] == 200
        res = _wait_for_build(srv)
        assert res["build"]["state"] == "done", res
        assert res["build"]["done"] == res["build"]["total"] == 2 and res["stats"]["motions"] == 2
        _, _, listed = call(srv, "GET", "/api/motions?q=cartwheel")
        assert [m["name"] for m in listed["motions"]] == ["49_06", "49_07"]
        # An update after a file changed: the served motion follows the new index.
        mid = listed["motions"][0]["id"]
        with open(root / "lib/49/49_06.amc", "a") as f:
            f.write("\n")
        assert "changed since it was indexed" in _error(srv, "GET", f"/api/motions/{mid}/positions", 410)
        call(srv, "POST", "/api/index", {"folder": "lib", "mode": "reindex"})
        res = _wait_for_build(srv)
        assert res["build"]["state"] == "done" and res["stats"]["motions"] == 2, res
        _, _, listed = call(srv, "GET", "/api/motions?q=49_06")
        assert call(srv, "GET", f"/api/motions/{listed['motions'][0]['id']}/positions?step=10")[0] == 200
    app.close()
