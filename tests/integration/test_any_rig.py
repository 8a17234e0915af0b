"""Every rig of the shared multi-rig set (../shared/data/rigs): FBX read as ufbx
reads it, every take a motion, every humanoid mapped without a mapping file,
no mapping mirrored (docs/rigs.md)."""
from __future__ import annotations

import csv
import json
import re
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

import smofinder
from bench.blender_twins import twin_fit
from smofinder.core.errors import MappingError
from smofinder.formats.bvh import read_bvh_file
from smofinder.formats.fbx import read_fbx_file
from smofinder.formats.library import take_path
from smofinder.kinematics import mapping
from smofinder.motions.load import takes
from tests import rigs

EVERY_KEY_FBX = Path(__file__).parents[1] / "data" / "blender_frontkick001_400_every_key.fbx"

#: The files of rigs/ that are no humanoid: refused, in one short line.
NOT_HUMANOID = {"pan_Dog_example.bvh": "dog mocap with biped joint names", "quat_Dog.fbx": "quadruped",
                "assimp_animation_with_skeleton.fbx": "two chains of 8 bones (a rope)"}


@pytest.fixture(autouse=True)
def _quiet():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


def _oracles(rig_dir):
    return sorted((rig_dir / "fbx_oracle").glob("*.fbx.json"))


def test_fbx_positions_equal_the_ufbx_oracle(rig_dir):
    """Every FBX of rigs/, every stack: the forward kinematics of what the reader gives equals
    ufbx's own world positions to 1e-5 of the figure's height (read at the file's frame rate,
    so that frames fall on the oracle's times)."""
    checked = 0
    for path in _oracles(rig_dir):
        ref = json.loads(path.read_text())
        fbx = rig_dir / "files" / ref["file"]
        stacks = ref.get("all_stacks") or [{"name": ref["stack_used"], "times": ref["times"],
                                             "positions": ref["positions"]}]
        begin = {s["name"]: s["time_begin"] for s in ref["anim_stacks"]}
        for stack in stacks:
            sk, m = read_fbx_file(fbx, fps=ref["frames_per_second"], take=stack["name"])
            p = smofinder.positions(sk, m)
            cols = [sk.joint_names.index(b) for b in ref["bones"]]
            want = np.array(stack["positions"])
            height = np.ptp(want[0], axis=0).max()
            for t, expected in zip(stack["times"], want):
                row = min(int(round((t - begin[stack["name"]]) * m.fps)), m.n_frames - 1)
                assert np.abs(p[row, cols] - expected).max() <= 1e-5 * height, (ref["file"], stack["name"], t)
            checked += 1
    assert checked >= 40  # 18 files, 45 stacks


def _twin_source(rig_dir, twin):
    return rig_dir / "files" / (re.sub(r"_(leafbones|zup)$", "", twin.stem[3:]) + ".bvh")


def _twin_error(source, twin, suffix, frames=None):
    """The largest distance of a joint of ``twin`` from the same joint of the BVH ``source``
    over every frame (of the first ``frames`` of the source, if given), relative to the
    figure's height, after the first frame's best similarity (whose scale must be the BVH's
    units x 100 for FBX, x 1 for GLB): :func:`bench.blender_twins.twin_fit`."""
    fit = twin_fit(source, twin, frames)
    assert abs(fit.frames - fit.twin_frames) <= 1, twin.name
    assert fit.scale == pytest.approx(100.0 if suffix == ".fbx" else 1.0, rel=1e-4), twin.name
    return fit.error


@pytest.mark.parametrize("suffix, bound", [(".glb", 3e-5), (".fbx", 2e-2)])
def test_blender_twins_follow_their_bvh_source(rig_dir, suffix, bound):
    """The bl_* conversions: their joints are the BVH's in the same frames, the BVH's units x 100
    (FBX) or x 1 (GLB) and turned by a rotation only.  The GLBs to 2.6e-5 of the height: what
    Blender's own pose of the imported BVH is off (a finger of the Mixamo jump; the others
    within 7e-6, bench/blender_twins.py).  The FBX files not to rounding: Blender's exporter
    thinned out their baked keys (its default simplification), so the bound is the files' own
    difference (docs/rigs.md)."""
    twins = sorted((rig_dir / "files").glob(f"bl_*{suffix}"))
    assert twins
    for twin in twins:
        assert _twin_error(_twin_source(rig_dir, twin), twin, suffix) <= bound, twin.name


