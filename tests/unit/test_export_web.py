"""Exports from the web API: ``GET /api/export`` of an indexed motion and of
an upload, in every format, read back and found the same; its errors; and
``POST /api/query`` with ``"format": "csv"`` (synthetic files: tests/unit/synth.py)."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

import smofinder
from smofinder.motions.export import export_passage
from smofinder.feature.kinds import features
from smofinder.formats.amc import read_amc
from smofinder.formats.asf import read_asf
from smofinder.motions.load import read_bvh, read_motion
from smofinder.web import App
from tests.unit.test_export import TOL
from tests.web_helpers import call, running


@pytest.fixture(scope="module")
def served(files, tmp_path_factory):
    asf, amc, bvh = files
    root = tmp_path_factory.mktemp("export-served")
    shards = root / "shards"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        smofinder.build_index(amc.parent.parent, shards, jobs=1)
    app = App(shards, amc.parent.parent)
    with running(app) as server:
        ids = {m["format"]: m["id"] for m in app.index.motions()}
        yield server, ids
    app.close()


def test_web_export_of_an_indexed_motion(served, files, tmp_path):
    server, ids = served
    asf, amc, bvh = files
    status, headers, body = call(server, "GET", f"/api/export?motion_id={ids['amc']}&start=50&end=120&format=amc")
    assert status == 200 and headers["Content-Type"] == "application/octet-stream"
    assert headers["Content-Disposition"].startswith('attachment; filename="07_01_50-120.amc"')
    assert body == export_passage(amc, 50, 120, tmp_path / "same.amc").files[0].read_bytes()
    status, headers, body = call(server, "GET", f"/api/export?motion_id={ids['amc']}&start=50&end=120&format=asf")
    assert status == 200 and body == asf.read_bytes() and 'filename="07_01_50-120.asf"' in headers["Content-Disposition"]
    status, headers, body = call(server, "GET", f"/api/export?motion_id={ids['amc']}&start=50&end=120&format=bvh")
    (tmp_path / "web.bvh").write_bytes(body)
    sk, mo = read_motion(amc, asf)
    bsk, bmo = read_bvh(tmp_path / "web.bvh", tpose="keep")
    assert np.abs(features(bsk, bmo, "angles28") - features(sk, mo.slice(49, 120), "angles28")).max() < TOL
    status, _, body = call(server, "GET", f"/api/export?motion_id={ids['bvh']}&format=bvh")  # the whole motion
    assert status == 200 and b"Frames: 150\n" in body  # rows 2..151, the T-pose row dropped as indexed


def test_web_export_of_an_upload(served, files, tmp_path):
    server, _ = served
    asf, amc, bvh = files
    status, _, up = call(server, "POST", "/api/uploads", {"name": "mine.amc", "amc": amc.read_text(), "asf": asf.read_text()})
    assert status == 201
    for fmt in ("amc", "asf", "bvh"):
        status, headers, body = call(server, "GET", f"/api/export?upload={up['id']}&start=3&end=30&format={fmt}")
        assert status == 200 and f'filename="mine_3-30.{fmt}"' in headers["Content-Disposition"]
        (tmp_path / f"u.{fmt}").write_bytes(body)
    sk, mo = read_motion(amc, asf)
    clip = mo.slice(2, 30)
    usk = read_asf(tmp_path / "u.asf")
    umo = read_amc(tmp_path / "u.amc", usk)
    for name, values in clip.values.items():
        assert np.array_equal(umo.values[name], values)  # the same numbers, written from the parsed values
    assert np.abs(features(usk, umo, "angles28") - features(sk, clip, "angles28")).max() < TOL
    bsk, bmo = read_bvh(tmp_path / "u.bvh", tpose="keep")
    assert np.abs(features(bsk, bmo, "angles28") - features(sk, clip, "angles28")).max() < TOL


@pytest.mark.parametrize("query,status,fragment", [
    ("motion_id=0&start=1&end=2", 400, "give the format"),
    ("motion_id=0&format=csv", 400, "format must be one of bvh, amc, asf"),
    ("motion_id=0&upload=0123456789abcdef&format=bvh", 400, "exactly one of motion_id and upload"),
    ("format=bvh", 400, "exactly one of motion_id and upload"),
    ("motion_id=0&start=5&end=1&format=bvh", 400, "reversed"),
    ("motion_id=0&start=1&end=99999&format=amc", 400, "outside"),
    ("motion_id=12345&format=bvh", 404, "no motion 12345"),
    ("upload=0123456789abcdef&format=bvh", 404, "no upload"),
    ("upload=xyz&format=bvh", 400, "16 hex digits"),
    ("motion_id=0&format=bvh&path=/etc/passwd", 400, "unknown parameter"),
])
def test_web_export_errors(served, query, status, fragment):
    server, ids = served
    query = query.replace("motion_id=0", f"motion_id={ids['amc']}")
    got, headers, body = call(server, "GET", f"/api/export?{query}")
    assert got == status and fragment in body["error"], body


def test_web_query_results_as_csv(served):
    server, ids = served
    clip = {"motion_id": ids["amc"], "start": 20, "end": 140, "k": 3}
    status, _, answer = call(server, "POST", "/api/query", clip)
    assert status == 200
    status, headers, body = call(server, "POST", "/api/query", dict(clip, format="csv"))
    assert status == 200 and headers["Content-Type"] == "text/csv; charset=utf-8"
    assert 'filename="07_01_20-140_results.csv"' in headers["Content-Disposition"]
    rows = body.decode().splitlines()
    assert rows[0] == "rank,motion,motion_id,start,end,start_seconds,end_seconds,distance,fps,description,file"
    assert len(rows) == 1 + len(answer["results"]) and rows[1].startswith(f"1,{answer['results'][0]['motion']},")
    status, _, bad = call(server, "POST", "/api/query", dict(clip, format="xml"))
    assert status == 400 and "format must be one of 'json', 'csv'" in bad["error"]
