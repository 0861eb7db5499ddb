"""validate --against an attitude-setpoint flight: the replay of its spans in the model.

The "real" flights here are flown by the simulated vehicle's own physics
(:class:`sim.vehicle_model.VehicleModel`) on attitude doublets, with a seed the prediction
does not use: the profile they were flown with must predict them far better than a profile
with motors four times slower, or a vehicle twice as heavy in roll and pitch.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from rcac_companion.records.attitude import euler321_to_quaternion, quaternion_to_euler321
from rcac_companion.transfer.attitude_flights import (
    AttitudeFlight,
    attitude_figures,
    fit_percent,
    flight_samples,
    predict_attitude_flight,
    replay_span,
    setpoint_spans,
)
from sim.environment import TargetEnvironment
from sim.px4_parameters import px4_defaults
from sim.vehicle_model import Setpoint, VehicleModel
from sim.vehicles import get_vehicle


def test_setpoint_spans_break_at_gaps_and_drop_short_stretches():
    t = np.concatenate([np.arange(0, 3, 0.02), np.arange(5, 5.5, 0.02), np.arange(8, 10, 0.02)])
    spans = setpoint_spans(t)
    assert [(round(a, 2), round(b, 2)) for a, b in spans] == [(0.0, 2.98), (8.0, 9.98)]
    assert setpoint_spans(np.array([1.0])) == []


def test_fit_percent_is_100_for_a_perfect_prediction_and_0_for_the_mean():
    m = np.sin(np.linspace(0, 10, 500))
    assert fit_percent(m, m) == pytest.approx(100.0)
    assert fit_percent(m, np.full_like(m, m.mean())) == pytest.approx(0.0, abs=1e-9)
    # an error of a tenth of the signal's spread: 90 %
    noise = np.random.default_rng(0).standard_normal(m.size)
    noise *= 0.1 * np.linalg.norm(m - m.mean()) / np.linalg.norm(noise)
    assert fit_percent(m, m + noise) == pytest.approx(90.0, abs=1e-9)
    assert fit_percent(np.ones(10), np.ones(10)) is None


def test_attitude_figures_of_a_known_oscillation():
    t = np.arange(0, 10, 0.01)
    roll = math.radians(10) * np.sin(2 * np.pi * t)
    euler = np.column_stack([roll, np.zeros_like(t), np.zeros_like(t)])
    rates = np.column_stack([np.gradient(roll, t), np.zeros_like(t), np.zeros_like(t)])
    f = attitude_figures(euler, rates)
    assert f["roll_std_deg"] == pytest.approx(10 / math.sqrt(2), rel=1e-3)
    assert f["tilt_max_deg"] == pytest.approx(10.0, rel=1e-3)
    assert f["roll_rate_rms"] == pytest.approx(math.radians(10) * 2 * np.pi / math.sqrt(2),
                                               rel=1e-3)
    assert f["pitch_std_deg"] == 0.0


def test_fit_percent_is_none_for_an_axis_the_flight_did_not_excite():
    """Below ``min_std`` the signal is not scored (its fit would score noise), even a perfect
    prediction of it; above, the same signal is."""
    m = 0.3 * math.sqrt(2) * np.sin(np.linspace(0, 20 * np.pi, 1000))  # std 0.3
    assert np.std(m) == pytest.approx(0.3, rel=1e-3)
    assert fit_percent(m, m, min_std=0.5) is None
    assert fit_percent(m, 0.9 * m, min_std=0.2) == pytest.approx(90.0)


def test_attitude_figures_keep_each_axis_apart():
    """Roll 10 deg at 1 Hz, pitch 4 deg at 2 Hz, a steady yaw rate of 0.2 rad/s: each RMS is
    its own axis' (A 2 pi f / sqrt 2, and the constant itself)."""
    t = np.arange(0, 10, 0.001)
    roll, pitch = math.radians(10) * np.sin(2 * np.pi * t), math.radians(4) * np.sin(4 * np.pi * t)
    euler = np.column_stack([roll, pitch, 0.2 * t])
    rates = np.column_stack([np.gradient(roll, t), np.gradient(pitch, t), np.full_like(t, 0.2)])
    f = attitude_figures(euler, rates)
    assert f["roll_std_deg"] == pytest.approx(10 / math.sqrt(2), rel=1e-4)
    assert f["pitch_std_deg"] == pytest.approx(4 / math.sqrt(2), rel=1e-4)
    assert f["roll_rate_rms"] == pytest.approx(math.radians(10) * 2 * np.pi / math.sqrt(2),
                                               rel=1e-4)
    assert f["pitch_rate_rms"] == pytest.approx(math.radians(4) * 4 * np.pi / math.sqrt(2),
                                                rel=1e-4)
    assert f["yaw_rate_rms"] == pytest.approx(0.2, rel=1e-9)


