"""Flight metrics against independent computations: a hand-built flight whose yaw crosses
the +-pi seam, roll and pitch errors near 2 pi, a scoring window whose ends fall on samples,
and a non-uniform record scored by the time each sample stands for."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rcac_companion.records.flight_log import FlightLog, Track
from rcac_companion.records.metrics import (
    error_stats,
    flight_metrics,
    headline_series,
    in_scope,
)


def flight(window=None, tracking=False):
    t = np.round(np.arange(0.0, 10.0 + 1e-9, 0.1), 10)
    n = t.size
    pos = np.column_stack((0.1 * np.sin(t), -0.05 * np.ones(n), 0.02 * t))
    sp = np.zeros((n, 3))
    yaw = np.full(n, 3.1)           # heading just left of +pi ...
    yaw_sp = np.full(n, -3.1)       # ... setpoint just right of -pi: 0.083 rad apart
    log = FlightLog(source=Path("hand.mcap"), kind="mcap", t=t, position=pos,
                    velocity=np.zeros((n, 3)), position_setpoint=sp, yaw=yaw,
                    yaw_setpoint=yaw_sp, airborne_intervals=[(0.0, math.inf)],
                    scoring_window=window)
    if tracking:
        err = np.column_stack((pos - sp, np.full(n, 2 * math.pi - 6.2)))
        log.tracking = Track(t, err, None, ("x", "y", "z", "yaw"), ("m", "m", "m", "rad"))
    return log


def test_headline_yaw_error_is_wrapped_across_the_seam():
    m = flight_metrics(flight())
    assert m["source"].startswith("estimate minus held setpoint")
    assert m["rms"]["yaw"] == pytest.approx(2 * math.pi - 6.2, rel=1e-9)
    assert m["max"]["yaw"] == pytest.approx(2 * math.pi - 6.2, rel=1e-9)
    assert m["rms"]["y"] == pytest.approx(0.05, rel=1e-12)
    _, e, _ = headline_series(flight())  # what the replay figures plot: wrapped as well
    np.testing.assert_allclose(e[:, 3], 6.2 - 2 * math.pi, rtol=1e-9)


def test_scoring_window_includes_both_end_samples():
    log = flight(window=(2.0, 8.0))
    scope = in_scope(log, log.t)
    assert scope.sum() == 61 and scope[20] and scope[80] and not scope[19] and not scope[81]
    m = flight_metrics(log)
    assert m["samples"] == 61
    sel = (log.t >= 2.0) & (log.t <= 8.0)
    z = log.position[sel, 2]
    w = np.full(sel.sum(), 0.1)  # uniform inside: every weight one interval
    assert m["rms"]["z"] == pytest.approx(math.sqrt(np.sum(w * z * z) / w.sum()), rel=1e-12)


def test_recorded_tracking_error_is_the_headline_when_present():
    m = flight_metrics(flight(tracking=True))
    assert m["source"] == "recorded tracking error"
    assert m["rms"]["yaw"] == pytest.approx(2 * math.pi - 6.2, rel=1e-9)


def test_roll_and_pitch_errors_are_wrapped_too():
    t = np.arange(5, dtype=float)
    e = np.column_stack((2 * math.pi - np.full(5, 0.05), np.full(5, -2 * math.pi + 0.02)))
    s = error_stats(t, e, labels=("roll", "pitch"))
    assert s["rms"]["roll"] == pytest.approx(0.05, rel=1e-9)
    assert s["rms"]["pitch"] == pytest.approx(0.02, rel=1e-9)


def test_non_uniform_record_by_the_trapezoid_of_a_piecewise_constant_signal():
    """Samples 10 ms apart while |e| = 1, then 30 ms apart (inside the 4-median dropout cap)
    while |e| = 3, 2 s each: the time RMS is sqrt((1 * 2 + 9 * 2) / 4) = sqrt(5) up to the
    one sample at the switch (0.5 %; the plain sample mean gives 1.73)."""
    t1 = np.arange(0.0, 2.0 - 1e-9, 0.01)
    t2 = 2.0 + np.arange(0.0, 2.0 + 1e-9, 0.03)
    t = np.concatenate((t1, t2))
    e = np.concatenate((np.ones(t1.size), 3.0 * np.ones(t2.size)))
    s = error_stats(t, e, labels=("x",))
    assert s["rms"]["x"] == pytest.approx(math.sqrt(5.0), rel=0.01)
    assert s["duration_s"] == pytest.approx(t[-1] - t[0] + 0.5 * (0.01 + 0.03), rel=1e-9)
    assert s["max"]["x"] == 3.0 and s["p95"]["x"] == 3.0
