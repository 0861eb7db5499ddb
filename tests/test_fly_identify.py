"""``fly identify``: the excitation schedule (pure functions), the recorder's identification
channels as identify reads them, and the flight itself on the simulated vehicle with real
MAVSDK over UDP loopback, with a drawn profile, then identify against the drawn numbers."""

from __future__ import annotations

import math
from pathlib import Path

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
    position_offset,
    schedule,
    tilt_deg,
    train,
)
from sim_helpers import wait_until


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


def test_the_drag_moves_ramp_out_and_back_north_then_east():
    plan = ExcitationPlan()
    w = [w for w in schedule(plan) if w.name == "drag"][0]
    t = np.linspace(0.0, w.duration_s, 4001)
    off = np.array([position_offset(plan, w, x) for x in t])
    assert np.max(off[:, 0]) == pytest.approx(plan.move_m) and np.all(off[:, 2] == 0)
    assert np.max(off[:, 1]) == pytest.approx(plan.move_m)
    assert np.all((off[:, 0] == 0) | (off[:, 1] == 0))  # one axis at a time
    speed = np.abs(np.diff(off[:, :2], axis=0)).max(axis=1) / np.diff(t)[0]
    assert speed.max() <= plan.move_speed_m_s * 1.001  # smooth, never a step
    assert np.allclose(off[-1], 0) and np.allclose(off[0], 0)
    alt = [w for w in schedule(plan) if w.name == "altitude"][0]
    assert position_offset(plan, alt, 0.1)[2] == -plan.altitude_step_m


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


# ---------------------------------------------------------------- the flight
SPEED = 5.0  # vehicle s per wall s: three streams at 100-250 Hz into MAVSDK, on 2 busy cores
IDENT_SEEDS = (130, 101)  # the fastest drawn motors (tau 0.011 s, quadratic), slow ones (linear)


def _fly_identify(args, tmp_path, timeout=400, popen=False):
    import json
    import os
    import subprocess
    import sys

    env = dict(os.environ, RCAC_COMPANION_LOGS=str(tmp_path / "logs"))
    cmd = [sys.executable, "-m", "rcac_companion.cli", "fly", "identify", *args,
           "--speed-factor", str(SPEED), "--json"]
    if popen:
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, env=env)
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    doc = json.loads(proc.stdout) if proc.stdout.strip() else None
    return proc.returncode, doc, proc.stderr


def _vehicle_side(v) -> dict:
    """What the vehicle holds after the flight: the API link's stream intervals against its
    defaults (for the messages the flight asked), its logging profile and flight settings."""
    from rcac_companion.flight.identification_flight import IDENTIFICATION_RATES_HZ

    s = v.streams["api"]
    ids = [m for m, _ in IDENTIFICATION_RATES_HZ.values()]
    return {"intervals": {m: s.interval.get(m) for m in ids},
            "defaults": {m: s.default.get(m) for m in ids},
            "SDLOG_PROFILE": v.table["SDLOG_PROFILE"], "NAV_DLL_ACT": v.table["NAV_DLL_ACT"],
            "MIS_TAKEOFF_ALT": v.table["MIS_TAKEOFF_ALT"], "armed": v.commander.s.armed,
            "landed": v.commander.s.landed}


def _assert_left_safe(side: dict, before: dict) -> None:
    assert side["intervals"] == side["defaults"], side  # every stream back to its default
    for name in ("SDLOG_PROFILE", "NAV_DLL_ACT", "MIS_TAKEOFF_ALT"):
        assert side[name] == before[name], (name, side, before)
    assert side["landed"] and not side["armed"]


def _errors(truth, profile, rotation) -> dict[str, float]:
    out = {"thrust": profile.rotors.max_thrust_per_rotor_n
           / truth.rotors.max_thrust_per_rotor_n - 1,
           "tau": profile.rotors.time_constant_up_s / truth.rotors.time_constant_up_s - 1}
    b_true = np.array(truth.rotors.torque_per_unit_nm()) / np.array(truth.inertia_kg_m2)
    for a, axis in enumerate(("roll", "pitch", "yaw")):
        out[f"b_{axis}"] = rotation["axes"][axis]["effectiveness"]["value"] / b_true[a] - 1
        out[f"J_{axis}"] = profile.inertia_kg_m2[a] / truth.inertia_kg_m2[a] - 1
    return out


# the tests of one flown identification on one worker: each flight is ~23 s of the suite
# (xdist's loadgroup would otherwise fly the module's fixture once per worker)
FLOWN = pytest.mark.xdist_group("fly_identify")