def _seam_flight() -> AttitudeFlight:
    """A flight whose estimate, at the span's start (1.05 s, between two attitude samples),
    is rolled, pitched, rotating, and heading south: its yaw crosses +-pi there."""
    ta = np.round(np.arange(0.0, 3.0001, 0.1), 6)
    yaw = (np.pi + 0.2 * (ta - 1.05) + np.pi) % (2 * np.pi) - np.pi  # wrapped, as recorded
    euler = np.column_stack([0.1 + 0.02 * ta, -0.08 + 0.01 * ta, yaw])
    tr = np.arange(0.0, 3.0001, 0.01)
    rates = np.tile([0.3, -0.2, 0.2], (tr.size, 1))
    sp_t = np.arange(1.05, 1.5, 0.02)
    q = euler321_to_quaternion(np.array([[0.0, 0.0, np.pi]]))[0]
    vehicle = get_vehicle("x500")
    return AttitudeFlight(
        path=Path("seam.mcap"), label="seam", spans=[(1.05, 1.45)], setpoint_t=sp_t,
        setpoint_q=np.tile(q, (sp_t.size, 1)),
        setpoint_thrust=np.full(sp_t.size, vehicle.px4_airframe.get("MPC_THR_HOVER", 0.5)),
        parameters=px4_defaults(vehicle.px4_airframe), t=tr,
        position=np.tile([0.0, 0.0, -5.0], (tr.size, 1)), velocity=np.zeros((tr.size, 3)),
        attitude_t=ta, euler=euler, rates_t=tr, rates=rates)


def _angle_error(a, b):
    return (np.asarray(a) - np.asarray(b) + np.pi) % (2 * np.pi) - np.pi


def test_the_flights_samples_interpolate_yaw_across_the_seam():
    flight = _seam_flight()
    euler, rates = flight_samples(flight, 0.01)
    # at 1.05 s the heading is pi (south), halfway between pi - 0.01 and -pi + 0.01
    assert abs(_angle_error(euler[0, 2], np.pi)) < 1e-9, euler[0]
    assert np.allclose(euler[0, :2], [0.121, -0.0695], atol=1e-12)
    assert np.allclose(rates, [0.3, -0.2, 0.2])
    assert np.all(np.abs(_angle_error(euler[:, 2], np.pi + 0.2 * (np.arange(len(euler))
                                                                  * 0.01))) < 1e-9)


def test_the_replay_starts_from_the_flights_estimate_at_the_span_start():
    """The replay's first frame is the flight's state at the span start: its attitude (roll,
    pitch and the heading across +-pi) and its body rates, not a level, resting vehicle."""
    flight = _seam_flight()
    t, euler, rates = replay_span(flight, flight.spans[0], get_vehicle("x500"),
                                  TargetEnvironment(), seed=0)
    assert t[0] == 1.05 and np.allclose(np.diff(t), 0.01)
    assert np.allclose(euler[0, :2], [0.121, -0.0695], atol=1e-9), euler[0]
    assert abs(_angle_error(euler[0, 2], np.pi)) < 1e-9, euler[0]
    assert np.allclose(rates[0], [0.3, -0.2, 0.2], atol=1e-12), rates[0]


def _doublets(t: float) -> tuple[float, float, float]:
    """Roll, pitch, yaw [rad] of the test's excitation at span time t [s]."""
    a = math.radians(6)
    roll = a if 0.5 <= t < 1.0 else -a if 1.0 <= t < 1.5 else 0.0
    pitch = a if 2.5 <= t < 3.0 else -a if 3.0 <= t < 3.5 else 0.0
    return roll, pitch, 0.0


