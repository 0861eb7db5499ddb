"""``fly identify``: the excitation schedule (pure functions), the recorder's identification
channels as identify reads them, and the flight itself on the simulated vehicle with real
MAVSDK over UDP loopback, with a drawn profile, then identify against the drawn numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rcac_companion.errors import RcacError
from rcac_companion.flight.identification_flight import (
    MAX_FLIGHT_TIME_S,
    OUTER_TILT_MAX_DEG,
    ExcitationPlan,
    HoldLoop,
    chirp,
    euler_to_quaternion,
    excitation,
    motor_outputs,
    multistep,
    schedule,
    tilt_deg,
    train,
)


# ---------------------------------------------------------------- the schedule
def test_multistep_is_3211_then_its_mirror_with_zero_mean():
    w = 0.1
    taus = np.arange(0.0, 14 * w, w / 50) + w / 100
    u = np.array([multistep(t, w) for t in taus])
    widths = [1.0] * 3 + [-1.0] * 2 + [1.0, -1.0] + [-1.0] * 3 + [1.0] * 2 + [-1.0, 1.0]
    expected = np.repeat(widths, 50)
    assert np.array_equal(u, expected)
    assert abs(u.mean()) < 1e-12 and multistep(-1e-6, w) == 0 and multistep(14 * w, w) == 0


def test_train_and_chirp_are_bounded_and_end():
    widths, gap = (0.05, 0.1), 0.3
    length = 14 * 0.15 + gap
    t = np.linspace(0, length + 1.0, 5001)
    u = np.array([train(x, widths, gap) for x in t])
    assert set(np.unique(u)) <= {-1.0, 0.0, 1.0} and np.all(u[t > length + 1e-9] == 0)
    assert np.all(u[(t > 14 * 0.05 + 1e-6) & (t < 14 * 0.05 + gap - 1e-6)] == 0)  # the gap
    c = np.array([chirp(x, 5.0) for x in np.linspace(0, 6, 6001)])
    assert np.max(np.abs(c)) <= 1.0 and c[0] == 0.0 and np.all(c[5001:] == 0.0)


@pytest.mark.parametrize("kind", ["multistep", "chirp"])
def test_schedule_windows_amplitudes_within_the_tilt_limit_and_time(kind):
    plan = ExcitationPlan(kind=kind)
    windows = schedule(plan)
    assert windows[0].name == "hold" and windows[0].mode == "position"
    names = [w.name for w in windows]
    for axis in plan.axes:  # each axis once, an attitude window followed by a recentre
        i = names.index(axis)
        assert windows[i].mode == "attitude" and names[i + 1] == "recentre"
        assert windows[i + 1].mode == "position"
    for a, b in zip(windows, windows[1:]):  # back to back
        assert b.start_s == pytest.approx(a.end_s)
    for w in windows:
        taus = np.linspace(0.0, w.duration_s, 2001)
        e = np.array([excitation(plan, w, t) for t in taus])
        if w.name in ("roll", "pitch"):
            assert np.max(np.abs(e)) == pytest.approx(plan.attitude_deg, rel=0.02)
            assert np.max(np.abs(e)) + OUTER_TILT_MAX_DEG <= 0.5 * plan.tilt_limit_deg
            # level at the start and the end of the window (lead), excited in between
            assert np.all(e[taus < plan.lead_s - 1e-9] == 0)
            assert np.all(e[taus > w.duration_s - plan.lead_s + 1e-9] == 0)
        elif w.name == "yaw":
            assert np.max(np.abs(e)) == pytest.approx(plan.yaw_deg, rel=0.02)
        elif w.name == "thrust":
            assert np.max(np.abs(e)) == pytest.approx(plan.thrust_fraction)
        elif w.name == "altitude":
            assert set(np.unique(e)) == {0.0, plan.altitude_step_m}
        else:
            assert np.all(e == 0)
    assert plan.estimated_flight_s() <= MAX_FLIGHT_TIME_S
    plan.check()


def test_plans_outside_the_limits_are_refused():
    with pytest.raises(RcacError, match="within half the tilt limit"):
        ExcitationPlan(attitude_deg=8.0, tilt_limit_deg=20.0)
    with pytest.raises(RcacError, match="tilt limit"):
        ExcitationPlan(tilt_limit_deg=60.0)
    with pytest.raises(RcacError, match="kind"):
        ExcitationPlan(kind="sweep")
    with pytest.raises(RcacError, match="widths"):
        ExcitationPlan(widths_s=(0.001,))
    long = ExcitationPlan(widths_s=(0.2, 0.4, 0.8))
    with pytest.raises(RcacError, match="more than 90 s"):
        long.check()


def test_hold_loop_tilts_against_the_error_and_holds_height():
    loop = HoldLoop(hover=0.5)
    # 1 m north of the hold point, yaw 0: pitch up (nose up, negative... FRD: a positive
    # pitch raises the nose and accelerates backwards, south)
    roll, pitch, thrust = loop.command(0.02, np.array([1.0, 0.0, -3.0]), np.zeros(3),
                                       np.array([0.0, 0.0, -3.0]), 0.0)
    assert pitch > 0 and abs(roll) < 1e-12 and thrust > 0.5  # tilt costs lift
    assert math.degrees(pitch) <= OUTER_TILT_MAX_DEG + 1e-9
    # 1 m east, yaw 90 deg (nose east): the same pitch
    r2, p2, _ = loop.command(0.02, np.array([0.0, 1.0, -3.0]), np.zeros(3),
                             np.array([0.0, 0.0, -3.0]), math.pi / 2)
    assert p2 == pytest.approx(pitch) and abs(r2) < 1e-9
    # 1 m east, yaw 0: roll left (negative)
    r3, p3, _ = loop.command(0.02, np.array([0.0, 1.0, -3.0]), np.zeros(3),
                             np.array([0.0, 0.0, -3.0]), 0.0)
    assert r3 < 0 and abs(p3) < 1e-9
    # below the point (z larger, down): more thrust; above: less
    _, _, up = HoldLoop(0.5).command(0.02, np.array([0, 0, -2.5]), np.zeros(3),
                                     np.array([0, 0, -3.0]), 0.0)
    _, _, down = HoldLoop(0.5).command(0.02, np.array([0, 0, -3.5]), np.zeros(3),
                                       np.array([0, 0, -3.0]), 0.0)
    assert up > 0.5 > down >= 0.25


def test_quaternion_tilt_and_motor_outputs():
    q = euler_to_quaternion(math.radians(10), 0.0, math.radians(70))
    assert tilt_deg(q) == pytest.approx(10.0, abs=1e-9)
    assert tilt_deg(euler_to_quaternion(0.1, 0.2, 0.3)) == pytest.approx(
        math.degrees(math.acos(math.cos(0.1) * math.cos(0.2))), abs=1e-9)
    # PWM through the limits, a motor mapped to another output by PWM_MAIN_FUNC
    params = {"PWM_MAIN_FUNC1": 102, "PWM_MAIN_FUNC2": 101}
    u = motor_outputs([1250, 1500, 2100, 900, 0, 0], 4, params)
    assert u.tolist() == [0.5, 0.25, 1.0, 0.0]
    assert motor_outputs([0.2, 0.4, 0.6, 0.8], 4, {}).tolist() == [0.2, 0.4, 0.6, 0.8]
    assert motor_outputs([0.2, 0.4], 4, {}) is None


# ---------------------------------------------------------------- the recording
def test_identification_channels_read_back_as_identify_reads_them(tmp_path):
    from rcac_companion.identification.data import read_mcap_data
    from rcac_companion.records.recorder import FlightRecorder

    path = tmp_path / "ident.mcap"
    t = np.arange(0.0, 4.0, 0.01)
    with FlightRecorder(path, mission_name="identify", metadata={}) as rec:
        rec.flight_mode(0.0, "OFFBOARD", True, True)
        rec.parameters(0.0, "flown", {"CA_ROTOR_COUNT": 4.0, "MPC_THR_HOVER": 0.42})
        for k, tk in enumerate(t):
            rec.imu(tk, (0.1 * k, 0.2, 0.3), (0.0, 0.0, -9.8))
            rec.motors(tk, (0.4, 0.41, 0.42, 0.43 + 1e-3 * k))
            rec.attitude_setpoint(tk, (1.0, 0.0, 0.0, 0.0), None, 0.42)
            rec.state(tk, (0, 0, -3), (0, 0, 0), (1, 0, 0, 0), (0.1 * k, 0.2, 0.3))
        with pytest.raises(ValueError, match="4 motors"):
            rec.motors(4.0, (0.1, 0.2))
    data = read_mcap_data(path)
    assert data.gyro_source == "/samples/imu" and data.gyro.t.size == t.size
    assert np.array_equal(data.gyro.values[:, 0], 0.1 * np.arange(t.size))
    assert np.array_equal(data.accel.values[:, 2], np.full(t.size, -9.8))
    assert data.motors.values.shape == (t.size, 4) and data.rotor_count == 4
    assert data.motors.values[-1, 3] == pytest.approx(0.43 + 1e-3 * (t.size - 1), abs=0)
    assert np.array_equal(data.thrust.values[:, 0], np.full(t.size, 0.42))
    assert data.parameters["MPC_THR_HOVER"] == 0.42 and data.airborne == [(0.0, t[-1])]
