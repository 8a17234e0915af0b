"""Forward kinematics, features, weights and segmentation against the SPEC,
by hand on a tiny skeleton and against the per-frame loops of tests/naive.py."""
from __future__ import annotations

import math

import numpy as np
import pytest

import smofinder
from smofinder.feature.positions import UP_VELOCITY_BONES, VELOCITY_BONES, VELOCITY_KNEE, velocity_lag
from tests.oracles import naive

TINY_ASF = """# a tiny skeleton with hand-checkable poses
:units
  mass 1.0
  length 1.0
  angle deg
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 90
:bonedata
  begin
     id 1
     name lhipjoint
     direction 0.7071067811865476 -0.7071067811865476 0
     length 1
     axis 0 0 0 XYZ
  end
  begin
     id 2
     name rhipjoint
     direction -0.7071067811865476 -0.7071067811865476 0
     length 1
     axis 0 0 0 XYZ
  end
  begin
     id 3
     name lfemur
     direction 0 -1 0
     length 2
     axis 0 0 0 XYZ
     dof rx ry rz
  end
  begin
     id 4
     name ltibia
     direction 0 0 -1
     length 2
     axis 0 0 90 XYZ
     dof rx
  end
:hierarchy
  begin
    root lhipjoint rhipjoint
    lhipjoint lfemur
    lfemur ltibia
  end
"""


def _tiny(tmp_path, frames: list[dict]):
    (tmp_path / "tiny.asf").write_text(TINY_ASF)
    lines = [":FULLY-SPECIFIED", ":DEGREES"]
    for t, f in enumerate(frames, 1):
        lines += [str(t), "root " + " ".join(str(v) for v in f.get("root", [0] * 6)),
                  "lfemur " + " ".join(str(v) for v in f.get("lfemur", [0, 0, 0])),
                  "ltibia " + str(f.get("ltibia", 0))]
    (tmp_path / "tiny.amc").write_text("\n".join(lines) + "\n")
    sk = smofinder.read_asf(tmp_path / "tiny.asf")
    return sk, smofinder.read_amc(tmp_path / "tiny.amc", sk)


def test_hand_checked_poses(tmp_path):
    sk, m = _tiny(tmp_path, [
        {},                                   # rest pose
        {"lfemur": [90, 0, 0]},               # thigh forward/back: along r
        {"lfemur": [45, 0, 0]},
        {"ltibia": 90},                       # C = Rz(90): rx acts about world y
        {"root": [1, 2, 3, 90, 0, 0]},        # root: C_root = Rz(90), so rx is about y
    ])
    assert sk.feature_bones == ("lfemur", "ltibia")
    p = smofinder.positions(sk, m)
    a = math.sqrt(0.5)
    # rest pose: root at 0, hips at (±a, -a, 0), knee 2 below the left hip, ankle 2 behind (-z)
    np.testing.assert_allclose(p[0], [[0, 0, 0], [a, -a, 0], [-a, -a, 0], [a, -a - 2, 0], [a, -a - 2, -2]], atol=1e-12)
    # r = normalize((lhip - root) x (rhip - root)) = (0, 0, -1)
    theta = smofinder.features(sk, m, "angles28")
    assert theta[0] == pytest.approx([math.pi / 2, 0.0])             # femur ⟂ r, tibia along r
    assert theta[1] == pytest.approx([0.0, math.pi / 2])             # Rx(90)·(0,-1,0) = (0,0,-1) = r
    assert theta[2] == pytest.approx([math.pi / 4, math.pi / 4])
    # ltibia: C·Rx(90)·Cᵀ = Ry(90), so (0,0,-1) -> (-1,0,0): the ankle moves to -x of the knee
    np.testing.assert_allclose(p[3, 4], [a - 2, -a - 2, 0], atol=1e-12)
    assert theta[3] == pytest.approx([math.pi / 2, math.pi / 2])
    # root: G_root = Rz(90)·Rx(90)·Rz(90)ᵀ = Ry(90): (x, y, z) -> (z, y, -x)
    np.testing.assert_allclose(p[4, 0], [1, 2, 3], atol=1e-12)
    np.testing.assert_allclose(p[4, 1], [1 + 0, 2 - a, 3 - a], atol=1e-12)
    assert theta[4] == pytest.approx(theta[0])                       # angles28 ignores the root