def _flown(vehicle, seed: int = 7, spans=((3.0, 7.0), (9.0, 13.0))) -> AttitudeFlight:
    """An attitude-setpoint flight flown by the model itself: position hold, then doublets
    on attitude setpoints in each span, the estimate recorded every frame."""
    env = TargetEnvironment()
    model = VehicleModel(vehicle, env, seed=seed, start_ned_m=(0.0, 0.0, -5.0))
    model.ground_z_m = 100.0
    model.x[13:] = vehicle.rotors.state_for_thrust(vehicle.hover_thrust_n
                                                   / vehicle.rotors.count)
    model.line[:, :13] = model.x[:13]
    params = px4_defaults(vehicle.px4_airframe)
    model.set_parameters(params)
    model.set_active(True)
    hover = vehicle.px4_airframe.get("MPC_THR_HOVER", 0.5)
    ts, pos, vel, quat, rates, sp_t, sp_q, sp_thr = [], [], [], [], [], [], [], []
    while model.time_s < spans[-1][1] + 1.0:
        t = model.time_s
        span = next((s for s in spans if s[0] <= t <= s[1]), None)
        if span is None:
            model.set_setpoint(Setpoint(position_ned_m=(0.0, 0.0, -5.0)))
        else:
            e = np.array([_doublets(t - span[0])])
            q = euler321_to_quaternion(e)[0]
            model.set_setpoint(Setpoint(position_ned_m=(0.0, 0.0, -5.0), attitude_q=tuple(q),
                                        thrust=hover))
            sp_t.append(t)
            sp_q.append(q)
            sp_thr.append(hover)
        est = model.estimate
        ts.append(t)
        pos.append(est[0:3].copy())
        vel.append(est[3:6].copy())
        quat.append(est[6:10].copy())
        rates.append(est[10:13].copy())
        model.advance_frame()
    ts_a = np.array(ts)
    flight = AttitudeFlight(
        path=Path("flown.mcap"), label="flown", spans=list(setpoint_spans(np.array(sp_t))),
        setpoint_t=np.array(sp_t), setpoint_q=np.array(sp_q), setpoint_thrust=np.array(sp_thr),
        parameters=params, t=ts_a, position=np.array(pos), velocity=np.array(vel),
        attitude_t=ts_a, euler=quaternion_to_euler321(np.array(quat)), rates_t=ts_a,
        rates=np.array(rates))
    flight.real = attitude_figures(*flight_samples(flight, 0.01))
    return flight


@pytest.fixture(scope="module")
def flown():
    vehicle = get_vehicle("x500")
    return vehicle, _flown(vehicle)


def test_the_flown_profile_predicts_its_own_attitude_flight(flown):
    vehicle, flight = flown
    assert len(flight.spans) == 2 and flight.duration_s == pytest.approx(7.98, abs=0.05)
    assert flight.real["roll_std_deg"] > 1.0  # the doublets moved it
    pred = predict_attitude_flight(flight, vehicle, TargetEnvironment(), seeds=2)
    assert "unstable" not in pred
    assert pred["roll_fit_pct"] > 85 and pred["pitch_fit_pct"] > 85
    for k in ("roll_std_deg", "pitch_std_deg", "tilt_max_deg", "roll_rate_rms"):
        assert pred[k] == pytest.approx(flight.real[k], rel=0.1), k


@pytest.mark.parametrize("change", ["slow motors", "heavy in roll and pitch"])
def test_a_wrong_profile_predicts_it_worse(flown, change):
    vehicle, flight = flown
    right = predict_attitude_flight(flight, vehicle, TargetEnvironment(), seeds=1)
    if change == "slow motors":
        r = vehicle.rotors
        wrong = dataclasses.replace(vehicle, rotors=dataclasses.replace(
            r, time_constant_up_s=4 * r.time_constant_up_s,
            time_constant_down_s=4 * r.time_constant_down_s))
    else:
        j = np.array(vehicle.inertia_kg_m2, dtype=float)
        j[:2] *= 2.0
        wrong = dataclasses.replace(vehicle, inertia_kg_m2=tuple(j))
    bad = predict_attitude_flight(flight, wrong, TargetEnvironment(), seeds=1)
    assert bad["roll_fit_pct"] < right["roll_fit_pct"] - 5, (bad, right)
    assert bad["pitch_fit_pct"] < right["pitch_fit_pct"] - 5, (bad, right)


@pytest.mark.parametrize("t0, t1, frames", [(1.05, 1.45, 41), (0.0, 1.0, 101), (3.0, 3.004, 1),
                                            (2.0, 2.015, 2)])
def test_span_times_keep_a_spans_last_whole_frame(t0, t1, frames):
    from rcac_companion.transfer.attitude_flights import span_times

    t = span_times((t0, t1), 0.01)
    assert t.size == frames and t[0] == t0 and t[-1] <= t1 + 1e-9
    assert np.allclose(np.diff(t), 0.01)