@pytest.fixture(scope="module", params=IDENT_SEEDS)
def identified(request, tmp_path_factory):
    """A drawn profile flown by ``fly identify`` on the simulated vehicle (real MAVSDK over
    loopback), identified from the fetched ULog with its own geometry and mass given."""
    from ident_flights import random_profile, with_base_numbers

    from sim.vehicle_files import write_vehicle
    from sim.vehicles import X500
    from sim_helpers import api_url, running_vehicle

    seed = request.param
    d = tmp_path_factory.mktemp(f"flyid-{seed}")
    truth = random_profile(np.random.default_rng(seed), name=f"drawn-{seed}")
    truth_file = write_vehicle(truth, d / "truth.toml")
    base_file = write_vehicle(with_base_numbers(truth, X500), d / "base.toml")
    with running_vehicle(vehicle=truth, speed_factor=SPEED, boot_s=0.5, seed=seed) as v:
        before = _vehicle_side(v)
        code, doc, err = _fly_identify(["--connect", api_url(v), "--vehicle", str(truth_file),
                                        "--base", str(base_file), "--mass",
                                        str(truth.mass_kg)], d)
        side = _vehicle_side(v)
    return truth, base_file, code, doc, err, before, side


@pytest.mark.slow
@FLOWN
def test_fly_identify_flies_records_and_leaves_the_vehicle_as_it_was(identified):
    from rcac_companion.identification.data import read_mcap_data

    truth, _, code, doc, err, before, side = identified
    assert code == 0, err[-3000:]
    flight = doc["flight"]
    assert flight["result"] == "completed" and flight["landed"] and flight["disarmed"]
    report = flight["identification"]
    assert report["flight_time_s"] <= MAX_FLIGHT_TIME_S
    assert report["max_tilt_deg"] < report["tilt_limit_deg"]
    assert [w["name"] for w in report["windows"]][:2] == ["hold", "roll"]
    # the streams were raised (accepted), arrived at the rates asked (capped by the source)
    # and were put back: the report's ACKs and the vehicle's own intervals agree
    rates = report["stream_rates"]
    assert all(r["result"] == 0 and r["restored"] == 0 for r in rates.values()), rates
    assert report["samples"]["imu"]["rate_hz"] == pytest.approx(250.0, rel=0.02)
    assert report["samples"]["motors"]["rate_hz"] == pytest.approx(100.0, rel=0.02)
    _assert_left_safe(side, before)
    # the ULog was logged with the identification profile and is what identify read
    ulog = report["ulog"]
    assert ulog["profile"]["after"] & 24 == 24 and ulog["profile_in_effect"] and ulog["path"]
    assert doc["identification"]["log"] == ulog["path"]
    # the recording holds the fit's channels at their rates
    data = read_mcap_data(flight["recording"])
    assert data.gyro_source == "/samples/imu" and data.gyro.rate_hz == pytest.approx(250, 0.02)
    assert data.motors.values.shape[1] == 4 and data.rotor_count == 4
    assert data.parameters["CA_ROTOR_COUNT"] == 4 and data.thrust is not None


@pytest.mark.slow
@FLOWN
def test_the_identified_fields_match_the_drawn_profile(identified):
    from sim.vehicle_files import load_vehicle

    truth, _, code, doc, err, _, _ = identified
    assert code == 0, err[-3000:]
    ident = doc["identification"]
    got = load_vehicle(ident["out"])
    e = _errors(truth, got, ident["logs"][0]["rotation"])
    # the bounds, from the autopilot's own log (measured: within 1.8 % on 9 seeds)
    assert abs(e["thrust"]) < 0.05 and abs(e["tau"]) < 0.20, (truth.name, e)
    for axis in ("roll", "pitch", "yaw"):
        assert abs(e[f"b_{axis}"]) < 0.05 and abs(e[f"J_{axis}"]) < 0.10, (truth.name, e)
    assert got.mass_kg == pytest.approx(truth.mass_kg)


@pytest.mark.slow
@FLOWN
def test_the_recording_alone_fits_thrust_but_not_fast_motors(identified):
    """The 100-Hz MAVLink motor stream of the recording: thrust as well as the ULog; the
    motor lag and effectiveness biased where the motors are fast (measured: tau +29 %, b +19
    % for tau 0.011 s; within 4 % and 5 % for tau 0.08 s): the ULog is the data for those."""
    from rcac_companion.identification.identify import identify

    truth, base_file, code, doc, err, _, _ = identified
    assert code == 0, err[-3000:]
    result = identify([doc["flight"]["recording"]], base=str(base_file),
                      mass_kg=truth.mass_kg, force=True)
    e = _errors(truth, result.profile, result.logs[0].as_json()["rotation"])
    assert abs(e["thrust"]) < 0.05, e
    if truth.rotors.time_constant_up_s > 0.05:
        assert abs(e["tau"]) < 0.20 and abs(e["J_roll"]) < 0.10, e
    else:
        assert e["tau"] > 0.1 and e["b_roll"] > 0.1, e  # the bias this data set has


