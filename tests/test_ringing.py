"""The ringing watch (rcac_companion.flight.ringing): on synthetic attitude signals with
closed-form expectations, then in `fly` against the simulated vehicle with motors slower than
the mapping assumed (real MAVSDK over UDP loopback, the app in its own process)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rcac_companion.errors import RcacError
from rcac_companion.flight.ringing import (
    RingingLimits,
    RingingWatch,
    check_mission_tilt,
    mission_tilt_deg,
    roll_pitch,
    swings,
    tilt_deg,
    watch_samples,
    window_figures,
)

RATE_HZ = 50.0  # the flight's state samples (position estimates at the setpoint rate)
DT = 1.0 / RATE_HZ


def calm(seconds: float, seed: int = 0, angle_deg: float = 0.5, rate_rad_s: float = 0.05):
    """A hover: first-order (0.2-s) noise on roll and pitch, white noise on the rates."""
    rng = np.random.default_rng(seed)
    n = int(round(seconds * RATE_HZ))
    t = np.arange(n) * DT
    a = math.exp(-DT / 0.2)
    ang = np.zeros((n, 2))
    kick = rng.normal(0.0, math.radians(angle_deg) * math.sqrt(1 - a * a), (n, 2))
    for k in range(1, n):
        ang[k] = a * ang[k - 1] + kick[k]
    rates = rng.normal(0.0, rate_rad_s, (n, 2))
    return t, ang[:, 0], ang[:, 1], rates[:, 0], rates[:, 1]


def run(t, roll, pitch, p, q, limits=None, baseline_from_s=0.0):
    return watch_samples(t, roll, pitch, p, q, baseline_from_s, limits=limits)


# ------------------------------------------------------------------ synthetic signals
def test_a_calm_hover_with_noise_never_trips():
    for seed in range(3):
        w = run(*calm(300.0, seed=seed, angle_deg=1.5, rate_rad_s=0.15))
        rep = w.report()
        assert w.verdict is None, w.verdict
        assert rep["tilt_max_deg"] < 10.0 and rep["samples"] == 15000
        # the limits sit at the floors: 3 x a calm baseline is below them
        assert rep["limits_now"]["roll"] == {"std_deg": 6.0, "rate_rms_rad_s": 0.6}


def oscillation_from(t0, amplitude_deg=20.0, freq_hz=3.0, seconds=20.0, axis=0):
    t, roll, pitch, p, q = calm(seconds)
    on = t >= t0
    a = math.radians(amplitude_deg)
    w = 2.0 * math.pi * freq_hz
    ang, rate = (roll, p) if axis == 0 else (pitch, q)
    ang[on] += a * np.sin(w * (t[on] - t0))
    rate[on] += w * a * np.cos(w * (t[on] - t0))
    return t, roll, pitch, p, q


def expected_detection_s(limits, amplitude_deg, freq_hz, std_lim, rate_lim):
    """Closed form (module docstring): the window holds tau s of the oscillation, so its
    mean square is tau / W of the sinusoid's (A^2 / 2 for the angle, (2 pi f A)^2 / 2 for the
    rate); the k-th swing of the rate B cos(2 pi f tau) past -+h comes at
    (acos(-h / B) + (k - 1) pi) / (2 pi f)."""
    W, A = limits.window_s, amplitude_deg
    B = 2.0 * math.pi * freq_hz * math.radians(A)
    tau_angle = W * 2.0 * (std_lim / A) ** 2
    tau_rate = W * 2.0 * (rate_lim / B) ** 2
    h = 0.5 * rate_lim
    tau_swings = (math.acos(-h / B) + (limits.min_swings - 1) * math.pi) / (2 * math.pi * freq_hz)
    return max(tau_angle, tau_rate, tau_swings)


def test_a_3_hz_20_deg_oscillation_trips_within_the_closed_form_time():
    lim = RingingLimits()
    t0 = 10.0
    w = run(*oscillation_from(t0), limits=lim)
    v = w.verdict
    assert v is not None and v.kind == "oscillation" and v.axis == "roll", v
    # after a calm baseline the limits are the floors
    assert (v.std_limit_deg, v.rate_limit_rad_s) == (6.0, 0.6)
    tau = expected_detection_s(lim, 20.0, 3.0, 6.0, 0.6)
    assert 0.7 < tau < 0.8  # the swings' term: 5 sign changes at 3 Hz, 0.752 s
    # checked every check_interval_s, on whole samples
    assert tau - DT <= v.t_s - t0 <= tau + lim.check_interval_s + DT, (v.t_s - t0, tau)
    # rho / (2 pi sigma) is the frequency, whatever fraction of the window rings
    assert v.frequency_hz == pytest.approx(3.0, rel=0.1)
    assert v.swings >= lim.min_swings and v.window_s == pytest.approx(lim.window_s, abs=DT)
    assert "roll rings at 3.0 Hz" in v.describe() and "hold baseline" in v.describe()


def test_detection_time_follows_the_angle_term_for_a_smaller_oscillation():
    """At 9 deg the angle's term, W 2 (6/9)^2 = 3.56 s, is the longest."""
    lim = RingingLimits()
    w = run(*oscillation_from(10.0, amplitude_deg=9.0), limits=lim)
    tau = expected_detection_s(lim, 9.0, 3.0, 6.0, 0.6)
    assert tau == pytest.approx(4.0 * 2.0 * (6.0 / 9.0) ** 2)
    assert tau - 0.1 <= w.verdict.t_s - 10.0 <= tau + lim.check_interval_s + 0.1


