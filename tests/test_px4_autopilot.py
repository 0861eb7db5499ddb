"""The PX4-like cascade, pinned stage by stage, and closed-loop hover and step."""

import math

import numpy as np
import pytest

from rcac_companion.missions import load_mission
from rcac_companion.transfer.target import (
    ControllerKind,
    TargetController,
    TargetScenario,
    fly_target,
)
from sim.px4_autopilot import (
    G,
    acceleration_to_thrust,
    allocate,
    attitude_control,
    parameter_vector,
    position_control,
    rate_control,
    thrust_to_attitude,
)
from sim.px4_parameters import PX4_PARAMETERS, px4_defaults
from sim.rotations import euler321_to_quat
from sim.vehicles import X500

PRM = parameter_vector(px4_defaults({"MPC_THR_HOVER": 0.6}))
Z3 = np.zeros(3)


def v(*a):
    return np.array(a, dtype=float)


def test_hover_acceleration_gives_hover_thrust_straight_up():
    assert acceleration_to_thrust(0.0, 0.0, 0.0, PRM) == pytest.approx((0.0, 0.0, -0.6))


def test_acceleration_to_thrust_scales_by_hover_over_g():
    tx, ty, tz = acceleration_to_thrust(1.0, 0.0, -2.0, PRM)
    n = math.hypot(1.0, G)
    body = (-1.0 / n, 0.0, G / n)  # normalize(-a_x, -a_y, g)
    collective = (-2.0 * 0.6 / G - 0.6) / body[2]
    assert (tx, ty, tz) == pytest.approx(tuple(b * collective for b in body))
    assert tx > 0.0  # thrust tilts towards the commanded acceleration


def test_tilt_is_limited_to_mpc_tiltmax_air():
    tx, ty, tz = acceleration_to_thrust(100.0, 0.0, 0.0, PRM)
    assert math.degrees(math.atan2(math.hypot(tx, ty), -tz)) == pytest.approx(45.0)


def test_position_control_is_p_then_velocity_pi():
    vel_int = np.zeros(3)
    t = position_control(v(1.0, 0, 0), Z3, Z3, Z3, Z3, PRM, vel_int, 0.01)
    acc = 0.95 * 1.0 * 1.8  # MPC_XY_P * e * MPC_XY_VEL_P_ACC
    assert t == pytest.approx(acceleration_to_thrust(acc, 0.0, 0.0, PRM))
    assert vel_int == pytest.approx([0.95 * 0.4 * 0.01, 0.0, 0.0])  # MPC_XY_VEL_I_ACC


def test_velocity_feedforward_and_limits():
    vel_int = np.zeros(3)
    a = position_control(Z3, v(0.5, 0, 0), Z3, Z3, Z3, PRM, vel_int, 0.01)
    assert a == pytest.approx(acceleration_to_thrust(1.8 * 0.5, 0.0, 0.0, PRM))
    vel_int[:] = 0.0
    # 100 m below the setpoint, climbing at 2.9 m/s: vel_sp is limited to MPC_Z_VEL_MAX_UP
    up = position_control(v(0, 0, -100.0), Z3, Z3, v(0, 0, -2.9), Z3, PRM, vel_int, 0.01)
    assert up == pytest.approx(acceleration_to_thrust(0.0, 0.0, 4.0 * (-3.0 + 2.9), PRM))
    vel_int[:] = 0.0
    sat = position_control(v(0, 0, -100.0), Z3, Z3, Z3, Z3, PRM, vel_int, 0.01)
    assert sat[2] == pytest.approx(-1.0)  # collective saturated at MPC_THR_MAX


def test_vertical_integrator_is_frozen_at_minimum_thrust():
    vel_int = np.zeros(3)
    # climbing fast above the setpoint: thrust pinned at MPC_THR_MIN, wanting more down
    position_control(v(0, 0, 50.0), Z3, Z3, v(0, 0, -3.0), Z3, PRM, vel_int, 0.01)
    assert vel_int[2] == 0.0
    vel_int[:] = 0.0
    position_control(v(0, 0, 0.1), Z3, Z3, Z3, Z3, PRM, vel_int, 0.01)
    assert vel_int[2] > 0.0


def test_thrust_to_attitude_aligns_body_z_and_yaw():
    q0, q1, q2, q3, t = thrust_to_attitude(0.0, 0.0, -0.6, 0.7)
    assert t == pytest.approx(0.6)
    np.testing.assert_allclose([q0, q1, q2, q3], euler321_to_quat(0.0, 0.0, 0.7), atol=1e-12)
    q0, q1, q2, q3, _ = thrust_to_attitude(0.1, 0.0, -0.6, 0.0)
    # tilted forward (nose down) to accelerate north
    assert q2 < 0.0 and abs(q1) < 1e-12


