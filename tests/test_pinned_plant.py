"""The target plant's forces on a tilted, yawed vehicle flying backwards in wind, against
Newton's law written out with scipy's rotations (not the plant's own matrices), and the
ESC command against the x500's published speed range."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sim.target_plant import hover_state, plant_derivative, plant_parameters, rotor_command
from sim.vehicles import X500

P, XY, DIR = plant_parameters(X500)


def test_drag_is_body_axis_linear_plus_quadratic_on_the_air_velocity():
    """F = R (-D_lin v_b - D_quad |v_b| v_b), v_b = R' (v - wind): checked at 0.4 rad
    roll, -0.3 pitch, 2.0 yaw, the air velocity (-1.2, 0.8, -0.6) m/s in body axes."""
    att = Rotation.from_euler("ZYX", [2.0, -0.3, 0.4])
    x = hover_state(X500)
    xq, yq, zq, wq = att.as_quat()
    x[6:10] = (wq, xq, yq, zq)
    wind = np.array([0.5, -0.4, 0.2])
    x[3:6] = att.apply([-1.2, 0.8, -0.6]) + wind
    dx = np.empty_like(x)
    plant_derivative(x, x[13:].copy(), wind, P, XY, DIR, dx)
    assert np.all(np.isfinite(dx))
    rot = att.as_matrix()
    v_b = rot.T @ (x[3:6] - wind)
    lin = np.array(X500.drag.linear_n_per_m_s)
    quad = np.array(X500.drag.quadratic_n_per_m2_s2)
    drag = rot @ (-lin * v_b - quad * np.linalg.norm(v_b) * v_b)
    thrust = X500.rotors.thrust_coefficient * float(np.sum(x[13:] ** 2))
    acc = np.array([0.0, 0.0, X500.gravity_m_s2]) + (-thrust * rot[:, 2] + drag) / X500.mass_kg
    np.testing.assert_allclose(v_b, [-1.2, 0.8, -0.6], atol=1e-12)
    np.testing.assert_allclose(dx[3:6], acc, rtol=1e-12, atol=1e-12)


def test_esc_command_asks_w_max_sqrt_u_above_idle():
    """Quadratic model: u -> w = w_max sqrt(u) (thrust u F_max), never below idle 150 rad/s."""
    assert rotor_command(0.25, P) == pytest.approx(500.0)
    assert rotor_command(0.81, P) == pytest.approx(900.0)
    assert rotor_command(0.01, P) == 150.0  # 100 rad/s asked, idle holds
    f_max = X500.rotors.thrust_coefficient * 1000.0 ** 2
    w = rotor_command(0.36, P)
    assert X500.rotors.thrust_coefficient * w * w == pytest.approx(0.36 * f_max)


def test_rotor_torques_by_hand_on_unequal_rotors():
    """tau_x = -sum y_i F_i, tau_y = sum x_i F_i, tau_z = sum dir_i c_m F_i (FRD)."""
    from sim.target_plant import rotor_wrench

    x = hover_state(X500)
    x[13:] = (500.0, 900.0, 600.0, 700.0)
    f = X500.rotors.thrust_coefficient * x[13:] ** 2
    pos = np.array(X500.rotors.positions_m)
    t, tx, ty, tz = rotor_wrench(x, P, XY, DIR)
    assert t == pytest.approx(f.sum(), rel=1e-12)
    assert tx == pytest.approx(-np.sum(pos[:, 1] * f), rel=1e-12)
    assert ty == pytest.approx(np.sum(pos[:, 0] * f), rel=1e-12)
    assert tz == pytest.approx(0.016 * np.sum(np.array([1, 1, -1, -1]) * f), rel=1e-12)
    assert abs(tx) > 0.1 and abs(ty) > 0.1 and abs(tz) > 0.01
    assert math.isfinite(t)
