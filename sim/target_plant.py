"""The realistic target plant: rigid body + rotors with lag and saturation + drag + wind.

State (13 + n floats): the rigid body of :mod:`sim.rigid_body`, then the n rotor states s_i:
the rotor speeds [rad/s] (thrust model ``quadratic``) or the lagged normalized commands
(``linear``, PX4 SIH). Inputs, held constant over a physics step: the commanded rotor states
(:func:`rotor_command` of the normalized motor commands) and the wind velocity, world NED
[m/s].

Forces and torques (body FRD): rotor i gives ``F_i = k s_i^2`` (quadratic) or
``F_i = T_max s_i`` (linear) along -z at its hub ``(x_i, y_i)``, so
``tau_x = -sum y_i F_i``, ``tau_y = sum x_i F_i``, and a reaction torque
``tau_z = sum dir_i c_m F_i``; drag ``-linear * v_b - quadratic * |v_b| v_b`` on the
air-relative velocity in body axes; angular damping ``-angular * w_b`` per body axis. The
rotor lag is first order with separate time constants up and down; states are held within
their limits ([w_min, w_max], or [command_min, 1]).
"""

from __future__ import annotations

import math

import numpy as np

from sim.aot import njit
from sim.rigid_body import normalize_quaternion, rigid_body_derivative_forced
from sim.rotations import quat_to_rotation
from sim.vehicle_profile import VehicleProfile

ROTORS = 13
# plant parameter vector. P_K: k [N/(rad/s)^2] (quadratic) or T_max [N] (linear); P_WMIN,
# P_WMAX: the rotor-state limits; P_MODEL: THRUST_QUADRATIC or THRUST_LINEAR.
P_MASS, P_JXX, P_JYY, P_JZZ, P_G, P_K, P_CM, P_WMIN, P_WMAX, P_TUP, P_TDOWN = range(11)
P_DLIN, P_DQUAD, P_MODEL, P_DANG = 11, 14, 17, 18  # P_DLIN, P_DQUAD, P_DANG: three each
P_SIZE = 21
THRUST_QUADRATIC, THRUST_LINEAR = 0.0, 1.0