def test_an_fbx_with_every_key_follows_its_bvh_source_to_rounding(rig_dir):
    """Blender's FBX of 400 frames of a 120 Hz BVH take with every baked key kept
    (``bake_anim_simplify_factor=0``; ``tests/data``, made with bench/blender_twins.py's
    FBX options, the scene cut to its first 400 frames and ``bake_anim_use_all_actions=False``): the file's rate is 120.0048 Hz, and its frames are read at that rate, not
    the rounded 120 Hz the motion reports (which fell 0.013 of a frame off the keys by the
    last frame: 2.7e-4 of the height), so its joints are the BVH's to 1e-5 of the height."""
    twin = EVERY_KEY_FBX
    sk, m = smofinder.read_bvh(twin)
    assert m.fps == 120.0 and m.n_frames == 400
    assert _twin_error(rig_dir / "files" / "ad_asf_frontkick001.bvh", twin, ".fbx", frames=400) <= 1e-5


def _labels(rig_dir):
    with open(rig_dir / "labels.tsv", newline="") as f:
        return {row["file"].removeprefix("files/"): row for row in csv.DictReader(f, delimiter="\t")}


def test_every_humanoid_take_is_indexed_without_a_mapping_file(rig_dir, tmp_path):
    report = smofinder.build_index(rig_dir / "files", tmp_path / "idx", jobs=1)
    failed = {re.match(r"(.*?\.(?:bvh|fbx|glb|gltf))", f.split("/")[-1]).group(1): f for f in report.failures}
    assert set(failed) == set(NOT_HUMANOID), failed
    for name in NOT_HUMANOID:
        message = failed[name]
        assert "not a humanoid" in message and "\n" not in message
        assert len(message.split(": ", 1)[1]) < 200 or len(message) - message.find(name) < 260, message
    index = smofinder.open_index(tmp_path / "idx")
    names = {m["name"] for m in index.motions()}
    for file, row in _labels(rig_dir).items():
        if file in NOT_HUMANOID:
            continue
        stem = file if file.endswith((".fbx", ".glb", ".gltf")) else file.rsplit(".", 1)[0]
        moving = takes(rig_dir / "files" / file)
        if len(moving) > 1:  # every take that moves, named FILE:TAKE
            assert {f"{stem}:{t}" for t in moving} <= names, file
        else:
            assert stem in names, file
    assert "quat_Robot.fbx:RobotArmature|Robot_Walking" in names and "quat_Male_Casual.fbx:HumanArmature|Man_Run" in names


def test_a_take_is_queried_and_read_by_its_path(rig_dir, tmp_path):
    robot = rig_dir / "files" / "quat_Robot.fbx"
    walk = take_path(robot, "RobotArmature|Robot_Walking")
    smofinder.build_index(robot, tmp_path / "idx", jobs=1)
    index = smofinder.open_index(tmp_path / "idx")
    sk, m = smofinder.read_bvh(walk)
    assert m.n_frames == 24 and sk.mapping is not None
    matches = index.query(walk, 1, m.n_frames, k=3)
    assert matches[0].motion == "quat_Robot.fbx:RobotArmature|Robot_Walking" and matches[0].distance < 1e-3


def _swap_sides(text: str) -> str:
    """Every left/right word of a BVH hierarchy swapped (``Left``/``Right``, ``_l``/``_r``, ``.L``/``.R``, ``L ``…)."""
    pairs = [("Left", "Right"), ("left", "right"), ("LEFT", "RIGHT")]
    out = text
    for a, b in pairs:
        out = out.replace(a, "\0").replace(b, a).replace("\0", b)
    out = re.sub(r"(?<=[_ .:])([LRlr])(?=[_ .\s]|$)", lambda m: {"L": "R", "R": "L", "l": "r", "r": "l"}[m.group(1)],
                 out, flags=re.M)
    out = re.sub(r"(?<![A-Za-z])([LR])(?=[A-Z][a-z])", lambda m: {"L": "R", "R": "L"}[m.group(1)], out)
    return out


