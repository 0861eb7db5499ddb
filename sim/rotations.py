"""Attitude conventions: unit quaternions, rotation matrices, 3-2-1 Euler angles.

A quaternion ``q = (w, x, y, z)`` (Hamilton, scalar first) rotates body FRD vectors into
world NED: ``v_ned = R(q) @ v_frd``. Euler angles are 3-2-1 (yaw psi about z, then pitch
theta about the new y, then roll phi about the new x), so ``R = Rz(psi) Ry(theta) Rx(phi)``.
Euler angles are outputs only: they are singular at pitch = +-90 deg, so no state is ever
integrated as Euler angles.

All functions are compiled with numba (``cache=True``) and take and return plain floats or
tuples so that the closed-loop right-hand side can call them without allocating.
"""

from __future__ import annotations

import math

from sim.aot import njit


@njit(cache=True, inline="always")
def quat_to_rotation(qw: float, qx: float, qy: float, qz: float) -> tuple:
    """Rotation matrix body FRD -> world NED of a quaternion, normalized on the way.

    Returns the nine entries row by row ``(R11, R12, R13, R21, ..., R33)``.
    """
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    w, x, y, z = qw / n, qx / n, qy / n, qz / n
    return (
        1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
        2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
        2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y),
    )


@njit(cache=True, inline="always")
def rotation_to_euler321(r11: float, r21: float, r31: float, r32: float, r33: float) -> tuple:
    """3-2-1 Euler angles ``(roll, pitch, yaw)`` [rad] from the entries of R (body -> NED)."""
    s = -r31
    if s > 1.0:
        s = 1.0
    elif s < -1.0:
        s = -1.0
    return math.atan2(r32, r33), math.asin(s), math.atan2(r21, r11)


@njit(cache=True, inline="always")
def euler321_rates(roll: float, pitch: float, p: float, q: float, r: float) -> tuple:
    """Euler angle rates ``(roll', pitch', yaw')`` [rad/s] from body rates ``(p, q, r)`` [rad/s].

    This is the paper's ``Theta' = S(Theta) omega``; singular at pitch = +-90 deg.
    """
    sr, cr = math.sin(roll), math.cos(roll)
    cp = math.cos(pitch)
    tp = math.tan(pitch)
    return (
        p + (q * sr + r * cr) * tp,
        q * cr - r * sr,
        (q * sr + r * cr) / cp,
    )


@njit(cache=True, inline="always")
def wrap_pi(angle: float) -> float:
    """Wrap an angle [rad] into [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True)
def euler321_to_quat(roll: float, pitch: float, yaw: float) -> tuple:
    """Quaternion ``(w, x, y, z)`` of 3-2-1 Euler angles [rad]."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )
