"""Rotation matrices: the elementary rotations and 3 × 3 products that the
forward kinematics of every format share (a leaf: imports nothing of the package).

Rotation matrices act on column vectors.  An Euler triple ``(a, b, c)`` in
order ``ABC`` is ``R = R_C(c) · R_B(b) · R_A(a)`` (first about A, then B, then
C, fixed axes).
"""
from __future__ import annotations

import numpy as np

from smofinder.core.compiled import njit


def axis_rotations(axis: str, angles: np.ndarray) -> np.ndarray:
    """Rotations about one axis (``"X"``, ``"Y"`` or ``"Z"``): ``(n, 3, 3)`` for
    ``angles`` ``(n,)`` in radians."""
    c, s = np.cos(angles), np.sin(angles)
    r = np.zeros(angles.shape + (3, 3))
    i = "XYZ".index(axis.upper())
    j, k = (i + 1) % 3, (i + 2) % 3
    r[..., i, i] = 1.0
    r[..., j, j] = c
    r[..., k, k] = c
    r[..., j, k] = -s
    r[..., k, j] = s
    return r


def euler_rotations(angles: np.ndarray, order: str) -> np.ndarray:
    """``R = R_C(c) · R_B(b) · R_A(a)`` for ``angles`` ``(n, len(order))`` in
    radians, order e.g. ``"XYZ"`` (any subset of axes is allowed): ``(n, 3, 3)``."""
    angles = np.atleast_2d(np.asarray(angles, dtype=np.float64))
    r = np.broadcast_to(np.eye(3), (len(angles), 3, 3)).copy()
    for col, axis in enumerate(order):
        r = axis_rotations(axis, angles[:, col]) @ r
    return r


@njit(cache=True, nogil=True)
def mul_into(a, b, out):
    """out = a · b for 3 × 3 arrays (out must not alias a or b)."""
    for i in range(3):
        for k in range(3):
            out[i, k] = a[i, 0] * b[0, k] + a[i, 1] * b[1, k] + a[i, 2] * b[2, k]


@njit(cache=True, nogil=True)
def axis_rotation_into(axis, angle, out):
    """out = the rotation by ``angle`` (radians) about X, Y or Z (``axis`` 0, 1, 2)."""
    co, si = np.cos(angle), np.sin(angle)
    j, l = (axis + 1) % 3, (axis + 2) % 3
    out[:] = 0.0
    out[axis, axis] = 1.0
    out[j, j] = co
    out[l, l] = co
    out[j, l] = -si
    out[l, j] = si