@pytest.mark.parametrize("rig", rigs.RIGS)
def test_a_mirrored_rig_is_mapped_by_its_body_or_refused(rig, bvh, tmp_path):
    """Each shipped rig, driven by a CMU walk, with every L/R in its names swapped: the left
    leg of the mapping is the body's left leg (the joint now named as the right one), or the
    rig is refused; never the names' left."""
    take = bvh / "cmu" / "02" / "02_01.bvh"
    plain = tmp_path / "plain.bvh"
    plain.write_text(rigs.build(rig, take, frames=60, step=4))
    sk, _ = smofinder.read_bvh(plain)
    assert sk.mapping is not None
    left = {b: sk.joints[sk.mapping.start[mapping.BONES.index(b)]].name for b in ("lfemur", "lhumerus")}
    mirrored = tmp_path / "mirrored.bvh"
    mirrored.write_text(_swap_sides(plain.read_text()))
    sk2, _ = smofinder.read_bvh(mirrored)
    if sk2.mapping is None:
        assert sk2.mapping_problem
        return
    for bone in ("lfemur", "lhumerus"):
        got = sk2.joints[sk2.mapping.start[mapping.BONES.index(bone)]].name
        assert got == _swap_sides(left[bone]) != left[bone], (rig, bone, got)


def test_the_dog_is_refused_in_one_short_line(rig_dir):
    sk, m = smofinder.read_bvh(rig_dir / "files" / "pan_Dog_example.bvh")
    assert sk.mapping is None
    short = sk.mapping_problem.removeprefix(str(rig_dir / "files" / "pan_Dog_example.bvh"))
    assert "not a humanoid" in short and len(short) < 200 and "\n" not in short
    with pytest.raises(MappingError):
        smofinder.features(sk, m, "angles28")
    assert "no shipped mapping fits" in sk.mapping_detail  # the whole story, for smofinder mapping


def test_world_positions_in_joint_channels_are_replaced_by_offsets(rig_dir):
    """ad_asf_frontkick001.bvh holds world positions in its thorax and head channels: read as
    they are, the head stands over two leg lengths above the pelvis; by default their OFFSETs
    are used (a warning says so) and the head is where a head is."""
    path = rig_dir / "files" / "ad_asf_frontkick001.bvh"
    with pytest.warns(UserWarning, match="thorax .world positions."):
        sk, m = smofinder.read_bvh(path)
    raw_sk, raw = smofinder.read_bvh(path, joint_positions="keep")
    names = sk.joint_names
    for s, mo, far in ((sk, m, False), (raw_sk, raw, True)):
        p = smofinder.positions(s, mo)
        leg = np.linalg.norm(p[0, names.index("lfemur")] - p[0, names.index("lfoot")])
        head = np.linalg.norm(p[:, names.index("head")] - p[:, names.index("pelvis")], axis=1)
        assert (np.median(head) > 2 * leg) == far
    raw_values = read_bvh_file(path)[1].values
    np.testing.assert_array_equal(raw.values, raw_values)


def _with_takes(src, out, names):
    """``src`` (a GLB of one animation) written to ``out`` with the animations ``names``: ``"still:NAME"``
    holds every channel at its first keyframe (one keyframe each), ``"NAME"`` is the animation as it is."""
    import copy

    import pygltflib

    gltf = pygltflib.GLTF2().load(str(src))
    anim = gltf.animations[0]
    made = []
    for name in names:
        a = copy.deepcopy(anim)
        a.name = name.removeprefix("still:")
        if name.startswith("still:"):
            for sampler in a.samplers:
                for what in ("input", "output"):
                    acc = copy.deepcopy(gltf.accessors[getattr(sampler, what)])
                    acc.count, acc.min, acc.max = 1, None, None
                    gltf.accessors.append(acc)
                    setattr(sampler, what, len(gltf.accessors) - 1)
        made.append(a)
    gltf.animations = made
    gltf.save(str(out))


