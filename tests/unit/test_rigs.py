"""The rigs people have (docs/rigs.md): each built rig of tests/rigs.py is
read with its shipped mapping; the automatic mapping, with the shipped ones
taken away, picks the same joints; non-humanoids are refused in one line."""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import smofinder
from smofinder.cli import main
from smofinder.core.errors import FormatError
from smofinder.feature.kinds import checked_features, features
from smofinder.formats.bvh import read_bvh_file
from smofinder.kinematics import bodycheck, mapping, pose
from smofinder.kinematics.mapping import MappingError
from tests import rigs
from tests.oracles import naive


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


def _starts(skeleton, smap) -> dict[str, str]:
    return {b: skeleton.joints[s].name for b, s in zip(mapping.BONES, smap.start) if s >= 0} | {
        "root": skeleton.joints[smap.root].name}


@pytest.mark.parametrize("rig", rigs.RIGS)
def test_shipped_mapping_reads_the_rig(rig, tmp_path):
    sk, m = smofinder.read_bvh(rigs.write(rig, tmp_path))
    assert sk.mapping is not None, sk.mapping_problem
    assert sk.mapping.name == rig
    assert sk.up == ("+z" if rigs.rig_parts(rig)[1] else "+y")
    assert np.isfinite(features(sk, m, "angles28")).all()


@pytest.mark.parametrize("rig", rigs.RIGS)
def test_automatic_mapping_agrees_with_the_shipped_one(rig, tmp_path, monkeypatch):
    sk, m = smofinder.read_bvh(rigs.write(rig, tmp_path, frames=4))
    shipped = sk.mapping
    monkeypatch.setattr(mapping, "SHIPPED", {})  # the shipped mappings taken away
    sk2, m2 = smofinder.read_bvh(rigs.write(rig, tmp_path, frames=4))
    assert sk2.mapping.name == mapping.AUTO
    assert _starts(sk2, sk2.mapping) == _starts(sk, shipped)
    np.testing.assert_allclose(features(sk2, m2, "angles28"), features(sk, m, "angles28"), atol=0.01)


@pytest.mark.parametrize("prefix", ["mixamorig:", "mixamorig7:", "", "Character1:mixamorig:"])
def test_any_mixamo_prefix(prefix, tmp_path):
    path = tmp_path / "mixamo.bvh"
    path.write_text(rigs.build("mixamo").replace("mixamorig:", prefix))
    assert smofinder.read_bvh(path)[0].mapping.name == "mixamo"


@pytest.mark.parametrize("variant", ["Bip01 ", "Bip01_", "Bip001 ", "Bip001_"])
def test_biped_name_variants(variant, tmp_path):
    path = tmp_path / "biped.bvh"
    sep = variant[-1]
    path.write_text(rigs.build("biped").replace(" L ", f"{sep}L{sep}").replace(" R ", f"{sep}R{sep}")
                    .replace("Bip01 ", variant).replace("Bip01\n", variant.strip() + "\n"))
    assert smofinder.read_bvh(path)[0].mapping.name == "biped"


def test_a_three_joint_chain_is_refused_in_one_line(tmp_path):
    path = tmp_path / "chain.bvh"
    path.write_text(rigs.chain(("X_a", "X_b", "X_c")))
    sk, m = smofinder.read_bvh(path)
    assert sk.mapping is None
    assert "\n" not in sk.mapping_problem and "not a humanoid" in sk.mapping_problem
    assert len(sk.mapping_problem) - len(str(path)) < 200  # one short line; the whole story in mapping_detail
    assert "every joint name begins with 'X_'" in sk.mapping_detail  # the prefix is named
    with pytest.raises(MappingError, match="not a humanoid"):
        features(sk, m, "angles28")


def test_a_quadruped_is_refused(tmp_path):
    """The Truebones elephant's layout (PeizhuoLi/ganimator data/Elephant): 3ds Max
    biped names, spine along +x, the 'arms' are front legs down to the ground."""
    text = rigs.build("biped")
    sk = smofinder.formats.bvh.read_bvh_file(_write(tmp_path, "b.bvh", text))[0]
    # turn the biped forward by 90 degrees at the spine and hang its arms down: a four-legged body
    parts, _ = rigs.rig_parts("biped")
    turned = []
    for p in parts:
        x, y, z = p.offset
        if p.name in ("Bip01 Spine1", "Bip01 Spine2", "Bip01 Neck", "Bip01 Head", "Bip01 HeadNub"):
            x, y, z = 0.0, 0.0, y  # the spine and head forward, level
        if "Clavicle" in p.name:
            x, y, z = x, -1.0, 0.0
        if any(k in p.name for k in ("UpperArm", "Forearm", "Hand")) and "Finger" not in p.name:
            x, y, z = 0.0, -abs(x) * 1.3, 0.0  # the front legs hang down
        turned.append(rigs.Part(p.name, p.parent, (x, y, z), p.drive))
    quad = rigs.build_parts(turned, False)
    sk, m = smofinder.read_bvh(_write(tmp_path, "quad.bvh", quad))
    assert sk is not None and len(sk.joints) > 20
    assert sk.mapping is None
    assert "quadruped" in sk.mapping_problem and "\n" not in sk.mapping_problem