def test_ringing_from_the_start_is_caught_by_the_ceilings():
    """A vehicle that rings in its hold already: its baseline raises the limits, but never
    past the ceilings; judged on the first whole window."""
    lim = RingingLimits()
    w = run(*oscillation_from(0.0, amplitude_deg=20.0, freq_hz=1.5, axis=1), limits=lim)
    v = w.verdict
    assert v.axis == "pitch" and (v.std_limit_deg, v.rate_limit_rad_s) == (10.0, 1.0)
    assert v.std_deg == pytest.approx(20.0 / math.sqrt(2), rel=0.03)
    assert v.t_s == pytest.approx(0.95 * lim.window_s, abs=lim.check_interval_s + DT)


def test_a_noisy_baseline_raises_the_limits_up_to_the_ceilings():
    t, roll, pitch, p, q = calm(20.0, angle_deg=2.5, rate_rad_s=0.25)
    w = run(t, roll, pitch, p, q)
    std, rate = w.limit("roll")
    b_std, b_rate = w.baseline["roll"]
    assert std == pytest.approx(min(max(3 * b_std, 6.0), 10.0))
    assert rate == pytest.approx(min(max(3 * b_rate, 0.6), 1.0)) and rate > 0.6
    assert w.verdict is None


def step_response(peak_deg=25.0, zeta=0.5, fn_hz=1.0, seconds=20.0, t0=8.0):
    """A waypoint step: the attitude of a damped second-order response (one swing out, one
    back), on a calm hover."""
    t, roll, pitch, p, q = calm(seconds)
    wn = 2.0 * math.pi * fn_hz
    wd = wn * math.sqrt(1 - zeta * zeta)
    tau = np.clip(t - t0, 0.0, None)
    shape = np.exp(-zeta * wn * tau) * np.sin(wd * tau)  # impulse response: out and back
    dshape = np.gradient(shape, DT)
    scale = math.radians(peak_deg) / np.max(np.abs(shape))
    roll += scale * shape
    p += scale * dshape
    return t, roll, pitch, p, q


def test_a_waypoint_step_is_not_ringing():
    w = run(*step_response())
    assert w.verdict is None, w.verdict.describe()
    worst = w.report()["worst_window"]["roll"]
    assert worst["std_deg"] > 6.0 and worst["rate_rms_rad_s"] > 0.6  # large and fast...
    assert worst["swings"] < 5  # ... but one swing out and back


def test_a_lightly_damped_but_decaying_step_is_not_ringing_a_sustained_one_is():
    """zeta 0.08 at 1 Hz: seven visible cycles, each 0.6 of the last; the later half of the
    window holds less than 0.7 of the earlier half's rate (sustain). zeta 0 rings on."""
    decaying = run(*step_response(peak_deg=20.0, zeta=0.08))
    assert decaying.verdict is None
    assert decaying.report()["worst_window"]["roll"]["swings"] >= 5
    sustained = run(*step_response(peak_deg=20.0, zeta=0.0))
    assert sustained.verdict is not None and sustained.verdict.axis == "roll"


def test_a_slow_large_manoeuvre_is_not_ringing():
    """0.1 Hz, 20 deg: large angle, little rate (2 pi 0.1 0.35 / sqrt 2 = 0.16 rad/s)."""
    w = run(*oscillation_from(5.0, amplitude_deg=20.0, freq_hz=0.1, seconds=60.0))
    assert w.verdict is None
    assert w.report()["worst_window"]["roll"]["rate_rms_rad_s"] < 0.6