def test_a_take_that_does_not_move_is_noted_not_indexed(bvh, tmp_path):
    from tests.oracles.gltf_writer import write_gltf

    sk, m = read_bvh_file(bvh / "cmu" / "05" / "05_01.bvh")
    write_gltf(sk, m, tmp_path / "one.glb")
    lib = tmp_path / "lib"
    lib.mkdir()
    _with_takes(tmp_path / "one.glb", lib / "still_first.glb", ["still:Take 001", "Walk"])
    _with_takes(tmp_path / "one.glb", lib / "two.glb", ["Walk", "still:Pose", "Again"])
    _with_takes(tmp_path / "one.glb", lib / "none.glb", ["still:Pose"])
    assert takes(lib / "two.glb") == ["Walk", "Again"] and takes(lib / "two.glb", moving=False) == ["Walk", "Pose", "Again"]
    report = smofinder.build_index(lib, tmp_path / "idx", jobs=1)
    assert any("still_first.glb: take 'Take 001' does not move" in n for n in report.notes), report.notes
    assert any("two.glb: take 'Pose' does not move" in n for n in report.notes), report.notes
    assert [f for f in report.failures if "none.glb" in f and "no take of the file moves" in f], report.failures
    names = sorted(x["name"] for x in smofinder.open_index(tmp_path / "idx").motions())
    assert names == ["still_first.glb", "two.glb:Again", "two.glb:Walk"]


def test_gltf_1_is_refused_saying_so(tmp_path):
    from smofinder.core.errors import FormatError

    (tmp_path / "old.gltf").write_text(json.dumps({"asset": {"version": "1.0"}, "nodes": {"a": {}}, "animations": {}}))
    (tmp_path / "old.glb").write_bytes(b"glTF" + (1).to_bytes(4, "little") + (20).to_bytes(4, "little") + bytes(8))
    for name in ("old.gltf", "old.glb"):
        with pytest.raises(FormatError, match=r"glTF 1\.0.* is not read \(glTF 2\.0 only"):
            smofinder.read_bvh(tmp_path / name)


def test_a_take_exports_to_bvh_with_the_same_joints_and_features(rig_dir, tmp_path):
    """An FBX take exported to BVH: the joints in the same places in every frame, the rig mapped
    the same way (its joints' frames are the world's at rest, as a BVH file's), the same features."""
    take = take_path(rig_dir / "files" / "quat_Robot.fbx", "RobotArmature|Robot_Walking")
    done = smofinder.export_passage(take, 1, 24, tmp_path / "walk.bvh")
    assert done.converted and done.format == "bvh"
    a, b = smofinder.read_bvh(take), smofinder.read_bvh(tmp_path / "walk.bvh", tpose="keep")
    pa, pb = smofinder.positions(*a), smofinder.positions(*b)
    assert np.abs(pa - pb).max() <= 1e-9 * np.ptp(pa[0], axis=0).max()
    assert b[0].mapping is not None and b[0].mapping.name == a[0].mapping.name == mapping.AUTO
    np.testing.assert_allclose(smofinder.features(*a, "angles28up"), smofinder.features(*b, "angles28up"), atol=1e-6)


def test_fbx_files_are_read_one_after_another_in_one_process(rig_dir):
    """The ufbx bindings crash when a scene is loaded after another was freed; each file is read in a
    process of its own (fbx._isolated), so a whole folder of FBX files reads, twice over, in this one."""
    files = sorted((rig_dir / "files").glob("*.fbx"))
    for _ in range(2):
        for f in files:
            for take in takes(f, moving=False):
                sk, m = read_fbx_file(f, take=take)
                assert m.n_frames >= 1 and len(sk.joints) >= 2


