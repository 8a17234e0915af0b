"""Locomotion exported in place (feature/positions.py, heading_velocities): carried as its feet say."""
from __future__ import annotations

import numpy as np
import pytest

import smofinder
from smofinder.feature.kinds import context_frames
from smofinder.feature.positions import heading_velocities, in_place_window, velocity_lag
from tests.oracles import naive
from tests.unit import synth


def _walk(skeleton, n=120, fps=30.0, speed=1.2, in_place=False):
    """Points (n, 31, 3) of a crude walk at ``speed`` leg lengths per second: the root moving
    forward (+z); each ankle in turn planted for half a second (on the floor, where it landed)
    and swinging for half a second (at twice the speed, a tenth of a leg above the floor).  Held
    in place: everything relative to the root, so the planted ankle slides back under it."""
    leg, step = skeleton.leg_length, 0.5
    p = np.zeros((n, 1 + len(skeleton.bone_names), 3))
    p[:, 0, 1] = leg
    p[:, 0, 2] = speed * leg * np.arange(n) / fps
    for side, b in enumerate(("ltibia", "rtibia")):
        a = 1 + skeleton.bone_index[b]
        z = 0.0
        for f in range(n):
            swinging = int(f / fps / step + side) % 2 == 1
            if swinging:
                z += 2 * speed * leg / fps
            p[f, a] = (0.1 * leg * (1 - 2 * side), 0.1 * leg if swinging else 0.0, z)
    if in_place:
        p[:, :, 2] -= p[:, :1, 2]
    return p


def test_in_place_walk_gets_the_walkers_speed_and_a_real_walk_is_left_alone(tmp_path):
    sk = smofinder.read_asf(synth.write_asf(tmp_path / "s.asf"))
    real, held = _walk(sk), _walk(sk, in_place=True)
    bones = ("ltibia", "rtibia", "head")
    v_real = heading_velocities(sk, real, 30.0, bones)
    v_held = heading_velocities(sk, held, 30.0, bones)
    lag = velocity_lag(30.0)
    plain = (real[2 * lag:, 0, 2] - real[:-2 * lag, 0, 2]) * 30.0 / (2 * lag) / sk.leg_length
    np.testing.assert_allclose(v_real[lag:-lag, 2], plain, atol=1e-12)  # the root moves: nothing added
    forward = float(np.mean(plain))
    assert forward == pytest.approx(1.2)
    carried = float(np.mean(v_held[lag:-lag, 2]))
    assert carried == pytest.approx(forward, rel=0.15)  # held in place, yet it walks (a held root would give 0)
    still = held.copy()
    still[:, 1:] = held[:1, 1:]  # feet that do not move: nothing to carry
    assert np.abs(heading_velocities(sk, still, 30.0, bones)).max() == 0
    # a clip reads as its take: the velocities of frames 40..80 from those frames and the context around them
    around = context_frames("angles28up", 30.0)
    assert around > lag
    np.testing.assert_allclose(heading_velocities(sk, held[40 - around:80 + around], 30.0, bones)[around:-around],
                               v_held[40:80], atol=1e-12)


def _run_in_place(skeleton, n=150, fps=30.0, speed=3.0):
    """Points of a crude run held in place, as game run cycles are: each foot 0.2 s on the
    floor, sliding back under the root at ``speed`` leg lengths per second, then 0.4 s in the
    air coming forward again, the feet half a cycle apart, so that for 0.1 s after each
    push-off both are in the air and the lower ankle is the one that left the floor, rising
    and coming forward: no foot slides back then."""
    leg, cycle, stance = skeleton.leg_length, 0.6, 0.2
    p = np.zeros((n, 1 + len(skeleton.bone_names), 3))
    p[:, 0, 1] = leg
    t = np.arange(n) / fps
    for side, b in enumerate(("ltibia", "rtibia")):
        phase = (t / cycle + side / 2) % 1.0 * cycle  # seconds into this foot's cycle
        on = phase < stance
        stride = speed * leg * stance
        z = np.where(on, stride / 2 - speed * leg * phase, -stride / 2 + stride * (phase - stance) / (cycle - stance))
        y = np.where(on, 0.0, 0.3 * leg * np.sin(np.pi * (phase - stance) / (cycle - stance)))
        p[:, 1 + skeleton.bone_index[b]] = np.stack([np.full(n, 0.1 * leg * (1 - 2 * side)), y, z], axis=1)
    return p


def test_a_run_in_place_is_carried_through_its_flight_at_its_runners_speed(tmp_path):
    """docs/rigs.md: a game's run cycle has frames where no foot slides back (both in the air);
    it is carried through them at the mean speed its planted feet slide around them (the
    frame-by-frame rule of revision 4 read those frames as standing: a stop-go runner)."""
    sk = smofinder.read_asf(synth.write_asf(tmp_path / "s.asf"))
    run = _run_in_place(sk)
    around = context_frames("angles28up", 30.0)
    forward = heading_velocities(sk, run, 30.0, ("ltibia", "rtibia", "head"))[around:-around, 2]
    # steady, and under the runner's speed by the frames where a foot lands or leaves the floor,
    # which slide for part of the span of their velocity
    assert forward.min() > 0.75 * 3.0 and forward.max() < 3.0 and np.ptp(forward) < 0.1 * 3.0
    real = run.copy()
    real[:, :, 2] += 3.0 * sk.leg_length * np.arange(len(run))[:, None] / 30.0  # the same run, moving on
    np.testing.assert_allclose(heading_velocities(sk, real, 30.0, ("ltibia", "rtibia", "head"))[around:-around, 2],
                               3.0, atol=1e-9)