@pytest.mark.slow
def test_tilt_beyond_the_limit_aborts_to_hold_and_lands(tmp_path):
    """A steady 16 m/s wind makes PX4 lean into it beyond a tight tilt limit: abort, Hold,
    land; the streams and the parameters put back, no vehicle file."""
    from sim.environment import TargetEnvironment
    from sim.wind import WindProfile
    from sim_helpers import api_url, running_vehicle

    env = TargetEnvironment(wind=WindProfile(mean_ned_m_s=(0.0, 16.0, 0.0)))
    with running_vehicle(speed_factor=SPEED, boot_s=0.5, environment=env) as v:
        before = _vehicle_side(v)
        code, doc, err = _fly_identify(["--connect", api_url(v), "--tilt-limit", "8",
                                        "--amplitude", "1", "--no-log-download"], tmp_path)
        assert wait_landed(v)
        side = _vehicle_side(v)
    flight = doc["flight"]
    assert code != 0 and flight["result"] == "aborted", err[-2000:]
    assert flight["reason"].startswith("tilt ") and "above the limit 8 deg" in flight["reason"]
    assert flight["landed"] and flight["disarmed"] and doc["identification"] is None
    assert "not identified" in err
    _assert_left_safe(side, before)
    assert not list((tmp_path / "logs").rglob("*.toml"))


@pytest.mark.slow
def test_ctrl_c_mid_excitation_lands_and_puts_the_streams_back(tmp_path):
    import json
    import signal

    from sim.px4_commander import Mode
    from sim_helpers import api_url, running_vehicle

    with running_vehicle(speed_factor=SPEED, boot_s=0.5) as v:
        before = _vehicle_side(v)
        proc = _fly_identify(["--connect", api_url(v)], tmp_path, popen=True)
        assert wait_until(lambda: v.commander.s.mode is Mode.OFFBOARD, 120.0)
        t = v.time_s
        assert wait_until(lambda: v.time_s > t + 6.0, 60.0)  # into the roll window
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=180)
        assert wait_landed(v)
        side = _vehicle_side(v)
    doc = json.loads(out)
    flight = doc["flight"]
    assert proc.returncode != 0 and flight["result"] == "aborted", err[-2000:]
    assert flight["reason"].startswith("interrupted")
    assert flight["identification"]["attitude_setpoints"] > 0  # it was in an attitude window
    _assert_left_safe(side, before)


def wait_landed(v) -> bool:
    return wait_until(lambda: v.commander.s.landed and not v.commander.s.armed, 30.0)


@pytest.mark.parametrize("args, message", [
    (["fly", "helix", "--mass", "1.2"], "--mass: only for fly identify"),
    (["fly", "identify", "--no-record"], "records the flight"),
    (["fly", "identify", "--amplitude", "9"], "within half the tilt limit"),
    (["fly", "identify", "--geofence", "3,20"], "do not fit in the geofence"),
])
def test_fly_identify_refusals_are_one_line_before_any_connection(args, message, capsys,
                                                                   tmp_path, monkeypatch):
    from rcac_companion.cli import main

    monkeypatch.setenv("RCAC_COMPANION_LOGS", str(tmp_path))
    assert main(args) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


@pytest.mark.slow
@FLOWN
def test_validate_against_the_identification_flight_checks_the_profile(identified, capsys):
    """The loop closed (README, "Your own airframe"): ``validate --against`` the flight the
    profile came from, with the identified profile, predicts its attitude response as well
    as the drawn truth does (the smaller of the roll and pitch time-history fits within 5
    points of the truth's; measured: seed 101 90 % and 90 %, seed 130 72.6 % and 72.7 %),
    and better than the base profile it started from (59 %, 51 %)."""
    import json

    from rcac_companion.cli import main

    truth, base_file, code, doc, err, _, _ = identified
    assert code == 0, err[-3000:]
    recording, out = doc["flight"]["recording"], doc["identification"]["out"]
    truth_file = Path(base_file).with_name("truth.toml")  # written by the fixture
    fits = {}
    for name, vehicle in (("identified", out), ("truth", truth_file), ("base", base_file)):
        assert main(["validate", "--against", recording, "--vehicle", str(vehicle),
                     "--seeds", "1", "--json"]) == 0
        flight = json.loads(capsys.readouterr().out)["flights"][0]
        assert flight["kind"] == "attitude"
        fits[name] = min(flight["predicted"]["roll_fit_pct"],
                         flight["predicted"]["pitch_fit_pct"])
    assert fits["identified"] >= 60 and fits["identified"] >= fits["truth"] - 5, fits
    assert fits["identified"] > fits["base"], fits


@pytest.mark.slow
@FLOWN
def test_the_flown_identification_predicts_the_helix_as_the_truth_does(identified):
    """The issue's bound: validate's prediction of a helix (PX4's defaults with the
    profile's hover thrust) with the identified profile within 10 % of the truth's."""
    from test_identification import _helix_rms

    from sim.vehicle_files import load_vehicle

    truth, _, code, doc, err, _, _ = identified
    assert code == 0, err[-3000:]
    got = load_vehicle(doc["identification"]["out"])
    true_rms, got_rms = _helix_rms(truth), _helix_rms(got)
    assert got_rms == pytest.approx(true_rms, rel=0.10), (true_rms, got_rms)
