"""CT-RCAC's cost pinned to its definition (rcac.py docstring, method.md section 3):

    J(t, theta) = int_0^t R_z (z + Phi_f theta - u_f)^2 dtau + theta' R_theta theta

accumulated here sample by sample beside the block's own state, with R_z != 1 and an
R_theta that differs per gain, so a dropped weight shows (the minimizer alone does not
see the constant term c of J)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rcac_companion.learning.rcac import CTRCAC


def test_cost_is_the_weighted_integral_of_the_retrospective_error():
    loop = CTRCAC(3, [1.0], [1.0, 1.5], r_z=7.0, r_theta=[0.5, 2.0, 4.0])
    x = loop.initial_state()
    dt, seen = 1e-3, []
    thetas = [np.zeros(3), np.array([0.3, -0.2, 0.1]), np.array([-1.0, 0.5, 2.0])]
    sums = np.zeros(len(thetas))
    for k in range(5000):
        t = k * dt
        z, phi = math.sin(1.3 * t) + 0.2, np.array([math.cos(t), 0.5 * t, math.sin(2.1 * t)])
        u = 0.4 * math.cos(0.7 * t)
        phi_f, u_f = loop.filtered(x)
        for j, th in enumerate(thetas):  # forward Euler, as the state is stepped below
            sums[j] += dt * loop.r_z * (z + phi_f @ th - u_f) ** 2
        x = x + dt * loop.derivative(x, z, phi, u)
        seen.append(phi_f)
    assert np.all(np.isfinite(x)) and np.abs(np.array(seen)).max() > 0.1  # data, not zeros
    for j, th in enumerate(thetas):
        expected = sums[j] + th @ np.diag(loop.r_theta) @ th
        assert loop.cost(x, th) == pytest.approx(expected, rel=1e-9)
    theta_star = loop.gains(x)
    assert loop.cost(x) == pytest.approx(loop.cost(x, theta_star))
    assert all(loop.cost(x) < loop.cost(x, th) for th in thetas)


def test_covariance_is_the_inverse_information_with_the_diagonal_once():
    loop = CTRCAC(3, [1.0], [1.0, 2.0], r_z=3.0, r_theta=[1.0, 2.0, 3.0])
    x = loop.initial_state()
    for k in range(2000):
        t = k * 1e-3
        x = x + 1e-3 * loop.derivative(x, math.sin(t), [1.0, math.cos(3 * t), t], 0.1)
    y = loop.initial_state()  # rebuild A = R_theta + int R_z Phi_f' Phi_f from the same steps
    a = np.diag(loop.r_theta).astype(float)
    for k in range(2000):
        t = k * 1e-3
        phi_f, _ = loop.filtered(y)
        a += 1e-3 * loop.r_z * np.outer(phi_f, phi_f)
        y = y + 1e-3 * loop.derivative(y, math.sin(t), [1.0, math.cos(3 * t), t], 0.1)
    np.testing.assert_allclose(loop.information(x), a, rtol=1e-10)
    np.testing.assert_allclose(loop.covariance(x) @ a, np.eye(3), atol=1e-9)