def test_vibration_without_angle_is_not_ringing():
    """20 Hz, 0.5 deg: rate RMS 0.78 rad/s, but the angle's std stays under a degree."""
    w = run(*oscillation_from(5.0, amplitude_deg=0.5, freq_hz=20.0))
    assert w.verdict is None and w.report()["worst_window"]["roll"]["rate_rms_rad_s"] > 0.6


def test_the_tilt_limit_trips_on_the_first_sample_past_it():
    t, roll, pitch, p, q = calm(20.0, angle_deg=0.0, rate_rad_s=0.0)
    roll[:] = np.radians(np.clip(4.0 * (t - 5.0), 0.0, None))  # 4 deg/s from t = 5 s
    pitch[:] = np.radians(10.0)
    w = run(t, roll, pitch, p, q)
    v = w.verdict
    # cos 35 = cos(roll) cos(10 deg)
    roll_at = math.degrees(math.acos(math.cos(math.radians(35.0)) / math.cos(math.radians(10))))
    assert v.kind == "tilt" and v.tilt_deg >= 35.0
    assert v.t_s == pytest.approx(5.0 + roll_at / 4.0, abs=DT)
    assert "tilt 35.0 deg above the limit 35 deg (--max-tilt)" in v.describe()
    off = run(t, roll, pitch, p, q, RingingLimits(max_tilt_deg=0.0))
    assert off.verdict is None and off.tilt_max_deg > 60.0


def test_samples_before_the_start_and_repeated_ones_are_ignored():
    w = RingingWatch()
    assert w.feed(0.0, 1.0, 1.0, 0.0, 0.0) is None and w.samples == 0  # not started
    w.start(1.0)
    w.feed(1.0, 0.0, 0.0, 0.0, 0.0)
    w.feed(1.0, 1.2, 0.0, 0.0, 0.0)  # the same time again: ignored
    w.feed(1.02, float("nan"), 0.0, 0.0, 0.0)
    assert w.samples == 1 and w.verdict is None and w.tilt_max_deg == 0.0


def test_helpers_against_their_definitions():
    assert tilt_deg(0.0, 0.0) == 0.0
    assert tilt_deg(math.radians(30), 0.0) == pytest.approx(30.0)
    assert swings(np.array([0.0, 1.0, 0.2, -1.0, -0.1, 1.0, 0.4]), 0.5) == 2
    assert swings(np.array([0.4, -0.4, 0.4]), 0.5) == 0  # inside +-h: noise
    from rcac_companion.records.attitude import euler321_to_quaternion, quaternion_to_euler321

    rng = np.random.default_rng(1)
    e = rng.uniform([-1.2, -1.2, -3.0], [1.2, 1.2, 3.0], (50, 3))
    q = euler321_to_quaternion(e)
    back = np.array([roll_pitch(*qq) for qq in q])
    assert np.allclose(back, quaternion_to_euler321(q)[:, :2], atol=1e-12)


def test_window_rate_rms_and_swings_are_about_the_window_mean():
    """A gyro bias is not ringing: for B cos(2 pi f t) + bias over whole periods the rate's
    RMS about its mean is B / sqrt(2) and the swings are 2 f W, whatever the bias (a bias
    past +-h would otherwise hold the rate on one side and count no swing at all)."""
    f, seconds, amp = 2.0, 4.0, math.radians(10.0)
    t = np.arange(0.0, seconds, 0.002)
    angle = amp * np.sin(2 * np.pi * f * t)
    b = 2 * np.pi * f * amp
    for bias in (0.0, 0.8, -1.5):
        std, rms, n, ratio = window_figures(angle, b * np.cos(2 * np.pi * f * t) + bias, 0.3)
        assert std == pytest.approx(10.0 / math.sqrt(2), rel=1e-6)
        assert rms == pytest.approx(b / math.sqrt(2), rel=1e-6), bias
        assert n == 2 * f * seconds and ratio == pytest.approx(1.0, rel=1e-3), (bias, n)


def test_rate_noise_inside_the_hysteresis_counts_no_swing():
    """The swings are counted past +-h, h half the rate limit (0.3 rad/s at the floors): a
    hover's rate noise of 0.05 rad/s (h = 6 sigma) never gets there, so a whole flight of it
    counts none, though its rate crosses zero at every other sample."""
    t, roll, pitch, p, q = calm(60.0, rate_rad_s=0.05)
    w = run(t, roll, pitch, p, q)
    assert np.count_nonzero(np.diff(np.sign(p))) > 1000
    assert w.verdict is None
    assert [w.report()["worst_window"][a]["swings"] for a in ("roll", "pitch")] == [0, 0]