def test_a_loader_that_dies_is_the_files_error(rig_dir):
    import os
    import signal

    from smofinder.core.errors import FormatError
    from smofinder.formats import fbx

    def crash(path):
        import faulthandler

        faulthandler.disable()  # the child's crash is the point: no trace of it in the test's output
        os.kill(os.getpid(), signal.SIGSEGV)

    with pytest.raises(FormatError, match=r"quat_Robot\.fbx: the FBX loader \(ufbx\) failed on this file \(signal SIGSEGV\)"):
        fbx._isolated(crash, str(rig_dir / "files" / "quat_Robot.fbx"))
    with pytest.raises(FormatError, match="not a readable FBX file"):
        read_fbx_file(rig_dir / "labels.tsv")


def test_an_fbx_upload_is_read_and_queried(rig_dir, tmp_path):
    """The web app takes an FBX file as it takes a GLB: its first take that moves, queried against the index."""
    import base64
    import shutil

    from smofinder.web import App
    from tests.web_helpers import call, running

    lib = tmp_path / "lib"
    lib.mkdir()
    shutil.copy(rig_dir / "files" / "ad_mixamo_Standard_Walk.bvh", lib)
    smofinder.build_index(lib, tmp_path / "idx", jobs=1)
    app = App(tmp_path / "idx", lib)
    fbx = rig_dir / "files" / "bl_ad_mixamo_Standard_Walk.fbx"
    with running(app) as server:
        status, _, up = call(server, "POST", "/api/uploads",
                             {"name": fbx.name, "fbx": base64.b64encode(fbx.read_bytes()).decode()})
        assert status == 201 and up["format"] == "fbx" and up["n_frames"] == 36, up
        status, _, res = call(server, "POST", "/api/query", {"upload_id": up["id"], "start": 1, "end": 36, "k": 3})
        assert status == 200 and res["results"][0]["motion"] == "ad_mixamo_Standard_Walk", res
        status, _, res = call(server, "POST", "/api/uploads",
                              {"name": "x.fbx", "fbx": base64.b64encode(b"no FBX at all").decode()})
        assert status == 400 and "not a readable FBX file" in res["error"] and str(tmp_path) not in res["error"]
    app.close()


@pytest.mark.parametrize("where", ["rest", "frames"])
def test_non_finite_transforms_are_the_files_error(tmp_path, where):
    """A NaN in a node's rest rotation, or in one key of its animation (found by bench/fuzz.py:
    before, numpy's SVD failed on the matrices with no file named)."""
    from smofinder.core.errors import FormatError
    from tests.oracles import fbx_tree

    tree = fbx_tree.read(EVERY_KEY_FBX.read_bytes())
    if where == "rest":
        model = next(n for n in tree.walk() if n.name == b"Model" and n.props[1][1].startswith(b"lfemur\0"))
        properties = next(c for c in model.children if c.name == b"Properties70")
        rotation = next(p for p in properties.children if p.props[0][1] == b"Lcl Rotation")
        rotation.props[4] = (b"D", float("nan"))
    else:
        curve = next(n for n in tree.walk() if n.name == b"KeyValueFloat")
        curve.props[0][1][7] = np.nan
    path = tmp_path / "nan.fbx"
    path.write_bytes(fbx_tree.write(tree))
    with pytest.raises(FormatError, match=r"nan\.fbx: non-finite transforms in (the rest pose|stack) .*\(node '\w+' first\)"):
        read_fbx_file(path)


def test_a_blender_twin_is_mapped_as_its_bvh_source(rig_dir):
    """Each `bl_*` FBX and GLB conversion of rigs/ and the BVH it came from: the same joints
    carry the body's bones (the hands' and fingers' aside: without leaf bones an FBX has no
    End Sites, and the longest finger chain can be another).  The front kick's FBX, read in a
    frame with its left thigh swung forward, once mapped its left thigh to the shin."""
    body = _body(mapping.BONES)
    twins = sorted((rig_dir / "files").glob("bl_*"))
    assert len(twins) >= 16
    for twin in twins:
        source = re.sub(r"^bl_(.*?)(_leafbones|_zup)?\.(fbx|glb)$", r"\1.bvh", twin.name)
        assert _starts(smofinder.read_bvh(twin)[0], body) == \
            _starts(smofinder.read_bvh(rig_dir / "files" / source)[0], body), twin.name