def test_tiny_weights_and_chains(tmp_path):
    sk, _ = _tiny(tmp_path, [{}])
    assert sk.chain_sizes == {"lhipjoint": 3, "rhipjoint": 1, "lfemur": 2, "ltibia": 1}
    np.testing.assert_allclose(smofinder.chain_weights(sk), [2 / 3, 1 / 3])


def test_cmu_chain_sizes_and_weights(cmu):
    sk = smofinder.read_asf(cmu / "02" / "02.asf")
    c = sk.chain_sizes
    assert [c[b] for b in ("ltoes", "lfoot", "ltibia", "lfemur")] == [1, 2, 3, 4]
    assert [c[b] for b in ("lfingers", "lthumb", "lhand", "lwrist", "lradius", "lhumerus", "lclavicle")] == [1, 1, 2, 3, 4, 5, 6]
    assert [c[b] for b in ("head", "upperneck", "lowerneck", "thorax", "upperback", "lowerback")] == [1, 2, 3, 7, 8, 9]
    assert sum(c[b] for b in sk.feature_bones) == 94
    w = smofinder.chain_weights(sk)
    assert w.sum() == pytest.approx(1.0)
    np.testing.assert_allclose(w, [naive.chain_size(sk, b) / 94 for b in sk.feature_bones])
    hw = smofinder.feature_weights(sk, "posH93")
    assert hw.shape == (93,) and hw.sum() == pytest.approx(1.0)
    assert hw[0] / hw[3 * (1 + sk.bone_index["ltoes"])] == pytest.approx(10.0)  # root 10, ltoes 1


CASES = [("cmu", "02/02_01", "02/02"), ("cmu", "49/49_06", "49/49"), ("cmu", "135/135_03", "135/135"),
         ("hdm05", "kickLFront1Reps/HDM_bd_kickLFront1Reps_001_120", "asf/HDM_bd")]


@pytest.mark.parametrize("dataset, amc, asf", CASES)
def test_against_per_frame_loops(request, dataset, amc, asf):
    root = request.getfixturevalue(dataset)
    sk = smofinder.read_asf(root / f"{asf}.asf")
    m = smofinder.read_amc(root / f"{amc}.amc", sk).slice(0, 40)
    np.testing.assert_allclose(smofinder.positions(sk, m), naive.positions(sk, m), atol=1e-9)
    np.testing.assert_allclose(smofinder.features(sk, m, "angles28"), naive.angles28(sk, m), atol=1e-9)
    lag = velocity_lag(m.fps)
    vel = smofinder.features(sk, m, "angles28vel")  # the angles, then the velocities
    np.testing.assert_array_equal(vel[:, :28], smofinder.features(sk, m, "angles28"))
    np.testing.assert_allclose(vel[:, 28:], naive.velocities(sk, m, VELOCITY_BONES, lag), atol=1e-9)
    up = smofinder.features(sk, m, "angles28up")  # the angles, other velocities, then the posture
    np.testing.assert_array_equal(up[:, :28], vel[:, :28])
    np.testing.assert_allclose(up[:, 28:46], naive.velocities(sk, m, UP_VELOCITY_BONES, lag, VELOCITY_KNEE),
                               atol=1e-9)
    np.testing.assert_allclose(up[:, 46:], naive.posture(sk, m), atol=1e-9)


