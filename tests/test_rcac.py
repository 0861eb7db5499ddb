"""CT-RCAC: the filter realization, the minimizer, the recursive form, and bad filters."""

import numpy as np
import pytest
import scipy.signal
from scipy.integrate import solve_ivp

from rcac_companion.learning.rcac import CTRCAC, NotStrictlyProperError, realize_filter


def signals(t, n):
    """Smooth, persistently exciting data: z(t), Phi(t) (n entries), u(t)."""
    phi = np.array([np.sin((k + 1) * 0.7 * t + k) + 0.3 * np.cos(0.31 * t * (k + 2))
                    for k in range(n)])
    z = np.cos(1.3 * t) + 0.2 * np.sin(0.4 * t)
    u = 0.5 * np.sin(0.9 * t + 0.2)
    return z, phi, u


def run_open_loop(loop: CTRCAC, t_end=20.0, rtol=1e-11):
    def f(t, x):
        z, phi, u = signals(t, loop.n_gains)
        return loop.derivative(x, z, phi, u)

    return solve_ivp(f, (0.0, t_end), loop.initial_state(), method="DOP853", rtol=rtol,
                     atol=1e-12, dense_output=True)


@pytest.mark.parametrize("num, den", [([1.0], [1.0, 0.5]), ([1.0], [1.0, 4.5, 4.5]),
                                      ([2.0, 1.0], [1.0, 3.0, 2.5, 0.8])])
def test_filter_realization_matches_scipy_lsim(num, den):
    loop = CTRCAC(1, num, den, r_z=1.0, r_theta=1.0)
    sol = run_open_loop(loop, t_end=15.0)
    t = np.linspace(0.0, 15.0, 3001)
    phi = np.array([signals(ti, 1)[1][0] for ti in t])
    _, y_ref, _ = scipy.signal.lsim((num, den), phi, t, interp=True)
    ours = np.array([loop.filtered(sol.sol(ti))[0][0] for ti in t])
    # lsim holds the input linearly between samples; agreement is to its discretization
    np.testing.assert_allclose(ours, y_ref, atol=2e-6 * max(1.0, np.max(np.abs(y_ref))))


def test_filter_dc_gain_and_order():
    r = realize_filter([3.0], [1.0, 4.5, 4.5])
    assert r.order == 2
    assert -r.c @ np.linalg.solve(r.a, r.b) == pytest.approx(3.0 / 4.5)


@pytest.mark.parametrize("seed", range(12))
def test_realization_is_scipys_tf2ss_bit_for_bit(seed):
    """Our controllable canonical form is scipy.signal.tf2ss's, float for float (the gains of
    every run depend on it), on random stable filters of order 1-6 with a leading
    denominator coefficient != 1; and its transfer function is num/den at test points."""
    rng = np.random.default_rng(seed)
    order = int(rng.integers(1, 7))
    poles = -rng.uniform(0.1, 50.0, order) + 0j
    den = np.real(np.poly(poles)) * rng.uniform(0.2, 5.0)
    num = rng.normal(size=int(rng.integers(1, order + 1)))
    r = realize_filter(num, den)
    a, b, c, d = scipy.signal.tf2ss(num, den)
    assert np.all(np.isfinite(r.a))
    np.testing.assert_array_equal(r.a, a)
    np.testing.assert_array_equal(r.b, b[:, 0])
    np.testing.assert_array_equal(r.c, c[0])
    assert d[0, 0] == 0.0
    for s in (0.3j, 1.0 + 2.0j, 7.0):
        h = r.c @ np.linalg.solve(s * np.eye(order) - r.a, r.b)
        assert h == pytest.approx(np.polyval(num, s) / np.polyval(den, s), rel=1e-9)


@pytest.mark.parametrize("num, den, match", [
    ([1.0, 0.0], [1.0, 2.0], "not strictly proper"),
    ([1.0], [2.0], "not strictly proper"),
    ([0.0, 1.0, 1.0], [0.0, 1.0, 1.0], "not strictly proper"),
])
def test_not_strictly_proper_is_refused(num, den, match):
    with pytest.raises(NotStrictlyProperError, match=match):
        realize_filter(num, den)


@pytest.mark.parametrize("num, den, match", [
    ([1.0], [1.0, -0.5], "negative real part"),
    ([1.0], [1.0, 0.0], "negative real part"),
    ([float("nan")], [1.0, 1.0], "finite"),
    ([], [1.0, 1.0], "non-empty"),
])
def test_bad_filters_are_refused(num, den, match):
    with pytest.raises(ValueError, match=match):
        realize_filter(num, den)