def _nameless(rig: str, take: Path, folder: Path):
    """``rig`` driven by ``take`` with every joint renamed ``joint<k>`` (no shipped mapping,
    no L/R in a name: the body alone decides): its skeleton, motion and upright reading."""
    from smofinder.kinematics import automap
    from smofinder.kinematics.bodycheck import poses

    text = rigs.build(rig, take, frames=400, step=3)
    names = re.findall(r"(?m)^\s*(?:ROOT|JOINT)\s+(.+?)\s*$", text)
    for k, name in sorted(enumerate(names), key=lambda kn: -len(kn[1])):
        text = re.sub(rf"(?m)^(\s*(?:ROOT|JOINT)\s+){re.escape(name)}\s*$", rf"\g<1>joint{k}", text)
    (folder / "take.bvh").write_text(text)
    sk, m = read_bvh_file(folder / "take.bvh")
    return sk, m, automap.auto_joints(sk, poses(sk)[:1])[0]


def _without_rest(sk, take, upright: dict, path: Path) -> Path:
    """``take`` as a glTF file whose rest pose is no figure: its thighs at rest turned half a
    turn about x, to point up (the animation turns every joint, so the take is the same)."""
    import json

    from tests.oracles.gltf_writer import write_gltf

    doc = json.loads(write_gltf(sk, take, path).read_text())
    for node in doc["nodes"]:
        if node["name"] in (upright["lfemur"], upright["rfemur"]):
            node["rotation"] = [1.0, 0.0, 0.0, 0.0]
    path.write_text(json.dumps(doc))
    return path


def _body(bones) -> list[str]:
    """The canonical bones of ``bones`` compared: all but the hands' (a glTF file, or an FBX file
    without leaf bones, has no End Sites, and its longest finger chain can be another)."""
    return [b for b in bones if b in mapping.BONES and not b.endswith(("hand", "fingers", "thumb"))]


def _starts(sk, bones: list[str]) -> dict:
    assert sk.mapping is not None, sk.mapping_problem
    return {b: sk.joints[sk.mapping.start[mapping.BONES.index(b)]].name for b in bones}


@pytest.mark.parametrize("rig", ["mixamo", "biped", "rokoko"])
def test_a_rig_with_no_upright_rest_pose_is_read_in_the_frames_that_agree(rig, bvh, tmp_path):
    """A rig with no upright rest pose is mapped in its frames: the reading most of them give,
    as its upright rest pose gives it, though the first frame looked at misleads alone (both
    feet off the ground in a run: the ankles read at the toes)."""
    from smofinder.formats.gltf import read_gltf_file
    from smofinder.kinematics import automap
    from smofinder.kinematics.bodycheck import poses
    from smofinder.kinematics.bvh import rest_pose

    sk, m, upright = _nameless(rig, bvh / "cmu" / "09" / "09_01.bvh", tmp_path)
    sk2, m2 = read_gltf_file(_without_rest(sk, m, upright, tmp_path / "whole.gltf"))
    rest = rest_pose(sk2)
    with pytest.raises(automap.NotHumanoid):
        automap.auto_joints(sk2, [rest])
    body = _body(upright)
    readings = [_reading(automap, sk2, [rest, p]) for p in poses(sk2, m2, frames=m2.n_frames)[1:]]
    misleading = [k for k, r in enumerate(readings) if r is not None and any(r[b] != upright[b] for b in body)]
    assert misleading, "no frame of the run misleads alone: the test tests nothing"
    sk3, _ = smofinder.read_bvh(_without_rest(sk, m.slice(misleading[0], m.n_frames), upright, tmp_path / "run.gltf"))
    assert _starts(sk3, body) == {b: upright[b] for b in body}