def test_mission_tilt_counts_the_vertical_acceleration_in_ned():
    """Thrust holds g - a_z (NED, z down): climbing at 4.9 m/s^2 (a_z = -4.9) while
    accelerating 2 m/s^2 north asks atan(2 / (g + 4.9)); descending as fast, atan(2 / (g -
    4.9))."""
    g = 9.80665
    for a_z in (-4.9, 4.9):
        def reference(t, a_z=a_z):
            return np.array([t * t, 0.0, 0.5 * a_z * t * t]), np.array([2.0 * t, 0.0, a_z * t])

        assert mission_tilt_deg(reference, 5.0) == pytest.approx(
            math.degrees(math.atan2(2.0, g - a_z)), rel=1e-9), a_z


def test_mission_tilt_closed_form():
    from rcac_companion.flight.offboard_flight import FlightPlan
    from rcac_companion.missions import load_mission

    helix = FlightPlan(load_mission("helix"))
    # r w^2 = 1 m x 0.01 /s^2 horizontally, no vertical acceleration: atan(0.01 / g)
    assert mission_tilt_deg(helix.reference, 60.0) == pytest.approx(
        math.degrees(math.atan(0.01 / 9.80665)), rel=1e-3)
    waypoint = FlightPlan(load_mission("waypoint"))
    assert mission_tilt_deg(waypoint.reference, 60.0) == 0.0
    assert check_mission_tilt(helix.reference, 60.0, RingingLimits(), "helix") < 0.1


def test_a_mission_needing_tilt_near_the_limit_is_refused_before_take_off(tmp_path, capsys,
                                                                           logs_tmp):
    """A helix of 4 m at 1 rad/s asks atan(4 / 9.81) = 22.2 deg: refused under a 30-deg
    limit, flown under 35 (up to the connection, which is not there)."""
    from rcac_companion.cli import main

    fast = tmp_path / "fast.toml"
    fast.write_text('name = "fast"\n[trajectory]\nkind = "helix"\nradius_m = 4.0\n'
                    'omega_rad_s = 1.0\n')
    assert main(["fly", str(fast), "--params", "baseline", "--max-tilt", "30", "--connect",
                 "udpin://127.0.0.1:14998", "--connect-timeout", "1"]) == 1
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line == ("rcac-companion: error: mission 'fast' needs 22.2 deg of tilt, less than 10 "
                    "deg under the tilt limit 30 deg: raise --max-tilt or slow the mission; "
                    "refused before take-off")
    assert main(["fly", str(fast), "--params", "baseline", "--connect",
                 "udpin://127.0.0.1:14998", "--connect-timeout", "1"]) == 1
    assert "no autopilot answered" in capsys.readouterr().err


@pytest.mark.parametrize("kwargs, match", [
    ({"max_tilt_deg": 90.0}, "tilt limit"),
    ({"window_s": 0.1}, "window"),
    ({"std_floor_deg": 12.0}, "floor <= ceiling"),
    ({"rate_floor_rad_s": 0.0}, "rate RMS limits"),
    ({"sustain": 1.5}, "sustain")])
def test_bad_limits_are_one_line(kwargs, match):
    with pytest.raises(RcacError, match=match):
        RingingLimits(**kwargs)


def test_max_tilt_option_is_checked(capsys):
    from rcac_companion.cli import main

    assert main(["fly", "helix", "--max-tilt", "95"]) != 0
    assert "argument --max-tilt: must be at most 89 deg, got '95'" in capsys.readouterr().err


# ------------------------------------------------------------------ on the simulated vehicle
SPEED = 10.0  # as tests/test_flight.py
TC_FACTOR, J_FACTOR = 5.5, 1.2  # the slow vehicle: motors 5.5x slower, 1.2x the inertia