def plant_parameters(vehicle: VehicleProfile) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(params, rotor_xy, rotor_dir)`` arrays of a vehicle with rotors, for the kernels."""
    r = vehicle.rotors
    if r is None:
        raise ValueError(f"vehicle {vehicle.name!r} has no rotor data for the target plant")
    p = np.empty(P_SIZE)
    p[P_MASS] = vehicle.mass_kg
    p[P_JXX:P_JZZ + 1] = vehicle.inertia_kg_m2
    p[P_G] = vehicle.gravity_m_s2
    linear = r.thrust_model == "linear"
    p[P_K] = r.thrust_max_n if linear else r.thrust_coefficient
    p[P_CM] = r.moment_ratio_m
    p[P_WMIN], p[P_WMAX] = r.state_limits
    p[P_TUP], p[P_TDOWN] = r.time_constant_up_s, r.time_constant_down_s
    p[P_DLIN:P_DLIN + 3] = vehicle.drag.linear_n_per_m_s
    p[P_DQUAD:P_DQUAD + 3] = vehicle.drag.quadratic_n_per_m2_s2
    p[P_MODEL] = THRUST_LINEAR if linear else THRUST_QUADRATIC
    p[P_DANG:P_DANG + 3] = vehicle.drag.angular_nm_per_rad_s
    return p, np.array(r.positions_m, dtype=np.float64), np.array(r.directions, dtype=np.float64)


@njit(cache=True)
def rotor_command(u, p):
    """The commanded rotor state for a normalized motor command ``u`` in [0, 1]: the speed
    ``max(w_max sqrt(u), w_min)`` [rad/s] the ESC asks for (quadratic: thrust linearized,
    u F_max), or the command itself within [command_min, 1] (linear)."""
    if p[P_MODEL] == THRUST_LINEAR:
        return min(max(u, p[P_WMIN]), p[P_WMAX])
    return max(p[P_WMAX] * math.sqrt(u), p[P_WMIN])


@njit(cache=True)
def rotor_wrench(x, p, rotor_xy, rotor_dir):
    """(T [N], tau_x, tau_y, tau_z [N m]) of the rotor states in ``x`` (body FRD)."""
    linear = p[P_MODEL] == THRUST_LINEAR
    thrust = tx = ty = tz = 0.0
    for i in range(rotor_dir.size):
        w = x[ROTORS + i]
        f = p[P_K] * w if linear else p[P_K] * w * w
        thrust += f
        tx -= rotor_xy[i, 1] * f
        ty += rotor_xy[i, 0] * f
        tz += rotor_dir[i] * p[P_CM] * f
    return thrust, tx, ty, tz


@njit(cache=True)
def plant_derivative(x, w_cmd, wind, p, rotor_xy, rotor_dir, dx) -> None:
    """d(state)/dt for commanded rotor states ``w_cmd`` (:func:`rotor_command`) and wind
    [m/s, NED]."""
    for i in range(rotor_dir.size):
        w = x[ROTORS + i]
        tau = p[P_TUP] if w_cmd[i] > w else p[P_TDOWN]
        dx[ROTORS + i] = (w_cmd[i] - w) / tau
    thrust, tx, ty, tz = rotor_wrench(x, p, rotor_xy, rotor_dir)
    if p[P_DANG] != 0.0 or p[P_DANG + 1] != 0.0 or p[P_DANG + 2] != 0.0:
        tx -= p[P_DANG] * x[10]
        ty -= p[P_DANG + 1] * x[11]
        tz -= p[P_DANG + 2] * x[12]
    rot = quat_to_rotation(x[6], x[7], x[8], x[9])
    an, ae, ad = x[3] - wind[0], x[4] - wind[1], x[5] - wind[2]
    bx = rot[0] * an + rot[3] * ae + rot[6] * ad
    by = rot[1] * an + rot[4] * ae + rot[7] * ad
    bz = rot[2] * an + rot[5] * ae + rot[8] * ad
    speed = math.sqrt(bx * bx + by * by + bz * bz)
    fbx = -p[P_DLIN] * bx - p[P_DQUAD] * speed * bx
    fby = -p[P_DLIN + 1] * by - p[P_DQUAD + 1] * speed * by
    fbz = -p[P_DLIN + 2] * bz - p[P_DQUAD + 2] * speed * bz
    fn = rot[0] * fbx + rot[1] * fby + rot[2] * fbz
    fe = rot[3] * fbx + rot[4] * fby + rot[5] * fbz
    fd = rot[6] * fbx + rot[7] * fby + rot[8] * fbz
    rigid_body_derivative_forced(x, 0, thrust, tx, ty, tz, fn, fe, fd, p[P_MASS], p[P_JXX],
                                 p[P_JYY], p[P_JZZ], p[P_G], dx)


@njit(cache=True)
def plant_step(x, h, w_cmd, wind, p, rotor_xy, rotor_dir, work) -> None:
    """One classic RK4 step of ``h`` [s] in place, inputs held; ``work`` is (5, len(x))."""
    n = x.size
    k1, k2, k3, k4, xt = work[0], work[1], work[2], work[3], work[4]
    plant_derivative(x, w_cmd, wind, p, rotor_xy, rotor_dir, k1)
    for j in range(n):
        xt[j] = x[j] + 0.5 * h * k1[j]
    plant_derivative(xt, w_cmd, wind, p, rotor_xy, rotor_dir, k2)
    for j in range(n):
        xt[j] = x[j] + 0.5 * h * k2[j]
    plant_derivative(xt, w_cmd, wind, p, rotor_xy, rotor_dir, k3)
    for j in range(n):
        xt[j] = x[j] + h * k3[j]
    plant_derivative(xt, w_cmd, wind, p, rotor_xy, rotor_dir, k4)
    for j in range(n):
        x[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
    normalize_quaternion(x, 0)
    for i in range(rotor_dir.size):
        x[ROTORS + i] = min(max(x[ROTORS + i], p[P_WMIN]), p[P_WMAX])


def hover_state(vehicle: VehicleProfile, position_ned_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    """At rest, level, rotors at the state (speed or command) that balances gravity."""
    r = vehicle.rotors
    if r is None:
        raise ValueError(f"vehicle {vehicle.name!r} has no rotor data")
    w = r.state_for_thrust(vehicle.hover_thrust_n / r.count)
    x = np.zeros(13 + r.count)
    x[0:3] = position_ned_m
    x[6] = 1.0
    x[13:] = w
    return x
