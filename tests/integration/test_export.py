"""Exports of the real CMU, HDM05 and BVH files, read back and found the same:
same format, the frames as written; AMC → BVH, features equal to 1e-6 (and
mapped by ``asf-names``); BVH → AMC, features equal to 1e-6 on every bone of
non-zero length, the bones renamed to the CMU ones."""
from __future__ import annotations

import warnings

import numpy as np
import pytest
from click.testing import CliRunner

from smofinder.cli import main
from smofinder.core.constants import CANONICAL_BONES
from smofinder.core.errors import ExportError
from smofinder.motions.export import export_passage
from smofinder.feature.kinds import features
from smofinder.formats.amc import read_amc
from smofinder.formats.asf import read_asf
from smofinder.motions.load import read_bvh, read_motion

TOL = 1e-6


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the mapping's notes on zero-length bones
        yield


def _amc_cases(cmu, hdm05):
    return [(cmu / "16" / "16_01.amc", cmu / "16" / "16.asf", 40, 280),
            (cmu / "49" / "49_06.amc", cmu / "49" / "49.asf", 120, 360),
            (hdm05 / "kickLFront1Reps" / "HDM_bd_kickLFront1Reps_001_120.amc", hdm05 / "asf" / "HDM_bd.asf", 10, 150)]


def test_amc_exports_read_back_the_same(cmu, hdm05, tmp_path):
    for amc, asf, start, end in _amc_cases(cmu, hdm05):
        sk, mo = read_motion(amc, asf)
        clip = mo.slice(start - mo.first_frame, end - mo.first_frame + 1)
        export_passage(amc, start, end, tmp_path / "same.amc", asf, force=True)
        assert (tmp_path / "same.asf").read_bytes() == asf.read_bytes()
        same = read_amc(tmp_path / "same.amc", read_asf(tmp_path / "same.asf"))
        assert same.first_frame == 1 and all(np.array_equal(same.values[b], v) for b, v in clip.values.items())
        export_passage(amc, start, end, tmp_path / "other.bvh", asf, force=True)
        bsk, bmo = read_bvh(tmp_path / "other.bvh", tpose="keep", up="y")
        assert bsk.mapping.name == "asf-names" and bmo.n_frames == end - start + 1
        for kind in ("angles28", "posH93", "posH93rel"):
            assert np.abs(features(bsk, bmo, kind) - features(sk, clip, kind)).max() < TOL, (amc.name, kind)
        auto, _ = read_bvh(tmp_path / "other.bvh", tpose="keep")
        assert auto.up == "+y"


def test_a_lying_passage_is_read_with_its_up_axis_given(hdm05, tmp_path):
    """The reader finds a BVH file's up axis from the motion; a passage lying on the floor needs ``up="y"``
    for the heading features (angles28 does not depend on it)."""
    amc = hdm05 / "lieDownFloor" / "HDM_mm_lieDownFloor_016_120.amc"
    asf = hdm05 / "asf" / "HDM_mm.asf"
    sk, mo = read_motion(amc, asf)
    start, end = mo.n_frames // 4, 3 * mo.n_frames // 4
    export_passage(amc, start, end, tmp_path / "lie.bvh", asf)
    clip = mo.slice(start - 1, end)
    bsk, bmo = read_bvh(tmp_path / "lie.bvh", tpose="keep")
    assert np.abs(features(bsk, bmo, "angles28") - features(sk, clip, "angles28")).max() < TOL
    bsk, bmo = read_bvh(tmp_path / "lie.bvh", tpose="keep", up="y")
    assert np.abs(features(bsk, bmo, "posH93") - features(sk, clip, "posH93")).max() < TOL


@pytest.mark.parametrize("take", ["cmu/02/02_01.bvh", "cmu/09/09_01.bvh", "other/przestr-asfnames/16_01.bvh",
                                  "other/bvh11/131_03.bvh"])
def test_bvh_exports_read_back_the_same(bvh, tmp_path, take):
    path = bvh / take
    sk, mo = read_bvh(path)
    start, end = mo.first_frame + 5, mo.first_frame + mo.n_frames - 6
    clip = mo.slice(5, mo.n_frames - 5)
    reference = features(sk, clip, "angles28")
    export_passage(path, start, end, tmp_path / "same.bvh")
    up = sk.up.lstrip("+")
    same_sk, same = read_bvh(tmp_path / "same.bvh", tpose="keep", up=up)
    assert np.array_equal(same.values, clip.values) and same.fps == mo.fps
    assert np.abs(features(same_sk, same, "angles28") - reference).max() == 0
    export_passage(path, start, end, tmp_path / "other.amc")
    asf = read_asf(tmp_path / "other.asf")
    amc = read_amc(tmp_path / "other.amc", asf, fps=mo.fps)
    assert asf.feature_bones == sk.feature_bones  # the CMU bones, in CMU order
    kept = [i for i, b in enumerate(sk.feature_bones) if sk.mapping.kind[CANONICAL_BONES.index(b)] == "bone"]
    assert len(kept) >= 20
    assert np.abs(features(asf, amc, "angles28") - reference)[:, kept].max() < TOL


def test_a_bvh_without_an_asf_form_is_refused_in_one_line(bvh, tmp_path):
    path = bvh / "other" / "bandai-namco" / "dataset-1_walk_normal_001.bvh"
    with pytest.raises(ExportError, match="moves by its .position channel: an ASF bone cannot stretch"):
        export_passage(path, 1, 10, tmp_path / "x.amc")
    assert list(tmp_path.iterdir()) == []
    export_passage(path, 1, 10, tmp_path / "x.bvh")  # its own format is a copy


def test_an_indexed_motion_exports_as_its_file_does(cmu, cmu_index, tmp_path):
    rec = next(m for m in cmu_index.motions() if m["name"] == "16_01")
    cmu_index.export(rec["id"], 40, 280, tmp_path / "indexed.amc")
    export_passage(cmu / "16" / "16_01.amc", 40, 280, tmp_path / "file.amc")
    assert (tmp_path / "indexed.amc").read_bytes() == (tmp_path / "file.amc").read_bytes()
    assert (tmp_path / "indexed.asf").read_bytes() == (cmu / "16" / "16.asf").read_bytes()


def test_the_command_line_exports_a_real_take(bvh, tmp_path):
    path = bvh / "cmu" / "02" / "02_01.bvh"
    result = CliRunner().invoke(main, ["export", str(path), "--frames", "2:101", "-o", str(tmp_path / "walk.amc")])
    assert result.exit_code == 0, result.output
    assert "(100 frame(s), converted to AMC)" in result.output and (tmp_path / "walk.asf").is_file()
    assert read_amc(tmp_path / "walk.amc", read_asf(tmp_path / "walk.asf")).n_frames == 100
