"""Uploads of glTF and GLB files to the web API (``POST /api/uploads`` with
``"gltf"``: the file's bytes in base64): read as the command line reads them,
queried, played; a ``.gltf`` whose buffer is a file of its own, and bytes that
are not base64, refused in one line (synthetic files: tests/unit/synth.py)."""
from __future__ import annotations

import base64
import json
import warnings

import numpy as np
import pytest

import smofinder
from smofinder.feature.kinds import features
from smofinder.formats.bvh import read_bvh_file
from smofinder.web import App
from tests.oracles.gltf_writer import write_gltf
from tests.web_helpers import call, running


@pytest.fixture(scope="module")
def served(files, tmp_path_factory):
    asf, amc, bvh = files
    root = tmp_path_factory.mktemp("gltf-served")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        smofinder.build_index(amc.parent, root / "shards", jobs=1)
    app = App(root / "shards", amc.parent)
    with running(app) as server:
        yield server, app
    app.close()


def _b64(path) -> str:
    return base64.b64encode(path.read_bytes()).decode()


@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_a_gltf_upload_is_read_queried_and_played(served, files, tmp_path, suffix):
    server, _ = served
    _, _, bvh = files
    path = write_gltf(*read_bvh_file(bvh), tmp_path / f"walk{suffix}")
    status, _, up = call(server, "POST", "/api/uploads", {"name": path.name, "gltf": _b64(path)})
    assert status == 201, up
    assert up["name"] == "walk" and up["format"] == "gltf" and up["fps"] == 120 and up["n_frames"] == 151
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sk, m = smofinder.read_bvh(path)
        assert sk.mapping is not None
        want = features(sk, m, "angles28")
    status, _, res = call(server, "POST", "/api/query", {"upload_id": up["id"], "start": 20, "end": 90, "k": 3})
    assert status == 200 and res["results"], res
    status, _, pos = call(server, "GET", f"/api/uploads/{up['id']}/positions?start=1&end=151")
    assert status == 200 and pos["format"] == "gltf" and pos["frames"][0] == 1
    assert np.isfinite(want).all()


def test_a_gltf_whose_buffer_is_a_file_of_its_own_is_refused(served, files, tmp_path):
    """No file beside an upload is ever opened: a buffer URI naming one is refused before reading."""
    server, app = served
    _, _, bvh = files
    path = write_gltf(*read_bvh_file(bvh), tmp_path / "walk.gltf")
    doc = json.loads(path.read_text())
    secret = tmp_path / "secret.bin"
    secret.write_bytes(base64.b64decode(doc["buffers"][0]["uri"].split(",", 1)[1]))  # a valid buffer, elsewhere
    doc["buffers"][0]["uri"] = str(secret)
    status, _, res = call(server, "POST", "/api/uploads",
                          {"name": "walk.gltf", "gltf": base64.b64encode(json.dumps(doc).encode()).decode()})
    assert status == 400 and "is a file of its own" in res["error"] and "\n" not in res["error"]
    assert str(app.uploads.folder) not in res["error"]
    assert not any(app.uploads.folder.iterdir())


@pytest.mark.parametrize("body,fragment", [
    ({"gltf": "not base64 at all!"}, "'gltf' is not base64"),
    ({"gltf": base64.b64encode(b"glTF and then nothing").decode()}, "not a readable glTF file"),
    ({"gltf": "", "bvh": "HIERARCHY"}, "an upload needs"),
    ({"gltf": "", "amc": "1", "asf": "x"}, "an upload needs"),
])
def test_bad_gltf_uploads_are_one_line_400s(served, body, fragment):
    server, _ = served
    status, _, res = call(server, "POST", "/api/uploads", {"name": "x.glb", **body})
    assert status == 400 and fragment in res["error"] and "\n" not in res["error"], res
