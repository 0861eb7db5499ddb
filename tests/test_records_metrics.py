"""Error statistics: time weighting, windows, masks, wrapping, and the zero-order hold, each
against a plain numpy computation written out here."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rcac_companion.records.attitude import (
    euler321_to_quaternion,
    quaternion_to_euler321,
    wrap_angle,
)
from rcac_companion.records.flight_log import hold
from rcac_companion.records.metrics import error_stats, sample_weights


def _midpoint_weights(t: list[float]) -> list[float]:
    """Half the interval to each neighbour, the ends their one interval (written as a loop)."""
    n = len(t)
    w = []
    for i in range(n):
        left = t[i] - t[i - 1] if i > 0 else t[1] - t[0]
        right = t[i + 1] - t[i] if i < n - 1 else t[-1] - t[-2]
        w.append(0.5 * (left + right))
    return w


def test_uniform_samples_give_the_plain_mean_rms_max_and_percentile():
    rng = np.random.default_rng(1)
    t = np.arange(6001) * 0.01
    e = rng.normal(size=(t.size, 4))
    s = error_stats(t, e, (10.0, 60.0))
    sel = t >= 10.0
    for j, axis in enumerate(("x", "y", "z")):
        assert s["rms"][axis] == pytest.approx(np.sqrt(np.mean(e[sel, j] ** 2)), rel=1e-12)
        assert s["max"][axis] == np.max(np.abs(e[sel, j]))
        assert s["p95"][axis] == np.percentile(np.abs(e[sel, j]), 95, method="inverted_cdf")
    assert s["rms"]["horizontal"] == pytest.approx(
        np.sqrt(np.mean(e[sel, 0] ** 2 + e[sel, 1] ** 2)), rel=1e-12)
    assert s["samples"] == sel.sum() and s["duration_s"] == pytest.approx(50.01)


def test_non_uniform_samples_are_time_weighted():
    rng = np.random.default_rng(2)
    t = np.cumsum(rng.uniform(0.001, 0.02, 3000))
    e = rng.normal(size=t.size) * (1.0 + (np.diff(t, prepend=t[0]) > 0.01))  # rate-correlated
    w = np.array(_midpoint_weights(t.tolist()))
    expected = math.sqrt(float(np.sum(w * e ** 2) / np.sum(w)))
    s = error_stats(t, e, labels=("x",))
    assert s["rms"]["x"] == pytest.approx(expected, rel=1e-12)
    assert abs(s["rms"]["x"] - np.sqrt(np.mean(e ** 2))) > 1e-3  # the plain mean differs
    order = np.argsort(np.abs(e))
    cum = np.cumsum(w[order])
    p95 = np.abs(e)[order][np.nonzero(cum >= 0.95 * cum[-1])[0][0]]
    assert s["p95"]["x"] == pytest.approx(p95)


def test_weights_come_from_the_whole_series_and_dropouts_are_capped():
    t = np.array([0.0, 0.1, 0.2, 0.3, 5.0, 5.1, 5.2])  # a 4.7 s dropout
    w = sample_weights(t)
    assert w[3] == pytest.approx(0.5 * (0.1 + 0.4)) and w[4] == pytest.approx(0.5 * (0.4 + 0.1))
    e = np.array([1.0, 1.0, 1.0, 1.0, 3.0, 3.0, 3.0])
    mask = np.array([True, True, False, True, True, True, True])
    s = error_stats(t, e, labels=("x",), mask=mask)
    ws = w[mask]
    assert s["rms"]["x"] == pytest.approx(math.sqrt(np.sum(ws * e[mask] ** 2) / ws.sum()))


def test_nan_samples_leave_only_their_axis_and_the_window_is_inclusive():
    t = np.arange(11, dtype=float)
    e = np.column_stack((np.arange(11.0), np.where(t < 5, np.nan, 2.0)))
    s = error_stats(t, e, (2.0, 8.0), labels=("x", "z"))
    assert s["samples_per_axis"] == {"x": 7, "z": 4}
    assert s["rms"]["x"] == pytest.approx(math.sqrt(np.mean(np.arange(2.0, 9.0) ** 2)))
    assert s["rms"]["z"] == 2.0 and s["samples"] == 7
    none = error_stats(t, e, (20.0, 30.0), labels=("x", "z"))
    assert none["rms"] == {"x": None, "z": None} and none["samples"] == 0


def test_yaw_is_wrapped_before_squaring():
    t = np.arange(4, dtype=float)
    s = error_stats(t, np.array([2 * np.pi - 0.1, -2 * np.pi + 0.1, 0.1, -0.1]),
                    labels=("yaw",))
    assert s["rms"]["yaw"] == pytest.approx(0.1)
    assert wrap_angle(np.array([np.pi, -np.pi, 3 * np.pi]))[0] == pytest.approx(np.pi)
    assert np.all(wrap_angle(np.linspace(-10, 10, 101)) > -np.pi)


def test_hold_is_zero_order_and_never_interpolates_or_outlives_its_age():
    ts = np.array([0.0, 1.0, 2.0, 3.0])
    v = np.array([10.0, np.nan, 30.0, 40.0])
    td = np.array([-0.5, 0.0, 0.5, 1.5, 2.9, 3.4, 4.0])
    out = hold(ts, v, td, max_age_s=0.5)
    np.testing.assert_array_equal(out, [np.nan, 10.0, 10.0, np.nan, np.nan, 40.0, np.nan])
    np.testing.assert_array_equal(hold(ts, v, td, max_age_s=10.0)[-3:], [30.0, 40.0, 40.0])


def test_euler_conversions_agree_with_the_simulator():
    from sim.rotations import euler321_to_quat, quat_to_rotation, rotation_to_euler321

    rng = np.random.default_rng(3)
    euler = np.column_stack((rng.uniform(-1, 1, 20), rng.uniform(-1.2, 1.2, 20),
                             rng.uniform(-3, 3, 20)))
    q = euler321_to_quaternion(euler)
    for i in range(20):
        np.testing.assert_allclose(q[i], euler321_to_quat(*euler[i]), atol=1e-14)
        r = quat_to_rotation(*q[i])
        np.testing.assert_allclose(quaternion_to_euler321(q[i:i + 1])[0],
                                   rotation_to_euler321(r[0], r[3], r[6], r[7], r[8]),
                                   atol=1e-12)
