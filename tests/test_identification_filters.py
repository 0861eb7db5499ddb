"""identify's filters against scipy.signal, the field's reference: the fit writes them in
numpy (scipy.signal's import alone was most of identify's time budget), so each is checked
here against the scipy function it stands for."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from rcac_companion.identification.fits import (
    Grid,
    _lag,
    _shift,
    biquad_filter,
    butterworth2,
    recursion,
)


@pytest.mark.parametrize("cutoff_hz, fs", [(30.0, 250.0), (5.0, 100.0), (40.0, 500.0),
                                           (20.0, 50.0)])
def test_butterworth2_is_scipys_butter(cutoff_hz, fs):
    b, a = scipy.signal.butter(2, cutoff_hz, fs=fs)
    b0, b1, b2, a1, a2 = butterworth2(cutoff_hz, fs)
    np.testing.assert_allclose([b0, b1, b2], b, rtol=1e-12)
    np.testing.assert_allclose([1.0, a1, a2], a, rtol=1e-12)


@pytest.mark.parametrize("shape", [(2000,), (1500, 3)])
def test_biquad_filter_is_lfilter_started_at_rest_on_the_first_value(shape):
    rng = np.random.default_rng(3)
    x = np.cumsum(rng.standard_normal(shape), axis=0) + 5.0
    coef = butterworth2(30.0, 250.0)
    b, a = np.array(coef[:3]), np.array([1.0, *coef[3:]])
    zi = scipy.signal.lfilter_zi(b, a)
    zi = zi[:, None] * x[0][None, :] if x.ndim == 2 else zi * x[0]
    expected, _ = scipy.signal.lfilter(b, a, x, axis=0, zi=zi)
    np.testing.assert_allclose(biquad_filter(coef, x), expected, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("a", [0.5, 0.98, 0.9995, 0.3 + 0.4j])
def test_recursion_is_a_first_order_lfilter(a):
    rng = np.random.default_rng(7)
    v = rng.standard_normal(3000) + (1j * rng.standard_normal(3000) if isinstance(a, complex)
                                     else 0.0)
    expected, _ = scipy.signal.lfilter([1.0], [1.0, -a], v, zi=[a * 0.7])
    np.testing.assert_allclose(recursion(a, v, 0.7), expected, rtol=1e-9, atol=1e-9)


def test_the_motor_lag_is_exact_for_a_piecewise_linear_command():
    # a first-order lag tau s' = x - s driven by x linear between samples: lsim with linear
    # interpolation of the input is exact there
    h, tau = 0.004, 0.05
    t = np.arange(0.0, 2.0, h)
    rng = np.random.default_rng(11)
    x = np.repeat(rng.uniform(0.3, 0.7, t.size // 25 + 1), 25)[:t.size]
    grid = Grid(t=t, h=h, segments=[(0, t.size)])
    _, expected, _ = scipy.signal.lsim(([1.0], [tau, 1.0]), x, t, X0=[x[0] * tau],
                                       interp=True)
    np.testing.assert_allclose(_lag(grid, x, tau), expected, rtol=1e-6, atol=1e-9)


@pytest.mark.parametrize("delay", [0.0, 0.004, 0.0103, 0.0216])
def test_the_delay_shift_is_x_at_t_minus_delay_per_segment(delay):
    """x(t - delay), linear between samples (exact for a ramp), held at each segment's first
    value until the delay has passed; two segments, each shifted on its own."""
    h = 0.004
    t = np.arange(0.0, 2.0, h)
    x = np.column_stack([3.0 + 2.0 * t, -1.0 + 0.5 * t])
    grid = Grid(t=t, h=h, segments=[(0, 200), (200, t.size)])
    out = _shift(grid, x, delay)
    for a, b in grid.segments:
        tt = t[a:b]
        want = np.column_stack([3.0 + 2.0 * np.maximum(tt - delay, tt[0]),
                                -1.0 + 0.5 * np.maximum(tt - delay, tt[0])])
        late = tt - delay >= tt[0] - 1e-12  # past the hold at the segment's start
        np.testing.assert_allclose(out[a:b][late], want[late], rtol=0, atol=1e-9)
        np.testing.assert_allclose(out[a:b][~late], x[a][None, :].repeat((~late).sum(), 0),
                                   rtol=0, atol=1e-12)
