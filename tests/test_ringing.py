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
