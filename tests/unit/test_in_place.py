"""Locomotion exported in place (feature/positions.py, heading_velocities): carried as its feet say."""
from __future__ import annotations

import numpy as np
import pytest

import smofinder
from smofinder.feature.positions import heading_velocities, velocity_lag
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
    # a clip reads as its take: the velocities of frames 40..80 from those frames and the lag around them
    np.testing.assert_allclose(heading_velocities(sk, held[40 - lag:80 + lag], 30.0, bones)[lag:-lag],
                               v_held[40:80], atol=1e-12)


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