@pytest.fixture(scope="module")
def slow_vehicle_file(tmp_path_factory):
    """A vehicle file: the x500 with motors 5.5 times slower than the mapping's profile
    assumes (12.5 / 25 ms -> 69 / 138 ms) and 1.2 times its inertia; PX4's airframe as the
    x500's (the vehicle's own PX4 cannot tell)."""
    import dataclasses

    from sim.vehicle_files import write_vehicle
    from sim.vehicles import X500

    r = X500.rotors
    slow = dataclasses.replace(
        X500, name="x500-slow-motors",
        source=f"the x500 with motor time constants x{TC_FACTOR:g} and inertia x{J_FACTOR:g}: "
        "a vehicle the learned gains were not mapped for (tests/test_ringing.py)",
        inertia_kg_m2=tuple(J_FACTOR * j for j in X500.inertia_kg_m2),
        rotors=dataclasses.replace(r, time_constant_up_s=TC_FACTOR * r.time_constant_up_s,
                                   time_constant_down_s=TC_FACTOR * r.time_constant_down_s))
    return write_vehicle(slow, tmp_path_factory.mktemp("vehicles") / "x500-slow-motors.toml")


@pytest.fixture(scope="module")
def helix_gains(tmp_path_factory):
    from conftest import learning_run
    from rcac_companion.gains import GainSet, save_gains

    return save_gains(GainSet(learning_run("helix").gains),
                      tmp_path_factory.mktemp("gains") / "helix.toml")


def fly_slow(vehicle_file, args, tmp_path, seed=0):
    """``fly helix ARGS --connect`` the slow vehicle (mapped for the default x500 profile);
    (code, summary, stderr, vehicle-side parameter changes, vehicle state after)."""
    from test_flight import fly

    from sim.vehicle_files import load_vehicle
    from sim_helpers import api_url, running_vehicle

    changes = []
    with running_vehicle(vehicle=load_vehicle(vehicle_file), speed_factor=SPEED, boot_s=0.5,
                         seed=seed) as v:
        original = v.params.on_change

        def spy(name, value):  # the vehicle's own record: when, landed or not, in what mode
            changes.append((v.time_s, v.commander.s.landed, v.commander.s.mode, name, value))
            original(name, value)

        v.params.on_change = spy
        code, doc, err = fly(["helix", *args, "--connect", api_url(v), "--speed-factor",
                              str(SPEED), "--duration", "30"], tmp_path)
        after = {"table": dict(v.table.values), "armed": v.commander.s.armed,
                 "landed": v.commander.s.landed}
    assert doc is not None, err[-3000:]
    return code, doc, err, changes, after


def mission_attitude(recording, mission_t0, seconds):
    """Roll and pitch std [deg] and tilt max over mission time [0, seconds) of a recording."""
    from pathlib import Path

    from rcac_companion.records.read_log import read_flight_log

    log = read_flight_log(Path(recording))
    a = log.attitude
    k = (a.t >= mission_t0) & (a.t < mission_t0 + seconds)
    ang = np.degrees(a.value[k, :2])
    tilt = np.degrees(np.arccos(np.cos(a.value[k, 0]) * np.cos(a.value[k, 1])))
    return float(ang[:, 0].std()), float(ang[:, 1].std()), float(tilt.max()), log