@pytest.mark.slow  # make test (not test-fast): 16 takes
@pytest.mark.parametrize("rig", [r for r in rigs.RIGS if r != "makehuman"])  # makehuman: no L/R without its names
@pytest.mark.parametrize("take", ["09/09_06", "05/05_10"])
def test_every_rig_without_names_or_rest_pose_is_mapped_as_its_upright_rest_pose_maps_it(rig, take, bvh, tmp_path):
    """Each shipped rig, its names stripped and its rest pose made no figure, driven by a run
    and by a dance: mapped in its frames exactly as its upright rest pose maps it (a mapping
    from frames could start a thigh at the knee, read the ankles at the toes, or mirror the arms)."""
    sk, m, upright = _nameless(rig, bvh / "cmu" / f"{take}.bvh", tmp_path)
    sk2, _ = smofinder.read_bvh(_without_rest(sk, m, upright, tmp_path / "take.gltf"))
    assert _starts(sk2, _body(upright)) == {b: upright[b] for b in _body(upright)}


def _reading(automap, sk, pose_list):
    """The automatic mapping's joints in ``pose_list``, ``None`` where it reads no humanoid."""
    try:
        return automap.auto_joints(sk, pose_list)[0]
    except automap.NotHumanoid:
        return None


def test_a_blender_fbx_lists_its_first_frame_as_its_nodes(rig_dir):
    """docs/rigs.md, *Reading real takes*: Blender writes its scene's current pose as an FBX
    file's nodes, and with no bind pose that is all the file keeps of a rest pose; its FBX of
    a BVH take lists the take's first frame (its BVH's rest pose is another), and what is judged
    in the rest pose is judged there."""
    from smofinder.kinematics.bvh import forward, rest_pose

    for name in ("bl_mh_walk1.fbx", "bl_ad_fair1006_running.fbx"):
        sk, m = read_fbx_file(rig_dir / "files" / name)
        first = forward(sk, m.slice(0, 1))[1][0]
        height = float(np.ptp(first, axis=0).max())
        assert np.abs(rest_pose(sk) - first).max() < 1e-6 * height, name
    sk, m = read_bvh_file(rig_dir / "files" / "mh_walk1.bvh")
    first = forward(sk, m.slice(0, 1))[1][0]
    assert np.abs(rest_pose(sk) - first).max() > 0.01 * float(np.ptp(first, axis=0).max())
    # so the MakeHuman walk keeps its own hip points in BVH and takes CMU's in FBX (a known difference)
    bvh_hips = smofinder.read_bvh(rig_dir / "files" / "mh_walk1.bvh")[0].mapping.hips
    fbx_hips = smofinder.read_bvh(rig_dir / "files" / "bl_mh_walk1.fbx")[0].mapping.hips
    assert bvh_hips is None and fbx_hips is not None


def test_a_gltf_keyed_twice_a_second_is_read_at_30_hz_and_an_index_keeps_its_rate(rig_dir, tmp_path):
    """docs/rigs.md, *glTF 2.0 and GLB*: the VRM test's animation keys its pose twice a second;
    it is read at 30 Hz, each key a frame as it is, while a motion indexed at another rate (an
    index made before, at the keys' 2 Hz) is read back at the rate its index holds."""
    from smofinder.motions.load import read_indexed

    path = rig_dir / "files" / "gl_test_vrma.glb"
    m = smofinder.read_bvh(path)[1]
    keyed = smofinder.read_bvh(path, fps=2.0)[1]
    assert (m.fps, keyed.fps, keyed.n_frames) == (30.0, 2.0, 7) and m.n_frames == 15 * (keyed.n_frames - 1) + 1
    assert np.array_equal(m.values[::15], keyed.values)
    (tmp_path / "lib").mkdir()
    shutil.copy(path, tmp_path / "lib" / path.name)
    index = smofinder.Index.build(tmp_path / "lib", tmp_path / "idx", bvh=smofinder.BVHOptions(fps=2.0))
    row, = index.motions()
    assert (row["fps"], row["n_frames"]) == (2.0, 7)
    assert np.array_equal(read_indexed(row)[1].values, keyed.values)
