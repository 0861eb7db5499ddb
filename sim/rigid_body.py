"""Ideal 12-dof rigid-body multirotor: the paper's source environment.

    m r'' = m g e3 - T R e3        (thrust T >= 0 along body -z, NED world)
    q'    = 1/2 q (x) (0, w)       (attitude as a unit quaternion, body FRD -> NED)
    J w'  = tau - w x J w          (body FRD rates and torques)

State layout, 13 floats starting at an offset (the layout is shared with every closed loop
built on this model):

    [0:3]   position r, world NED [m]
    [3:6]   velocity r', world NED [m/s]
    [6:10]  quaternion (w, x, y, z), body FRD -> world NED
    [10:13] body rates (p, q, r), FRD [rad/s]

The quaternion has 4 entries for 3 degrees of freedom (12 dof in all). It is normalized when
the rotation matrix is formed, so the dynamics do not depend on its norm; integrators may
renormalize it after each step.
"""

from __future__ import annotations

import numpy as np

from sim.aot import njit
from sim.rotations import quat_to_rotation

STATE_SIZE = 13
POS, VEL, QUAT, RATE = 0, 3, 6, 10


@njit(cache=True, inline="always")
def rigid_body_derivative_forced(
    x, off, thrust_n, tau_x, tau_y, tau_z, fx_ned, fy_ned, fz_ned, mass_kg, jxx, jyy, jzz,
    gravity, dx
) -> None:
    """:func:`rigid_body_derivative` with an extra force ``(fx, fy, fz)`` [N], world NED
    (drag, contact), acting at the centre of mass."""
    qw, qx, qy, qz = x[off + 6], x[off + 7], x[off + 8], x[off + 9]
    p, q, r = x[off + 10], x[off + 11], x[off + 12]
    rot = quat_to_rotation(qw, qx, qy, qz)
    a = thrust_n / mass_kg
    dx[off + 0] = x[off + 3]
    dx[off + 1] = x[off + 4]
    dx[off + 2] = x[off + 5]
    dx[off + 3] = -a * rot[2] + fx_ned / mass_kg
    dx[off + 4] = -a * rot[5] + fy_ned / mass_kg
    dx[off + 5] = gravity - a * rot[8] + fz_ned / mass_kg
    dx[off + 6] = 0.5 * (-qx * p - qy * q - qz * r)
    dx[off + 7] = 0.5 * (qw * p + qy * r - qz * q)
    dx[off + 8] = 0.5 * (qw * q + qz * p - qx * r)
    dx[off + 9] = 0.5 * (qw * r + qx * q - qy * p)
    dx[off + 10] = (tau_x - (jzz - jyy) * q * r) / jxx
    dx[off + 11] = (tau_y - (jxx - jzz) * r * p) / jyy
    dx[off + 12] = (tau_z - (jyy - jxx) * p * q) / jzz


@njit(cache=True, inline="always")
def rigid_body_derivative(
    x, off, thrust_n, tau_x, tau_y, tau_z, mass_kg, jxx, jyy, jzz, gravity, dx
) -> None:
    """Write the time derivative of the 13-float rigid-body block at ``x[off:]`` to ``dx[off:]``.

    Args:
        x: state vector holding the block at ``off`` (layout in the module docstring).
        thrust_n: collective thrust T >= 0 [N] along body -z.
        tau_x, tau_y, tau_z: body torque [N m], FRD.
        mass_kg, jxx, jyy, jzz: mass [kg] and principal inertia [kg m^2].
        gravity: gravitational acceleration [m/s^2] along +z NED.
        dx: output vector.
    """
    rigid_body_derivative_forced(x, off, thrust_n, tau_x, tau_y, tau_z, 0.0, 0.0, 0.0,
                                 mass_kg, jxx, jyy, jzz, gravity, dx)


@njit(cache=True, inline="always")
def normalize_quaternion(x, off) -> None:
    """Renormalize the quaternion of the block at ``x[off:]`` in place."""
    n = np.sqrt(x[off + 6] ** 2 + x[off + 7] ** 2 + x[off + 8] ** 2 + x[off + 9] ** 2)
    for i in range(6, 10):
        x[off + i] /= n


def initial_state(
    position_ned_m=(0.0, 0.0, 0.0),
    velocity_ned_m_s=(0.0, 0.0, 0.0),
    quaternion=(1.0, 0.0, 0.0, 0.0),
    rates_frd_rad_s=(0.0, 0.0, 0.0),
) -> np.ndarray:
    """A 13-float rigid-body state (layout in the module docstring)."""
    return np.array(
        [*position_ned_m, *velocity_ned_m_s, *quaternion, *rates_frd_rad_s], dtype=np.float64
    )