def _write(folder, name, text):
    path = folder / name
    path.write_text(text)
    return path


def test_ends_that_name_no_joint_fall_back_to_the_default_rule(tmp_path):
    path = rigs.write("mixamo", tmp_path)
    sk = smofinder.read_bvh(path)[0]
    shipped = mapping.SHIPPED["mixamo"]
    with_ends = mapping.Mapping("mine", shipped.joints, {"head": ("NoSuchJoint", "NorThis")})
    assert mapping.resolve(sk, with_ends).end == mapping.resolve(sk, shipped).end


def test_cli_mapping_prints_toml_that_reads_back(tmp_path):
    path = rigs.write("unreal", tmp_path)
    result = CliRunner().invoke(main, ["mapping", str(path)])
    assert result.exit_code == 0, result.output
    toml = "\n".join(line for line in result.output.splitlines() if not line.startswith("warning: "))
    assert 'lfemur = "thigh_l"' in toml
    (tmp_path / "mine.toml").write_text(toml.replace('lowerback = "spine_01"', 'lowerback = "spine_02"'))
    sk = smofinder.read_bvh(path, mapping_file=tmp_path / "mine.toml")[0]
    assert sk.mapping.name.endswith("mine.toml")
    assert sk.joints[sk.mapping.start[mapping.BONES.index("lowerback")]].name == "spine_02"
    assert sk.joints[sk.mapping.start[mapping.BONES.index("rfemur")]].name == "thigh_r"


def test_cli_warnings_are_one_plain_line(tmp_path):
    path = rigs.write("unreal", tmp_path, name="warned")
    mapping._said.clear()
    with warnings.catch_warnings():
        warnings.simplefilter("always")
        result = CliRunner().invoke(main, ["mapping", str(path)])
    lines = [line for line in result.output.splitlines() if not line.startswith(("#", "root", *mapping.BONES))]
    assert lines and all(line.startswith(f"warning: {path} ") for line in lines), result.output
    assert "UserWarning" not in result.output and "warnings.warn" not in result.output


def test_cli_mapping_refuses_in_one_line(tmp_path):
    path = _write(tmp_path, "chain.bvh", rigs.chain())
    result = CliRunner().invoke(main, ["mapping", str(path)])
    assert result.exit_code == 1 and "Traceback" not in result.output
    assert len(result.output.strip().splitlines()) == 1 and "not a humanoid" in result.output


def test_a_glb_that_is_not_one_is_a_format_error(tmp_path):
    path = _write(tmp_path, "x.glb", "not a glb")
    with pytest.raises(FormatError, match="x.glb"):
        smofinder.read_bvh(path)


@pytest.mark.parametrize("interpolation", ["LINEAR", "STEP"])
@pytest.mark.parametrize("rig", ["mixamo", "unreal"])
def test_gltf_round_trip_of_a_built_rig(rig, interpolation, tmp_path):
    """A built rig in a moving pose (every joint turning, the root walking 3 m) written to GLB and
    read back: the same features to 1e-6 (the keyframes' times have no float32 form: the
    reader samples the keyframes themselves, not a blend of 1e-5 of the next one)."""
    from smofinder.formats.bvh import bvh_bytes
    from tests.oracles.gltf_writer import write_gltf

    sk, m = smofinder.read_bvh(rigs.write(rig, tmp_path, frames=240))
    t = np.arange(m.n_frames)[:, None] / 120.0
    rng = np.random.default_rng(7)
    phase, speed = rng.uniform(0, 2 * np.pi, m.values.shape[1]), rng.uniform(0.5, 3.0, m.values.shape[1])
    values = m.values + 40.0 * np.sin(speed * 2 * np.pi * t + phase)
    root = sk.joints[0]
    values[:, root.column:root.column + 3] = m.values[:, root.column:root.column + 3] + [120.0, 0.0, 300.0] * t
    path = tmp_path / "moving.bvh"
    path.write_bytes(bvh_bytes(sk, type(m)(m.path, values, m.fps, m.frame_time)))
    a = smofinder.read_bvh(path)
    b = smofinder.read_bvh(write_gltf(*read_bvh_file(path), tmp_path / "moving.glb", interpolation))
    assert b[0].mapping.name == a[0].mapping.name == rig and b[1].n_frames == a[1].n_frames
    for kind in ("posH93", "angles28"):
        np.testing.assert_allclose(features(*b, kind), features(*a, kind), rtol=0, atol=1e-6, err_msg=kind)


BVHIO = Path(__file__).resolve().parents[1] / "data" / "bvhio_example.bvh"  # MIT: docs/rigs.md, "Test files"


def test_hips_level_with_the_root_take_the_plane_through_cmus_hip_points(tmp_path):
    """bvhio's example (Wasserwecken/bvhio, MIT): LeftUpLeg at (3.91, 0, 0) from Hips, so root
    and hips are in one line.  The plane goes through CMU's hip points placed on the figure
    (docs/rigs.md, 'The body plane across rigs'); lowering the hips by a unit moves CMU's
    root and hips with them and gives the same angles."""
    sk, m = smofinder.read_bvh(BVHIO)
    assert sk.mapping.name == mapping.AUTO and sk.mapping.spine == -1 and sk.mapping.hips is not None
    level = features(sk, m, "angles28")
    assert np.isfinite(level).all() and np.isfinite(features(sk, m, "angles28vel")).all()
    np.testing.assert_array_equal(checked_features(sk, m, "angles28"), level)  # what indexing computes
    said = CliRunner().invoke(main, ["mapping", str(BVHIO)]).output
    assert "# the body plane is taken through CMU's hip points" in said
    lowered = tmp_path / "lowered.bvh"
    lowered.write_text(BVHIO.read_text().replace("OFFSET\t 3.91\t 0.00\t 0.00", "OFFSET\t 3.91\t -1.00\t 0.00")
                       .replace("OFFSET\t-3.91\t 0.00\t 0.00", "OFFSET\t-3.91\t -1.00\t 0.00"))
    sk2, m2 = smofinder.read_bvh(lowered)
    assert sk2.mapping.hips is not None and sk2.mapping.normal_sign == sk.mapping.normal_sign
    np.testing.assert_allclose(level, features(sk2, m2, "angles28"), rtol=0, atol=1e-9)


def test_hips_level_with_a_shipped_rig_point_backward(tmp_path):
    """A Mixamo rig whose thighs sit level with Hips: the plane through CMU's hip points, and the
    normal points backward (against the feet) as CMU's does."""
    parts = [rigs.Part(p.name, p.parent, (p.offset[0], 0.0, p.offset[2]) if p.name.endswith("UpLeg") else p.offset,
                       p.drive) for p in rigs.rig_parts("mixamo")[0]]
    path = _write(tmp_path, "level.bvh", rigs.build_parts(parts, False))
    sk, m = smofinder.read_bvh(path)
    assert sk.mapping.name == "mixamo" and sk.mapping.hips is not None
    _, u, p, sign = pose.canonical_pose(sk, m)
    col = {b: 1 + mapping.BONES.index(b) for b in ("lhipjoint", "rhipjoint")}
    r = sign * bodycheck.body_normal(p[:, 0], p[:, col["lhipjoint"]], p[:, col["rhipjoint"]])
    assert (r[:, 2] < 0).all()  # the built rigs face +z
    assert np.isfinite(features(sk, m, "angles28")).all()


def test_a_rig_reads_as_cmu_does_whatever_its_hip_joints(tmp_path):
    """The same moving pose on the Mixamo rig with its thighs level with Hips, 2 units below it
    and 2 above: angles28 within 1e-9 (the plane is CMU's, whatever the rig's hip joints)."""
    out = []
    for drop in (0.0, -2.0, 2.0):
        parts = [rigs.Part(p.name, p.parent, (p.offset[0], drop, p.offset[2])
                           if p.name.endswith("UpLeg") else p.offset, p.drive)
                 for p in rigs.rig_parts("mixamo")[0]]
        sk, m = smofinder.read_bvh(_write(tmp_path, f"rig{drop}.bvh", rigs.build_parts(parts, False)))
        assert sk.mapping.hips is not None, drop
        out.append(features(sk, m, "angles28"))
    for f in out[1:]:
        np.testing.assert_allclose(f, out[0], rtol=0, atol=1e-9)


