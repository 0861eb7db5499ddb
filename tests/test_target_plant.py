"""The target plant, sensors, wind and environment against closed forms and scipy."""

import math

import numpy as np
import pytest
import scipy.signal

from sim.environment import TargetEnvironment
from sim.sensors import SensorProfile, biquad
from sim.target_plant import (
    hover_state,
    plant_derivative,
    plant_parameters,
    plant_step,
    rotor_wrench,
)
from sim.vehicles import PAPER, X500
from sim.wind import WindProfile, wind_series

P, XY, DIR = plant_parameters(X500)
CALM = np.zeros(3)


def step_many(x, w_cmd, n, h=1e-3, wind=CALM):
    work = np.empty((5, x.size))
    for _ in range(n):
        plant_step(x, h, np.asarray(w_cmd, float), wind, P, XY, DIR, work)
    return x


def test_hover_state_is_an_equilibrium():
    x = hover_state(X500, (1.0, 2.0, -3.0))
    dx = np.empty_like(x)
    plant_derivative(x, x[13:].copy(), CALM, P, XY, DIR, dx)
    np.testing.assert_allclose(dx, 0.0, atol=1e-12)
    step_many(x, x[13:].copy(), 2000)
    np.testing.assert_allclose(x[:3], [1.0, 2.0, -3.0], atol=1e-9)


def test_rotor_wrench_matches_the_effectiveness_matrix():
    x = hover_state(X500)
    x[13:] = [700.0, 720.0, 690.0, 710.0]
    forces = X500.rotors.thrust_coefficient * x[13:] ** 2
    np.testing.assert_allclose(rotor_wrench(x, P, XY, DIR), X500.rotors.effectiveness() @ forces,
                               rtol=1e-12)


@pytest.mark.parametrize("target, tau", [(900.0, X500.rotors.time_constant_up_s),
                                         (300.0, X500.rotors.time_constant_down_s)])
def test_motor_lag_is_first_order_with_up_and_down_constants(target, tau):
    x = hover_state(X500)
    w0 = x[13]
    step_many(x, [target] * 4, 30)  # 30 ms; leaves the hover quickly but rotors are decoupled
    expected = target + (w0 - target) * math.exp(-0.030 / tau)
    np.testing.assert_allclose(x[13:], expected, rtol=1e-7)  # RK4 at h / tau = 0.08


def test_motor_speed_saturates():
    x = step_many(hover_state(X500), [5000.0] * 4, 300)
    np.testing.assert_allclose(x[13:], X500.rotors.speed_max_rad_s)


def test_drag_opposes_airspeed_linearly_and_quadratically():
    x = hover_state(X500)
    x[3] = 2.0  # 2 m/s north, level, yaw 0: body x = north
    dx = np.empty_like(x)
    plant_derivative(x, x[13:].copy(), CALM, P, XY, DIR, dx)
    drag = X500.drag
    expected = -(drag.linear_n_per_m_s[0] * 2.0 + drag.quadratic_n_per_m2_s2[0] * 4.0)
    assert dx[3] == pytest.approx(expected / X500.mass_kg, rel=1e-12)
    plant_derivative(x, x[13:].copy(), np.array([2.0, 0.0, 0.0]), P, XY, DIR, dx)
    assert abs(dx[3]) < 1e-12  # moving with the wind: no airspeed, no drag


def test_mixer_normalization_and_torque_per_unit():
    mix = X500.rotors.normalized_mixer()
    np.testing.assert_allclose(np.abs(mix[:, 1:3]), math.sqrt(0.5), rtol=1e-12)
    np.testing.assert_allclose(np.abs(mix[:, 3]), 1.0)
    np.testing.assert_allclose(mix[:, 0], 1.0)
    r = X500.rotors
    roll, pitch, yaw = r.torque_per_unit_nm()
    assert roll == pytest.approx(2 * r.arm_length_m * r.max_thrust_per_rotor_n, rel=1e-12)
    assert pitch == pytest.approx(roll)
    assert yaw == pytest.approx(4 * r.moment_ratio_m * r.max_thrust_per_rotor_n, rel=1e-12)
    # each unit command gives torque about its own axis only
    tau = r.effectiveness()[1:] @ (mix[:, 1:] * r.max_thrust_per_rotor_n)
    np.testing.assert_allclose(tau - np.diag(np.diag(tau)), 0.0, atol=1e-12)


def test_mixer_on_an_asymmetric_frame_is_decoupled_with_equal_roll_and_pitch_torque():
    """PX4 normalizes roll and pitch with one shared scale (the paper's vehicle has Iris's
    asymmetric hubs)."""
    r = PAPER.rotors
    mix = r.normalized_mixer()
    tau = r.effectiveness() @ (mix * r.max_thrust_per_rotor_n)
    np.testing.assert_allclose(tau[1:, 1:] - np.diag(np.diag(tau[1:, 1:])), 0.0, atol=1e-9)
    np.testing.assert_allclose(tau[1:, 0], 0.0, atol=1e-9)  # collective: no torque
    roll, pitch, _ = r.torque_per_unit_nm()
    assert roll == pytest.approx(pitch)
    assert np.abs(mix[:, 1:3]).max() == pytest.approx(math.sqrt(0.5), rel=0.3)


def test_hover_fractions():
    assert X500.hover_thrust_fraction == pytest.approx(0.592, abs=1e-3)  # vehicles.md: 0.59
    assert 0.5 < PAPER.hover_thrust_fraction < 0.6


def test_gyro_filter_matches_scipy():
    sens = SensorProfile(gyro_cutoff_hz=30.0)
    coef = sens.gyro_filter(500.0)
    x = np.random.default_rng(3).standard_normal(2000)
    state = np.zeros((1, 2))
    ours = np.array([biquad(coef, state, 0, v) for v in x])
    sos = scipy.signal.butter(2, 30.0, fs=500.0, output="sos")
    np.testing.assert_allclose(ours, scipy.signal.sosfilt(sos, x), atol=1e-12)
    assert sens.gyro_filter(40.0).tolist() == [1.0, 0.0, 0.0, 0.0, 0.0]  # above Nyquist: off


def test_wind_gusts_have_the_stated_statistics_and_are_seeded():
    prof = WindProfile(mean_ned_m_s=(1.0, 0.0, 0.0), gust_std_m_s=0.5, gust_time_constant_s=0.5)
    w = wind_series(prof, 200_000, 0.01, np.random.default_rng(7))
    assert w[:, 0].mean() == pytest.approx(1.0, abs=0.03)
    np.testing.assert_allclose(w.std(axis=0), 0.5, rtol=0.05)
    g = w[:, 1]
    assert np.corrcoef(g[:-1], g[1:])[0, 1] == pytest.approx(math.exp(-0.01 / 0.5), abs=0.01)
    np.testing.assert_array_equal(w, wind_series(prof, 200_000, 0.01, np.random.default_rng(7)))
    assert np.all(wind_series(WindProfile(), 10, 0.01, np.random.default_rng(0)) == 0.0)


def test_environment_rates_must_divide():
    env = TargetEnvironment()
    steps = (env.rate_every, env.attitude_every, env.position_every, env.delay_steps)
    assert steps == (2, 2, 5, 10)
    with pytest.raises(ValueError, match=r"rate_loop_hz \(400 Hz\) must divide physics_hz"):
        TargetEnvironment(rate_loop_hz=400.0)
    with pytest.raises(ValueError, match="position_loop_hz"):
        TargetEnvironment(position_loop_hz=300.0)