def test_a_swaying_root_is_still_carried_and_a_foot_sliding_forward_is_not(tmp_path):
    """Game cycles sway the root while the feet slide back: carried all the same.  The lower
    ankle moving forward (a foot landing ahead) is never taken for in-place locomotion."""
    sk = smofinder.read_asf(synth.write_asf(tmp_path / "s.asf"))
    bones = ("ltibia", "rtibia", "head")
    held = _walk(sk, in_place=True)
    sway = held.copy()
    sway[:, :, 0] += (0.02 * sk.leg_length * np.sin(np.arange(len(held)) / 30.0 * 2 * np.pi))[:, None]  # to 0.13 leg/s
    lag = velocity_lag(30.0)
    carried = heading_velocities(sk, sway, 30.0, bones)[lag:-lag]
    assert float(np.mean(carried[:, 2])) == pytest.approx(1.2, rel=0.15)
    backwards = held.copy()
    backwards[:, :, 2] *= -1  # the same cycle mirrored front to back: the planted ankle slides forward
    assert float(np.mean(heading_velocities(sk, backwards, 30.0, bones)[lag:-lag, 2])) == pytest.approx(0.0, abs=1e-12)


def test_fast_points_are_soft_limited_at_the_knee_in_their_own_direction(tmp_path):
    sk = smofinder.read_asf(synth.write_asf(tmp_path / "s.asf"))
    bones = ("ltibia", "rtibia", "head")
    fast = _walk(sk, speed=6.0)
    lag = velocity_lag(30.0)
    plain = heading_velocities(sk, fast, 30.0, bones)[lag:-lag].reshape(-1, 4, 3)
    knee = 2.5
    limited = heading_velocities(sk, fast, 30.0, bones, knee)[lag:-lag].reshape(-1, 4, 3)
    speed = np.linalg.norm(plain, axis=2)
    np.testing.assert_allclose(np.linalg.norm(limited, axis=2), speed * knee / np.sqrt(knee ** 2 + speed ** 2))
    np.testing.assert_allclose(limited * speed[..., None], plain * np.linalg.norm(limited, axis=2)[..., None],
                               atol=1e-12)  # the same direction
    assert np.linalg.norm(limited, axis=2).max() < knee


def _naive(sk, points, fps, bones, knee=None):
    rows = [0] + [1 + sk.bone_index[b] for b in bones]
    return naive.point_velocities(points, fps, sk.leg_length, rows,
                                  tuple(1 + sk.bone_index[b] for b in ("lhipjoint", "rhipjoint")),
                                  tuple(1 + sk.bone_index[b] for b in ("ltibia", "rtibia")),
                                  velocity_lag(fps), in_place_window(fps), knee)


def test_the_compiled_velocities_equal_the_frame_by_frame_reference(tmp_path, cmu):
    """The velocities and the in-place carry against plain per-frame loops
    (tests/oracles/naive.py): the synthetic walk and run held in place, and a real CMU walk
    with its root's horizontal travel taken out of every point, which is carried back to
    its walking speed where its planted foot slides."""
    from smofinder.feature.angles import plane_angles

    sk = smofinder.read_asf(synth.write_asf(tmp_path / "s.asf"))
    bones = ("ltibia", "rtibia", "head")
    for points in (_walk(sk, in_place=True), _run_in_place(sk), _walk(sk)):
        np.testing.assert_allclose(heading_velocities(sk, points, 30.0, bones, 2.5), _naive(sk, points, 30.0, bones, 2.5),
                                   atol=1e-12)
    real = smofinder.read_asf(cmu / "16" / "16.asf")
    m = smofinder.read_amc(cmu / "16" / "16_15.amc", real)
    p = plane_angles(real, m, with_points=True)[2]
    held = p.copy()
    held[:, :, [0, 2]] -= p[:, :1, [0, 2]]
    bones = ("ltibia", "rtibia", "lradius", "rradius", "head")
    for points in (p, held):
        np.testing.assert_allclose(heading_velocities(real, points, m.fps, bones, 2.5),
                                   _naive(real, points, m.fps, bones, 2.5), atol=1e-12)
    walking = np.median(heading_velocities(real, p, m.fps, bones)[:, 2])
    carried = heading_velocities(real, held, m.fps, bones)[:, 2]
    # 1.27 leg lengths per second walking; held in place, 1.14 (the frames where a foot lands or
    # leaves the floor slide for part of their velocity's span), and nowhere near standing
    assert walking > 1.0 and np.median(carried) == pytest.approx(walking, rel=0.15)
    assert np.percentile(carried, 5) > 0.75 * walking