def test_features_invariant_to_place_and_heading(cmu):
    """Moving the actor and turning it about the vertical changes no angle, and
    posH93 (which removes only floor position and heading) neither."""
    sk = smofinder.read_asf(cmu / "16" / "16.asf")
    m = smofinder.read_amc(cmu / "16" / "16_15.amc", sk).slice(0, 60)
    moved = m.slice(0, 60)
    moved.values = dict(m.values)
    root = m.values["root"].copy()
    root[:, 0] += 100.0
    root[:, 2] -= 40.0
    moved.values["root"] = root
    for kind in ("angles28", "angles28up", "posH93"):
        np.testing.assert_allclose(smofinder.features(sk, moved, kind), smofinder.features(sk, m, kind), atol=1e-9)
    # root 'ry' is applied last in the order rx ry rz... so rotate the whole pose instead:
    p = smofinder.positions(sk, m)
    turn = naive.rot("Y", 0.7)
    turned = p @ turn.T
    f = smofinder.features(sk, m, "posH93").reshape(len(p), -1, 3)
    # heading-frame coordinates from the turned points, computed by hand
    a = turned[:, 1 + sk.bone_index["lhipjoint"]] - turned[:, 1 + sk.bone_index["rhipjoint"]]
    a[:, 1] = 0
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    side = np.cross(a, [0, 1, 0])
    v = turned - turned[:, :1] * [1, 0, 1]
    L = sk.bone("lfemur").length + sk.bone("ltibia").length
    hand = np.stack([(v * a[:, None]).sum(-1), v[..., 1], (v * side[:, None]).sum(-1)], axis=-1) / L
    np.testing.assert_allclose(hand, f, atol=1e-9)


def test_angles_in_range_and_scale_free(cmu):
    sk = smofinder.read_asf(cmu / "05" / "05.asf")
    m = smofinder.read_amc(cmu / "05" / "05_03.amc", sk)
    f = smofinder.features(sk, m, "angles28")
    assert f.shape == (m.n_frames, 28) and f.min() >= 0 and f.max() <= math.pi
    big = smofinder.read_asf(cmu / "05" / "05.asf")
    big.bones = [type(b)(b.name, b.direction, b.length * 3, b.axis, b.axis_order, b.dof, b.line) for b in big.bones]
    np.testing.assert_allclose(smofinder.features(big, m, "angles28"), f, atol=1e-9)


def test_zero_length_bone_gets_half_pi(tmp_path):
    asf = TINY_ASF.replace("     direction 0 0 -1\n     length 2", "     direction 0 0 -1\n     length 0")
    (tmp_path / "z.asf").write_text(asf)
    sk = smofinder.read_asf(tmp_path / "z.asf")
    (tmp_path / "z.amc").write_text("1\nroot 0 0 0 0 0 0\nlfemur 10 0 0\nltibia 30\n")
    m = smofinder.read_amc(tmp_path / "z.amc", sk)
    with pytest.warns(UserWarning, match="ltibia"):
        f = smofinder.features(sk, m, "angles28")
    assert f[0, 1] == pytest.approx(math.pi / 2)


@pytest.mark.parametrize("delta", [0.05, 0.1, 0.3])
def test_segment_against_naive(cmu, delta):
    sk = smofinder.read_asf(cmu / "02" / "02.asf")
    f = smofinder.features(sk, smofinder.read_amc(cmu / "02" / "02_01.amc", sk), "angles28")
    w = smofinder.chain_weights(sk)
    frames, spans = smofinder.segment(f, w, delta)
    ref_frames, ref_spans = naive.segment(f, w, delta)
    assert frames.tolist() == ref_frames and spans.tolist() == ref_spans
    assert spans.sum() == len(f) and frames[0] == 0
    owner = np.repeat(frames, spans)
    d = np.sqrt((w * (f - f[owner]) ** 2).sum(1))
    assert (d < delta).all()


def test_segment_edge_cases():
    w = np.array([0.5, 0.5])
    assert [a.tolist() for a in smofinder.segment(np.zeros((0, 2)), w)] == [[], []]
    assert [a.tolist() for a in smofinder.segment(np.zeros((1, 2)), w)] == [[0], [1]]
    still = np.zeros((1000, 2))
    assert [a.tolist() for a in smofinder.segment(still, w)] == [[0], [1000]]
    jumpy = np.arange(10.0)[:, None].repeat(2, 1)
    assert smofinder.segment(jumpy, w, 0.5)[0].tolist() == list(range(10))
    with pytest.raises(ValueError):
        smofinder.segment(still, w, 0)