def test_attitude_control_small_errors_and_yaw_weight():
    level = np.array(euler321_to_quat(0.0, 0.0, 0.0))
    r = attitude_control(level, np.array(euler321_to_quat(0.01, 0.0, 0.0)), PRM)
    assert r == pytest.approx((6.5 * 0.01, 0.0, 0.0), rel=1e-3, abs=1e-9)
    r = attitude_control(level, np.array(euler321_to_quat(0.0, 0.0, 0.02)), PRM)
    # MC_YAW_P is divided by MC_YAW_WEIGHT and the yaw error scaled by it: net MC_YAW_P
    assert r[2] == pytest.approx(2.8 * 0.02, rel=1e-3)
    r = attitude_control(level, np.array(euler321_to_quat(1.0, 0.0, 0.0)), PRM)
    assert r[0] == pytest.approx(math.radians(220.0))  # MC_ROLLRATE_MAX


def test_rate_control_p_i_d_and_limits():
    ri, sat0 = np.zeros(3), np.zeros(3)
    out = rate_control(v(0.1, 0, 0), Z3, v(0, 2.0, 0), PRM, ri, sat0, sat0, 0.002)
    assert out[0] == pytest.approx(0.15 * 0.1)
    assert out[1] == pytest.approx(-0.003 * 2.0)  # D on the measured angular acceleration
    assert ri[0] == pytest.approx(0.2 * 0.1 * 0.002 * (1 - (0.1 / math.radians(400)) ** 2))
    ri[:] = [0.299, 0, 0]
    rate_control(v(1.0, 0, 0), Z3, Z3, PRM, ri, sat0, sat0, 0.1)
    assert ri[0] == pytest.approx(0.30)  # PX4 v1.15 clamps at MC_RR_INT_LIM
    ri[:] = 0.0
    rate_control(v(0.1, 0, 0), Z3, Z3, PRM, ri, v(1, 0, 0), sat0, 0.002)
    assert ri[0] == 0.0  # saturated positive: no integration upwards


def test_allocation_hover_roll_and_saturation():
    mix = X500.rotors.normalized_mixer()
    u, sp, sn = np.zeros(4), np.zeros(3), np.zeros(3)
    allocate(0.6, 0.0, 0.0, 0.0, mix, u, sp, sn)
    np.testing.assert_allclose(u, 0.6)
    allocate(0.6, 0.1, 0.0, 0.0, mix, u, sp, sn)
    np.testing.assert_allclose(u, 0.6 + 0.1 * mix[:, 1])
    allocate(0.95, 0.2, 0.0, 0.0, mix, u, sp, sn)
    assert u.max() <= 1.0 + 1e-12 and u.min() >= 0.0
    np.testing.assert_allclose(u.max() - u.min(), 2 * 0.2 * math.sqrt(0.5))  # thrust shifted
    allocate(0.6, 0.0, 0.0, 2.0, mix, u, sp, sn)
    assert sp[2] == 1.0 and u.max() <= 1.0 and u.min() >= 0.0  # yaw scaled to fit


def test_allocation_never_raises_thrust_at_low_throttle():
    """Airmode off (PX4's default): a roll command near minimum thrust is scaled down and
    flagged; the collective is not raised to make room."""
    mix = X500.rotors.normalized_mixer()
    u, sp, sn = np.zeros(4), np.zeros(3), np.zeros(3)
    allocate(0.12, 0.3, 0.0, 0.0, mix, u, sp, sn)
    assert u.mean() == pytest.approx(0.12)
    assert u.min() >= 0.0 and sp[0] == 1.0
    np.testing.assert_allclose(u.max() - u.min(), 2 * 0.12)  # roll scaled to what fits


def fly(mission, params, seconds=20.0, **kw):
    sc = TargetScenario(load_mission(mission), X500, duration_s=seconds, settle_s=0.0, **kw)
    return fly_target(sc, TargetController("px4", ControllerKind.PX4, params), seed=0)


def test_closed_loop_hovers_at_the_hover_thrust(tmp_path):
    p = tmp_path / "hover.toml"
    p.write_text("[trajectory]\nkind='waypoints'\npoints_m=[[0,0,0]]\n")
    run = fly(str(p), px4_defaults(X500.px4_airframe), 20.0)
    assert run.stable
    late = run.t > 10.0
    assert np.abs(run.position[late]).max() < 0.05
    fraction = run.thrust[late].mean() / (X500.rotors.count * X500.rotors.max_thrust_per_rotor_n)
    assert fraction == pytest.approx(X500.hover_thrust_fraction, abs=0.005)


def test_closed_loop_step_overshoots_at_most_20_percent(tmp_path):
    p = tmp_path / "step.toml"
    p.write_text("[trajectory]\nkind='waypoints'\npoints_m=[[1,0,0]]\n")
    run = fly(str(p), px4_defaults(X500.px4_airframe), 15.0)
    assert run.stable
    x = run.position[:, 0]
    assert x.max() <= 1.2
    assert abs(x[-1] - 1.0) < 0.05


def test_parameter_vector_refuses_unknown_and_non_finite_but_stores_out_of_range():
    with pytest.raises(ValueError, match="MPC_FOO: not a parameter"):
        parameter_vector({"MPC_FOO": 1.0})
    with pytest.raises(ValueError, match="MC_ROLL_P = nan is not finite"):
        parameter_vector({"MC_ROLL_P": float("nan")})
    assert parameter_vector({"MPC_XY_VEL_P_ACC": 0.9})[2] == 0.9  # PX4 stores it too
    assert PX4_PARAMETERS["MC_ROLL_P"].default == 6.5
