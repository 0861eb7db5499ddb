"""The ideal 12-dof model against closed forms and invariants."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from sim.rigid_body import initial_state, rigid_body_derivative
from sim.rotations import quat_to_rotation, rotation_to_euler321
from sim.vehicles import PAPER, VehicleProfile, get_vehicle

M, (JXX, JYY, JZZ), G = PAPER.mass_kg, PAPER.inertia_kg_m2, PAPER.gravity_m_s2


def integrate(x0, thrust, torque, t_end, inertia=(JXX, JYY, JZZ)):
    def f(t, x):
        dx = np.empty(13)
        rigid_body_derivative(x, 0, thrust, *torque, M, *inertia, G, dx)
        return dx

    return solve_ivp(f, (0.0, t_end), x0, method="DOP853", rtol=1e-12, atol=1e-12,
                     dense_output=True)


def test_free_fall_matches_closed_form():
    sol = integrate(initial_state(velocity_ned_m_s=(1.0, 0.0, -2.0)), 0.0, (0, 0, 0), 3.0)
    t = 3.0
    np.testing.assert_allclose(sol.y[0:3, -1], [1.0 * t, 0.0, -2.0 * t + 0.5 * G * t * t],
                               rtol=1e-10)
    np.testing.assert_allclose(sol.y[3:6, -1], [1.0, 0.0, -2.0 + G * t], rtol=1e-10)


def test_exact_thrust_hover_stays_put():
    sol = integrate(initial_state(position_ned_m=(0.5, -1.0, -2.0)), M * G, (0, 0, 0), 10.0)
    np.testing.assert_allclose(sol.y[0:6, -1], [0.5, -1.0, -2.0, 0, 0, 0], atol=1e-10)


def test_thrust_acts_along_body_minus_z_when_tilted():
    """Rolled by phi, thrust T pushes along +east (FRD body -z tilts toward +y)."""
    phi = 0.3
    x = initial_state(quaternion=(np.cos(phi / 2), np.sin(phi / 2), 0.0, 0.0))
    dx = np.empty(13)
    rigid_body_derivative(x, 0, 10.0, 0.0, 0.0, 0.0, M, JXX, JYY, JZZ, G, dx)
    # R e3 = (0, -sin phi, cos phi), so F = -T R e3 = (0, T sin phi, -T cos phi)
    np.testing.assert_allclose(dx[3:6], [0.0, 10.0 / M * np.sin(phi), G - 10.0 / M * np.cos(phi)],
                               atol=1e-12)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_pure_torque_spin_up(axis):
    """Constant torque about one principal axis from rest: w = tau t / J, angle = tau t^2 / 2J."""
    tau = np.zeros(3)
    tau[axis] = 0.02
    t = 1.5
    sol = integrate(initial_state(), 0.0, tuple(tau), t)
    j = (JXX, JYY, JZZ)[axis]
    w = np.zeros(3)
    w[axis] = tau[axis] * t / j
    np.testing.assert_allclose(sol.y[10:13, -1], w, rtol=1e-10, atol=1e-12)
    r = quat_to_rotation(*sol.y[6:10, -1])
    angles = rotation_to_euler321(r[0], r[3], r[6], r[7], r[8])
    expected = tau[axis] * t * t / (2 * j)
    assert angles[axis] == pytest.approx(expected, rel=1e-9)


@settings(max_examples=20, deadline=None)
@given(st.lists(st.floats(-4, 4), min_size=3, max_size=3))
def test_torque_free_tumble_conserves_energy_momentum_and_orthonormality(w0):
    inertia = (0.02, 0.03, 0.05)  # three distinct moments: a genuine tumble
    x0 = initial_state(rates_frd_rad_s=tuple(w0))
    sol = integrate(x0, 0.0, (0.0, 0.0, 0.0), 20.0, inertia)
    jw0 = np.array(inertia) * w0
    energy0 = 0.5 * np.dot(w0, jw0)
    for x in sol.y.T[:: max(1, sol.y.shape[1] // 20)]:
        w = x[10:13]
        jw = np.array(inertia) * w
        assert 0.5 * np.dot(w, jw) == pytest.approx(energy0, rel=1e-8, abs=1e-12)
        r = np.array(quat_to_rotation(*x[6:10])).reshape(3, 3)
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
        # angular momentum is constant in the world frame
        np.testing.assert_allclose(r @ jw, jw0, atol=1e-7)
        assert np.linalg.norm(x[6:10]) == pytest.approx(1.0, abs=1e-9)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda q: np.linalg.norm(q) > 0.1),
       st.lists(st.floats(-10, 10), min_size=3, max_size=3))
def test_quaternion_rate_preserves_norm(q, w):
    x = initial_state(quaternion=tuple(q), rates_frd_rad_s=tuple(w))
    dx = np.empty(13)
    rigid_body_derivative(x, 0, 0.0, 0.0, 0.0, 0.0, M, JXX, JYY, JZZ, G, dx)
    assert abs(np.dot(x[6:10], dx[6:10])) < 1e-12


def test_vehicle_profiles_validate():
    assert get_vehicle("paper").mass_kg == 1.56
    with pytest.raises(ValueError,
                       match="unknown vehicle 'nope'; known vehicles: paper, sih-quadx, x500"):
        get_vehicle("nope")
    with pytest.raises(ValueError, match="mass_kg must be positive"):
        VehicleProfile("bad", 0.0, (1.0, 1.0, 1.0))
    with pytest.raises(ValueError, match="three positive moments"):
        VehicleProfile("bad", 1.0, (1.0, -1.0, 1.0))
