"""The PX4-like cascade on asymmetric fixtures, against PX4's formulas written out here.

reference/px4.md section 2 gives each stage; the parameters are set so that x != y != z,
roll != pitch and each limit differs per axis, so a stage that reads the wrong axis's gain
or limit shows. Quaternion helpers are checked against scipy.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sim.px4_autopilot import (
    K_RMAX_P,
    K_RMAX_R,
    K_RMAX_Y,
    K_TILT,
    RATE_DOT_CUTOFF_HZ,
    S_RATE_DOT,
    S_SIZE,
    S_VEL_DOT,
    VEL_DOT_CUTOFF_HZ,
    G,
    attitude_control,
    parameter_vector,
    position_control,
    px4_update,
    quat_body_z,
    quat_from_rotation,
    quat_mul,
    rate_control,
)
from sim.px4_parameters import px4_defaults
from sim.vehicles import X500

ASYM = {"MPC_XY_P": 0.7, "MPC_Z_P": 1.3, "MPC_XY_VEL_P_ACC": 2.2, "MPC_Z_VEL_P_ACC": 5.0,
        "MPC_XY_VEL_I_ACC": 0.6, "MPC_Z_VEL_I_ACC": 1.1, "MPC_XY_VEL_D_ACC": 0.3,
        "MPC_Z_VEL_D_ACC": 0.5, "MPC_THR_HOVER": 0.55,
        "MC_ROLL_P": 5.0, "MC_PITCH_P": 8.0, "MC_YAW_P": 2.0, "MC_ROLLRATE_MAX": 220.0,
        "MC_PITCHRATE_MAX": 100.0, "MC_YAWRATE_MAX": 150.0,
        "MC_ROLLRATE_P": 0.15, "MC_PITCHRATE_P": 0.17, "MC_YAWRATE_P": 0.25,
        "MC_ROLLRATE_I": 0.2, "MC_PITCHRATE_I": 0.3, "MC_YAWRATE_I": 0.1}
PRM = parameter_vector(px4_defaults() | ASYM)
Z3 = np.zeros(3)


def v(*a):
    return np.array(a, dtype=float)


def px4_thrust(acc, hover=0.55):
    """Stage 3 untilted: body_z = normalize(-a_x, -a_y, g), T = (a_z Th / g - Th) / body_z.z."""
    b = np.array([-acc[0], -acc[1], G]) / math.sqrt(acc[0] ** 2 + acc[1] ** 2 + G * G)
    return b * (acc[2] * hover / G - hover) / b[2]


def test_degrees_become_radians_for_tilt_and_every_rate_limit():
    assert PRM[K_TILT] == pytest.approx(math.radians(45.0))
    assert (PRM[K_RMAX_R], PRM[K_RMAX_P], PRM[K_RMAX_Y]) == (
        pytest.approx(math.radians(220.0)), pytest.approx(math.radians(100.0)),
        pytest.approx(math.radians(150.0)))


def test_position_and_velocity_pid_per_axis_with_x_y_z_different():
    """Small errors, nothing saturated: vel_sp = K e + ff, acc = P (vel_sp - v) + int - D
    vel_dot per axis with the xy or z gains, and the integrators grow by I e_v dt."""
    pos_sp, vel_ff = v(0.3, -0.2, 0.1), v(0.05, 0.02, -0.01)
    pos, vel, vel_dot = v(0.0, 0.1, -0.05), v(0.1, -0.3, 0.2), v(0.4, -0.6, 0.3)
    vel_int = v(0.02, -0.03, 0.04)
    kp, kvp, kvi, kvd = (v(0.7, 0.7, 1.3), v(2.2, 2.2, 5.0), v(0.6, 0.6, 1.1),
                         v(0.3, 0.3, 0.5))
    e_v = vel_ff + kp * (pos_sp - pos) - vel
    acc = kvp * e_v + vel_int - kvd * vel_dot
    start = vel_int.copy()
    t = position_control(pos_sp, vel_ff, pos, vel, vel_dot, PRM, vel_int, 0.02)
    assert np.all(np.isfinite(t))
    np.testing.assert_allclose(t, px4_thrust(acc), rtol=1e-12)
    np.testing.assert_allclose(vel_int, start + kvi * e_v * 0.02, rtol=1e-12)


def test_horizontal_velocity_setpoint_is_limited_to_mpc_xy_vel_max_along_the_error():
    """100 m north, 50 m east: |vel_sp| = 12 m/s in that direction; a weak velocity P keeps
    the acceleration inside the tilt limit, so the integrator sees vel_sp itself."""
    prm = parameter_vector(px4_defaults() | {"MPC_XY_VEL_P_ACC": 0.1})
    vel_int = np.zeros(3)
    position_control(v(100.0, 50.0, 0.0), Z3, Z3, Z3, Z3, prm, vel_int, 0.01)
    direction = v(100.0, 50.0) / math.hypot(100.0, 50.0)
    np.testing.assert_allclose(vel_int[:2], 12.0 * direction * 0.4 * 0.01, rtol=1e-12)


def test_horizontal_tracking_anti_windup_by_hand():
    """10 m error at the defaults: acc 17.1 m/s^2 > what 45 deg of tilt gives (g), so the
    integrated error is e_v - (2 / P) (a - a_produced) (PositionControl.cpp)."""
    prm = parameter_vector(px4_defaults())
    vel_int = np.zeros(3)
    t = position_control(v(10.0, 0.0, 0.0), Z3, Z3, Z3, Z3, prm, vel_int, 0.01)
    ax = 1.8 * 0.95 * 10.0
    assert math.degrees(math.atan2(t[0], -t[2])) == pytest.approx(45.0)
    produced = t[0] * G / 0.5
    assert produced == pytest.approx(G, rel=1e-12)
    e_aw = 0.95 * 10.0 - 2.0 / 1.8 * (ax - produced)
    assert vel_int[0] == pytest.approx(e_aw * 0.4 * 0.01, rel=1e-12)


def test_vertical_integrator_frozen_at_maximum_thrust_and_limited_to_g():
    prm = parameter_vector(px4_defaults())
    vel_int = np.zeros(3)
    t = position_control(v(0, 0, -100.0), Z3, Z3, Z3, Z3, prm, vel_int, 0.01)
    assert t[2] == pytest.approx(-1.0) and vel_int[2] == 0.0  # wants up, already at max
    prm = parameter_vector(px4_defaults() | {"MPC_Z_VEL_I_ACC": 50.0})
    vel_int = v(0.0, 0.0, -9.0)
    t = position_control(v(0, 0, -0.05), Z3, Z3, Z3, Z3, prm, vel_int, 1.0)
    assert t[2] > -1.0  # not saturated: it integrates, -9 - 2.5, then |int_z| <= g
    assert vel_int[2] == pytest.approx(-G)


def test_attitude_p_and_rate_limits_per_axis():
    level = np.array([1.0, 0.0, 0.0, 0.0])

    def q(roll, pitch, yaw):
        x, y, z, w = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()
        return np.array([w, x, y, z])

    r = attitude_control(level, q(0.01, 0.0, 0.0), PRM)
    assert r == pytest.approx((5.0 * 0.01, 0.0, 0.0), rel=1e-3, abs=1e-9)
    r = attitude_control(level, q(0.0, 0.01, 0.0), PRM)
    assert r == pytest.approx((0.0, 8.0 * 0.01, 0.0), rel=1e-3, abs=1e-9)
    r = attitude_control(level, q(0.4, 0.4, 0.0), PRM)
    assert r[1] == pytest.approx(math.radians(100.0))  # 8 x 0.4 > 1.75 rad/s MC_PITCHRATE_MAX
    assert 1.9 < r[0] < math.radians(220.0)  # 5 x 0.4: inside MC_ROLLRATE_MAX
    r = attitude_control(level, q(0.0, 0.0, 1.5), PRM)
    assert r[2] == pytest.approx(math.radians(150.0))  # about 3 rad/s > MC_YAWRATE_MAX


def test_rate_pid_per_axis_and_saturation_direction():
    ri, none = np.zeros(3), np.zeros(3)
    sp = v(0.1, -0.2, 0.3)
    out = rate_control(sp, Z3, Z3, PRM, ri, none, none, 0.002)
    assert out == pytest.approx((0.15 * 0.1, 0.17 * -0.2, 0.25 * 0.3), rel=1e-12)
    factor = 1.0 - (sp / math.radians(400.0)) ** 2
    np.testing.assert_allclose(ri, v(0.2, 0.3, 0.1) * sp * 0.002 * factor, rtol=1e-12)
    ri[:] = 0.0
    rate_control(v(-0.1, 0.1, 0.0), Z3, Z3, PRM, ri, none, v(1.0, 1.0, 0.0), 0.002)
    assert ri[0] == 0.0  # saturated negative: no integration further down
    assert ri[1] > 0.0   # ... but up is allowed


def test_d_term_and_velocity_derivative_low_passes():
    """First-order low-passes of the differenced gyro (20 Hz) and velocity (5 Hz, at the
    position-loop interval): after one step of the input, a (raw difference / dt) with
    a = 1 - exp(-2 pi f dt)."""
    assert (RATE_DOT_CUTOFF_HZ, VEL_DOT_CUTOFF_HZ) == (20.0, 5.0)  # IMU_DGYRO_CUTOFF, MPC_VELD_LP
    prm = parameter_vector(px4_defaults())
    mixer = X500.rotors.normalized_mixer()
    mem, u = np.zeros(S_SIZE), np.zeros(4)
    meas = np.concatenate((Z3, Z3, [1.0, 0.0, 0.0, 0.0], Z3))
    ref = np.zeros(7)
    dt, pos_every = 0.0025, 4
    px4_update(0, pos_every, 1, dt, meas, ref, prm, mixer, mem, u)
    stepped = meas.copy()
    stepped[10:13] = (0.2, -0.1, 0.05)
    stepped[3:6] = (0.3, 0.2, -0.1)
    for tick in range(1, pos_every + 1):
        px4_update(tick, pos_every, 1, dt, stepped, ref, prm, mixer, mem, u)
        if tick == 1:
            a = 1.0 - math.exp(-2.0 * math.pi * 20.0 * dt)
            np.testing.assert_allclose(mem[S_RATE_DOT:S_RATE_DOT + 3],
                                       a * stepped[10:13] / dt, rtol=1e-12)
    a_vel = 1.0 - math.exp(-2.0 * math.pi * 5.0 * dt * pos_every)
    np.testing.assert_allclose(mem[S_VEL_DOT:S_VEL_DOT + 3],
                               a_vel * stepped[3:6] / (dt * pos_every), rtol=1e-12)


def test_quaternion_helpers_match_scipy():
    rng = np.random.default_rng(11)
    rots = list(Rotation.random(20, random_state=rng))
    rots += [Rotation.from_rotvec(a * np.pi * 0.999) for a in np.eye(3)]  # every branch
    for ra, rb in zip(rots, rots[1:] + rots[:1]):
        qa, qb = ra.as_quat()[[3, 0, 1, 2]], rb.as_quat()[[3, 0, 1, 2]]
        prod = (ra * rb).as_quat()[[3, 0, 1, 2]]
        got = np.array(quat_mul(*qa, *qb))
        np.testing.assert_allclose(got * np.sign(got[0] * prod[0]), prod, atol=1e-12)
        m = ra.as_matrix()
        q = np.array(quat_from_rotation(*m.ravel()))
        ref = qa * (1.0 if qa[0] >= 0 else -1.0)
        np.testing.assert_allclose(q, ref, atol=1e-9)
        np.testing.assert_allclose(quat_body_z(*qa), m[:, 2], atol=1e-12)