@pytest.mark.slow
def test_learned_gains_on_slower_motors_end_in_the_ringing_abort_gains_put_back_in_the_air(
        slow_vehicle_file, helix_gains, tmp_path):
    from sim.px4_commander import Mode
    from sim.px4_parameters import px4_defaults

    code, doc, err, changes, after = fly_slow(
        slow_vehicle_file, ["--gains", str(helix_gains), "--clamp"], tmp_path)
    # not "completed": the ringing abort, with the figures
    assert code != 0 and doc["result"] == "aborted", (doc["result"], doc["reason"])
    assert doc["reason"].startswith("ringing: ") and " rings at " in doc["reason"], doc["reason"]
    assert err.strip().splitlines()[-1] == f"rcac-companion: error: flight aborted: {doc['reason']}"
    v = doc["ringing"]["verdict"]
    assert v["kind"] == "oscillation" and v["axis"] in ("roll", "pitch")
    assert v["std_deg"] >= v["std_limit_deg"] >= 6.0 and v["rate_rms_rad_s"] >= v[
        "rate_limit_rad_s"] >= 0.6 and v["swings"] >= 5
    assert 0.6 <= v["frequency_hz"] <= 1.5  # the attitude loop's crossover, as loop_margins
    assert v["window_s"] == pytest.approx(4.0, abs=0.1) and doc["ringing"]["baseline"]
    # caught early: well inside the mission, before the tilt grows to the tens of degrees
    # the same flight reaches without the abort (the next test)
    assert v["t_s"] - doc["timing"]["mission_t0_s"] < 20.0 and v["tilt_max_deg"] < 35.0
    # the gains put back on the vehicle in the air, in Hold, each read back; then landed
    from sim.vehicles import X500

    defaults = px4_defaults(X500.px4_airframe)  # what the backup read before the upload
    gains = sorted(set(doc["uploaded"]) - {"MIS_TAKEOFF_ALT", "NAV_DLL_ACT"})
    assert sorted(doc["restored_in_air"]) == gains  # every gain flown, no --restore-after
    for name in gains:  # read from the vehicle itself: PX4's defaults again
        assert after["table"][name] == pytest.approx(defaults[name], rel=1e-6), name
    changed = {n for n in gains if doc["uploaded"][n] != pytest.approx(defaults[n], rel=1e-6)}
    assert len(changed) >= 10
    back = [c for c in changes if c[3] in changed and c[4] == pytest.approx(defaults[c[3]],
                                                                            rel=1e-6)]
    assert {c[3] for c in back} == changed  # each written back once the flight rang ...
    assert all(not landed and mode is Mode.HOLD for _, landed, mode, _, _ in back), back
    texts = [e["text"] for e in doc["events"]]
    i_restored = next(i for i, t in enumerate(texts) if "restored in the air (verified)" in t)
    i_landing = next(i for i, t in enumerate(texts) if t == "abort: landing")
    assert i_restored < i_landing and "ringing: calm in Hold" in " ".join(texts)
    assert doc["landed"] and doc["disarmed"] and after["landed"] and not after["armed"]
    # the flight's own parameters were put back after landing, as always
    assert after["table"]["NAV_DLL_ACT"] == 0 and after["table"]["MIS_TAKEOFF_ALT"] == 2.5
    # in the recording: the abort with its figures, and the restored set, in the air
    _, _, _, log = mission_attitude(doc["recording"], doc["timing"]["mission_t0_s"], 1.0)
    assert any(lv == "error" and tx == f"abort: {doc['reason']}" for _, lv, tx in log.events)
    [(t_restored, _, values)] = [s for s in log.parameter_sets if s[1] == "restored"]
    assert sorted(values) == sorted(doc["restored_in_air"])
    assert any(a < t_restored < b for a, b in log.airborne_intervals), log.airborne_intervals


@pytest.mark.slow
def test_without_the_abort_the_same_flight_rings_through_to_completed_as_on_real_px4(
        slow_vehicle_file, helix_gains, tmp_path):
    """The real report, reproduced: the tracking error stays small while the attitude rings
    by tens of degrees; the watch says so (a warning, the figures in --json). (The peak 3-D
    error comes near the default --max-error of 2 m on this vehicle, one flight here ended
    on it at 2.00 m, so the limit is raised; the real flight stayed under it.)"""
    code, doc, err, _, after = fly_slow(
        slow_vehicle_file, ["--gains", str(helix_gains), "--clamp", "--no-ringing-abort",
                            "--max-error", "5"], tmp_path)
    assert code == 0 and doc["result"] == "completed", (doc["reason"], err[-2000:])
    roll_std, pitch_std, tilt_max, _ = mission_attitude(
        doc["recording"], doc["timing"]["mission_t0_s"] + 10.0, 20.0)
    assert roll_std > 15.0 and pitch_std > 10.0 and tilt_max > 40.0, (roll_std, pitch_std,
                                                                       tilt_max)
    assert doc["ringing"]["verdict"]["kind"] == "oscillation" and doc["restored_in_air"] is None
    assert "ringing (not aborted: --no-ringing-abort)" in err
    assert doc["rms"]["horizontal"] < 0.5  # what --max-error and the score see


@pytest.mark.slow
def test_px4_defaults_on_the_same_vehicle_complete_without_a_false_abort(slow_vehicle_file,
                                                                         tmp_path):
    code, doc, err, _, after = fly_slow(slow_vehicle_file, ["--params", "baseline"], tmp_path,
                                        seed=1)
    assert code == 0 and doc["result"] == "completed", (doc["reason"], err[-2000:])
    rep = doc["ringing"]
    assert rep["verdict"] is None and rep["tilt_max_deg"] < 10.0, rep
    for axis in ("roll", "pitch"):  # calm: far under the limits
        assert rep["worst_window"][axis]["std_deg"] < 0.5 * rep["limits_now"][axis]["std_deg"]
    roll_std, _, _, _ = mission_attitude(doc["recording"], doc["timing"]["mission_t0_s"]
                                         + 10.0, 20.0)
    assert roll_std < 2.0
    assert doc["landed"] and doc["disarmed"] and not after["armed"]
