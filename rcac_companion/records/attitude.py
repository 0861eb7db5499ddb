"""Attitude conversions on whole log arrays (numpy), in the conventions of :mod:`sim.rotations`.

A quaternion ``(w, x, y, z)`` (Hamilton, scalar first) rotates body FRD vectors into world NED;
Euler angles are 3-2-1 (yaw, then pitch, then roll) [rad]. :mod:`sim.rotations` holds the same
formulas as scalar numba kernels for the closed loops; reading a log needs them vectorized and
without numba's import cost, so they are repeated here (the tests check both agree).

Angle errors are wrapped to (-pi, pi].
"""

from __future__ import annotations

import numpy as np


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Wrap angles [rad] into (-pi, pi] (NaN stays NaN)."""
    return np.pi - np.mod(np.pi - np.asarray(angle, dtype=float), 2.0 * np.pi)


def quaternion_to_euler321(q_wxyz: np.ndarray) -> np.ndarray:
    """(n, 4) quaternions body FRD -> NED (w, x, y, z; normalized here) to (n, 3) 3-2-1 Euler
    angles (roll, pitch, yaw) [rad]."""
    q = np.asarray(q_wxyz, dtype=float)
    n = np.linalg.norm(q, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        w, x, y, z = (q / n).T
    r11 = 1.0 - 2.0 * (y * y + z * z)
    r21 = 2.0 * (x * y + w * z)
    r31 = 2.0 * (x * z - w * y)
    r32 = 2.0 * (y * z + w * x)
    r33 = 1.0 - 2.0 * (x * x + y * y)
    return np.column_stack((np.arctan2(r32, r33), np.arcsin(np.clip(-r31, -1.0, 1.0)),
                            np.arctan2(r21, r11)))


def euler321_to_quaternion(euler: np.ndarray) -> np.ndarray:
    """(n, 3) 3-2-1 Euler angles (roll, pitch, yaw) [rad] to (n, 4) quaternions (w, x, y, z),
    body FRD -> NED."""
    e = np.asarray(euler, dtype=float)
    cr, sr = np.cos(0.5 * e[:, 0]), np.sin(0.5 * e[:, 0])
    cp, sp = np.cos(0.5 * e[:, 1]), np.sin(0.5 * e[:, 1])
    cy, sy = np.cos(0.5 * e[:, 2]), np.sin(0.5 * e[:, 2])
    return np.column_stack((
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ))