def test_hips_level_with_the_root_and_no_spine_is_refused_in_one_line():
    sk, _ = smofinder.read_bvh(BVHIO)
    table = {b: (sk.joints[s].name,) for b, s in zip(mapping.BONES, sk.mapping.start) if s >= 0} | {"root": ("Hips",)}
    for b in ("lowerback", "upperback", "thorax", "lowerneck", "upperneck"):
        table[b] = ("Hips",)
    with pytest.raises(MappingError) as info:
        mapping.resolve(sk, mapping.Mapping("flat", table, {}))
    assert "\n" not in str(info.value) and "level with the root" in str(info.value)


def test_cli_mapping_prints_the_ends_too(tmp_path):
    """cc-base ends its toes at the middle toe: the TOML says so, and reads back to the same bones."""
    path = rigs.write("cc-base", tmp_path)
    result = CliRunner().invoke(main, ["mapping", str(path)])
    assert result.exit_code == 0, result.output
    toml = "\n".join(line for line in result.output.splitlines() if not line.startswith("warning: "))
    assert '[ends]' in toml and 'ltoes = "CC_Base_L_MidToe1"' in toml
    (tmp_path / "mine.toml").write_text(toml)
    shipped = smofinder.read_bvh(path)[0].mapping
    mine = smofinder.read_bvh(path, mapping_file=tmp_path / "mine.toml")[0].mapping
    assert mine.name.endswith("mine.toml") and (mine.start, mine.end) == (shipped.start, shipped.end)


@pytest.mark.parametrize("swing", [60.0, -60.0])
def test_a_thigh_swung_out_of_the_vertical_still_starts_at_the_hip(tmp_path, swing):
    """The automatic mapping read in a pose where one thigh is far from vertical (a
    stride, a kick: the frame a rig with no upright rest pose is read in): both legs'
    thighs start at their hips.  Read alone, the swung leg's thigh started at its knee
    (a Bandai-Namco take and the FBX twin of rigs/' front kick mapped so)."""
    from smofinder.kinematics import automap
    from smofinder.kinematics.bvh import rest_pose
    from tests.unit import synth

    path = tmp_path / "rig.bvh"
    path.write_text(synth.bvh_text("walk", 3, 0, tpose=True))
    sk, _ = read_bvh_file(path)
    p = rest_pose(sk)
    below = _below(sk, "LeftUpLeg")
    hip = p[below[0]]
    p[below] = (p[below] - hip) @ naive.rot("X", np.radians(swing)).T + hip  # about the hips' line
    joints, _ = automap.auto_joints(sk, [p])
    assert [joints[b] for b in ("lfemur", "ltibia", "lfoot", "rfemur", "rtibia", "rfoot")] == \
        ["LeftUpLeg", "LeftLeg", "LeftFoot", "RightUpLeg", "RightLeg", "RightFoot"]


def _below(sk, name: str) -> list[int]:
    """The joint ``name`` and every joint below it in the hierarchy, ``name`` first."""
    top = [j.name for j in sk.joints].index(name)
    return [k for k in range(len(sk.joints)) if mapping._descendant(sk, k, top)]


def test_the_arms_take_their_sides_from_the_hips_not_the_facing_of_one_frame(tmp_path):
    """A frame whose feet point sideways (the facing they give is a quarter turn off) and
    whose shoulders turn against the pelvis, as in a sprint: the arms' sides follow the hips'
    line, so the left arm is on the left leg's side.  By the frame's facing, the arms came out
    mirrored against the legs (a Bandai-Namco sprint's arms were mapped so)."""
    from smofinder.kinematics import automap
    from smofinder.kinematics.bvh import rest_pose
    from tests.unit import synth

    path = tmp_path / "rig.bvh"
    path.write_text(synth.bvh_text("walk", 3, 0, tpose=True))
    sk, _ = read_bvh_file(path)
    names = [j.name for j in sk.joints]
    p = rest_pose(sk)

    def turn(points, centre, degrees):  # about the vertical
        return (points - centre) @ naive.rot("Y", np.radians(degrees)).T + centre

    p = turn(p, p[0], 20.0)  # the pelvis turned one way …
    upper = _below(sk, "Spine")
    p[upper] = turn(p[upper], p[names.index("Spine")], -40.0)  # … the shoulders the other
    for side in ("Left", "Right"):  # the feet turned to point along +x
        ankle = p[names.index(f"{side}Foot")]
        toes = _below(sk, f"{side}Foot")[1:]
        ahead = p[toes] - ankle
        length = np.linalg.norm(ahead, axis=1, keepdims=True)
        p[toes] = ankle + length * np.array([1.0, -0.2, 0.0]) / np.linalg.norm([1.0, -0.2, 0.0])
    joints, _ = automap.auto_joints(sk, [p])
    legs = joints["lfemur"].startswith("Left")
    assert joints["lhumerus"].startswith("Left") == legs, joints