@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_gains_minimize_the_cost(n):
    """theta* is a stationary point of J and every perturbation costs more; the paper's
    printed formula (P b with b' = 2 Phi_f' R_z (z - u_f)) gives -2 theta*, which does not."""
    loop = CTRCAC(n, [1.0], [1.0, 2.0], r_z=3.0, r_theta=np.linspace(0.5, 2.0, n))
    x = run_open_loop(loop).y[:, -1]
    theta = loop.gains(x)
    j0 = loop.cost(x, theta)
    a = loop.information(x)
    _, beta, _ = loop._split(x)
    np.testing.assert_allclose(2 * (a @ theta + beta), 0.0, atol=1e-9 * np.abs(beta).max())
    rng = np.random.default_rng(1)
    for _ in range(20):
        d = rng.normal(size=n) * 0.1
        assert loop.cost(x, theta + d) > j0
        # quadratic: the increase is exactly d' A d
        assert loop.cost(x, theta + d) - j0 == pytest.approx(d @ a @ d, rel=1e-8)
    paper = loop.covariance(x) @ (2 * beta)
    np.testing.assert_allclose(paper, -2 * theta, rtol=1e-10)
    assert loop.cost(x, paper) > j0


def test_gains_equal_least_squares_on_dense_samples():
    """The integrals the state holds are those of the data: a direct least-squares solve of
    J over densely sampled data (trapezoid rule) gives the same theta."""
    loop = CTRCAC(3, [1.0], [1.0, 4.5, 4.5], r_z=1e2, r_theta=[1.0, 10.0, 100.0])
    sol = run_open_loop(loop)
    t = np.linspace(0.0, 20.0, 40001)
    w = np.full(t.size, t[1] - t[0])
    w[[0, -1]] *= 0.5
    rows, rhs = [], []
    for ti, wi in zip(t, w):
        x = sol.sol(ti)
        phi_f, u_f = loop.filtered(x)
        z = signals(ti, 3)[0]
        rows.append(np.sqrt(wi * loop.r_z) * phi_f)
        rhs.append(-np.sqrt(wi * loop.r_z) * (z - u_f))
    a = np.vstack([np.array(rows), np.diag(np.sqrt(loop.r_theta))])
    b = np.concatenate([rhs, np.zeros(3)])
    theta_ls = np.linalg.lstsq(a, b, rcond=None)[0]
    np.testing.assert_allclose(loop.gains(sol.y[:, -1]), theta_ls, rtol=1e-6)


def test_matches_recursive_covariance_form():
    """P' = -P Phi_f' R_z Phi_f P, theta' = -P Phi_f' R_z (z + Phi_f theta - u_f) with
    P(0) = R_theta^-1, theta(0) = 0 reaches the same gains."""
    n = 3
    loop = CTRCAC(n, [1.0], [1.0, 0.5], r_z=10.0, r_theta=[2.0, 5.0, 1.0])
    nx = loop.state_size

    def f(t, y):
        x, p, th = y[:nx], y[nx:nx + n * n].reshape(n, n), y[nx + n * n:]
        z, phi, u = signals(t, n)
        dx = loop.derivative(x, z, phi, u)
        phi_f, u_f = loop.filtered(x)
        dp = -p @ np.outer(phi_f, phi_f) * loop.r_z @ p
        dth = -p @ phi_f * loop.r_z * (z + phi_f @ th - u_f)
        return np.concatenate([dx, dp.ravel(), dth])

    y0 = np.concatenate([loop.initial_state(), np.diag(1 / loop.r_theta).ravel(), np.zeros(n)])
    sol = solve_ivp(f, (0.0, 20.0), y0, method="DOP853", rtol=1e-11, atol=1e-12)
    x_end = sol.y[:nx, -1]
    np.testing.assert_allclose(sol.y[nx + n * n:, -1], loop.gains(x_end), rtol=1e-6)
    np.testing.assert_allclose(sol.y[nx:nx + n * n, -1].reshape(n, n), loop.covariance(x_end),
                               rtol=1e-6, atol=1e-12)


def test_initial_state_has_zero_gains_and_p0():
    loop = CTRCAC(3, [1.0], [1.0, 2.0], r_z=1e4, r_theta=1e3)
    x = loop.initial_state()
    assert loop.gains(x).tolist() == [0.0, 0.0, 0.0]
    np.testing.assert_allclose(loop.covariance(x), np.eye(3) * 1e-3)
    assert loop.cost(x) == 0.0


@pytest.mark.parametrize("kwargs, match", [
    (dict(n_gains=0), "positive integer"),
    (dict(r_z=0.0), "R_z must be positive"),
    (dict(r_theta=[1.0, -1.0, 1.0]), "R_theta must be positive"),
])
def test_bad_settings_are_refused(kwargs, match):
    args = dict(n_gains=3, gf_num=[1.0], gf_den=[1.0, 1.0], r_z=1.0, r_theta=1.0) | kwargs
    with pytest.raises(ValueError, match=match):
        CTRCAC(**args)
