"""Locomotion exported in place (feature/positions.py, with_root_motion): carried as its feet say."""
from __future__ import annotations

import numpy as np

import smofinder
from smofinder.feature.positions import heading_velocities, with_root_motion
from tests.unit import synth


def _walk(skeleton, n=120, fps=30.0, speed=1.2, in_place=False):
    """Points (n, 31, 3) of a crude walk at ``speed`` leg lengths per second: the root moving
    forward (+z) and each ankle planted half the time, or all of it held in place, the planted
    ankle sliding back under the root."""
    leg = skeleton.leg_length
    t = np.arange(n) / fps
    p = np.zeros((n, 1 + len(skeleton.bone_names), 3))
    p[:, 0, 1] = leg
    step = 0.5  # seconds per step
    ankles = [1 + skeleton.bone_index[b] for b in ("ltibia", "rtibia")]
    for side, a in enumerate(ankles):
        phase = ((t / step) + side) % 2  # 0..1 planted, 1..2 swinging
        planted = phase < 1
        x = 0.1 * leg * (1 if side == 0 else -1)
        cycle_start = (t - (phase % 1) * step * planted - ((phase - 1) * step) * ~planted)
        z = np.where(planted, speed * leg * (cycle_start + 0.0), speed * leg * t)  # planted: where it landed
        p[:, a] = np.stack([np.full(n, x), np.where(planted, 0.0, 0.1 * leg), z], axis=1)
    p[:, 0, 2] = speed * leg * t
    if in_place:
        p[:, :, 2] -= p[:, :1, 2]  # everything relative to the root: the root held still
    return p


def test_in_place_walk_gets_the_walkers_speed_and_a_real_walk_is_left_alone(tmp_path):
    sk = smofinder.read_asf(synth.write_asf(tmp_path / "s.asf"))
    real, held = _walk(sk), _walk(sk, in_place=True)
    assert with_root_motion(sk, real, 30.0) is real  # the root moves: returned as it is
    carried = with_root_motion(sk, held, 30.0)
    v_real = heading_velocities(sk, real, 30.0, ("ltibia",))
    v_held = heading_velocities(sk, held, 30.0, ("ltibia",))
    v_carried = heading_velocities(sk, carried, 30.0, ("ltibia",))
    forward = np.abs(v_real[10:-10, 2]).mean()
    assert abs(np.abs(v_held[10:-10, 2]).mean()) < 0.05 * forward  # held in place: no speed
    np.testing.assert_allclose(np.abs(v_carried[10:-10, 2]).mean(), forward, rtol=0.1)  # carried: the walker's
    still = held.copy()
    still[:, 1:] = held[:1, 1:]  # feet that do not move: nothing to carry
    assert with_root_motion(sk, still, 30.0) is still
