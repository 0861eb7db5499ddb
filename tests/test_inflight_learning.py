"""Learning in flight (``fly --learn-in-flight``): the outer law, CT-RCAC as discretized for the
flight, the supervisor (pure), and flights over real MAVSDK on UDP loopback against the
simulated vehicle (in a thread of the test process; the app in its own process)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rcac_companion.errors import RcacError
from rcac_companion.flight.inflight_learning import (
    InFlightRCAC,
    OuterLaw,
    baseline_gains,
    read_outer_gains,
    start_gains,
    tilt_deg,
)
from rcac_companion.flight.learning_supervisor import Supervisor, SupervisorLimits
from rcac_companion.gains import GainSet, load_gains, save_gains
from rcac_companion.learning.controller import ControllerOptions
from rcac_companion.learning.hyperparameters import load_hyperparameters
from rcac_companion.learning.rcac import CTRCAC
from sim.vehicles import X500
from sim_helpers import api_url, running_vehicle, wait_until

SPEED = 5.0  # the law runs in this process at 50 Hz of flight time: 250 Hz of wall time
START = np.array([[1.8, 2.5, 0.25], [1.8, 2.45, 0.19], [1.8, 2.7, -0.035]])


@pytest.fixture(scope="module")
def x500_gains(tmp_path_factory):
    """The sim-learned helix gains for the x500 (``learn --vehicle x500``)."""
    from rcac_companion.learning.learn import learn_gains
    from rcac_companion.missions import load_mission

    _, gains = learn_gains(load_mission("helix"), load_hyperparameters("default"), X500)
    return save_gains(gains, tmp_path_factory.mktemp("gains") / "x500-helix.toml")


# ---------------------------------------------------------------- the law and the RCAC
def test_the_law_hovers_level_at_the_hover_thrust_and_leans_towards_the_reference():
    law = OuterLaw(START, ControllerOptions(), X500.mass_kg, X500.gravity_m_s2, 0.6, 30.0)
    cmd = law.step(0.02, np.zeros(3), np.zeros(3), (1.0, 0, 0, 0), np.zeros(3), np.zeros(3),
                   0.0)
    assert cmd.thrust == pytest.approx(0.6) and cmd.roll == 0.0 and cmd.pitch == 0.0
    # reference 0.5 m north: pitch nose down (negative) to accelerate north, more thrust
    cmd = law.step(0.02, np.zeros(3), np.zeros(3), (1.0, 0, 0, 0), np.array([0.5, 0, 0]),
                   np.zeros(3), 0.0)
    assert cmd.pitch < 0.0 and abs(cmd.roll) < 1e-12 and cmd.thrust > 0.6
    # z = y - r, Phi = [e, e_v, int e_v] as the learning run's
    assert cmd.z[0] == pytest.approx(-0.5) and cmd.phi[0, 0] == pytest.approx(0.5)
    assert cmd.phi[0, 2] == pytest.approx(0.0) and law.integral[0] == pytest.approx(
        0.02 * START[0, 0] * 0.5)
    # a reference far away: the commanded tilt stays at the limit
    cmd = law.step(0.02, np.zeros(3), np.zeros(3), (1.0, 0, 0, 0), np.array([50.0, 0, 0]),
                   np.zeros(3), 0.0)
    assert math.degrees(abs(cmd.pitch)) == pytest.approx(30.0)
    assert tilt_deg(cmd.quaternion) == pytest.approx(30.0)


def test_the_law_holds_its_integrals_while_tilt_or_thrust_saturate():
    """Anti-windup: a reference 50 m north and 50 m up saturates the tilt and the thrust;
    the integrals that would push further hold (x, z; y has no error); near the reference x
    integrates again; saturated but leaning back, it integrates. (z's k_i made positive:
    START's negative one unwinds the thrust.)"""
    gains = START.copy()
    gains[2, 2] = 0.2
    law = OuterLaw(gains, ControllerOptions(), X500.mass_kg, X500.gravity_m_s2, 0.6, 30.0)
    far = np.array([50.0, 0.0, -50.0])
    for _ in range(100):
        cmd = law.step(0.02, np.zeros(3), np.zeros(3), (1.0, 0, 0, 0), far, np.zeros(3), 0.0)
    assert math.degrees(abs(cmd.pitch)) == pytest.approx(30.0) and cmd.thrust > 0.98
    assert law.integral[0] == 0.0 and law.integral[2] == 0.0 and law.held == [100, 0, 100]
    # not saturated: integrates as before (forward Euler of e_v)
    near = np.array([0.1, 0.0, 0.0])
    law.step(0.02, np.zeros(3), np.zeros(3), (1.0, 0, 0, 0), near, np.zeros(3), 0.0)
    assert law.integral[0] == pytest.approx(0.02 * START[0, 0] * 0.1) and law.held[0] == 100
    # saturated, but the increment would lean back (a negative velocity error): integrates
    law = OuterLaw(START, ControllerOptions(), X500.mass_kg, X500.gravity_m_s2, 0.6, 30.0)
    law.integral[0] = 100.0  # a large integral leans north on its own
    cmd = law.step(0.02, np.zeros(3), np.array([1.0, 0, 0]), (1.0, 0, 0, 0), np.zeros(3),
                   np.zeros(3), 0.0)
    assert math.degrees(abs(cmd.pitch)) == pytest.approx(30.0)
    assert law.integral[0] == pytest.approx(100.0 - 0.02) and law.held == [0, 0, 0]
    # low thrust: a reference far below, the z integral holds too
    law = OuterLaw(gains, ControllerOptions(), X500.mass_kg, X500.gravity_m_s2, 0.6, 30.0)
    cmd = law.step(0.02, np.zeros(3), np.zeros(3), (1.0, 0, 0, 0), np.array([0, 0, 50.0]),
                   np.zeros(3), 0.0)
    assert cmd.thrust < 0.02 and law.integral[2] == 0.0 and law.held == [0, 0, 1]
    # high thrust, but the increment would lower it (climbing at 1 m/s at the reference):
    # integrates (unwinds)
    law = OuterLaw(gains, ControllerOptions(), X500.mass_kg, X500.gravity_m_s2, 0.6, 30.0)
    law.integral[2] = -1000.0  # a large integral pushes up on its own
    cmd = law.step(0.02, np.zeros(3), np.array([0.0, 0.0, -1.0]), (1.0, 0, 0, 0), np.zeros(3),
                   np.zeros(3), 0.0)
    assert cmd.thrust > 0.98 and law.held == [0, 0, 0]
    assert law.integral[2] == pytest.approx(-1000.0 + 0.02)


def test_hover_from_hold_is_the_tilt_and_acceleration_corrected_mean_thrust():
    from rcac_companion.flight.inflight_learning import hover_from_hold

    assert hover_from_hold([0.6, 0.7], [1.0, 1.0], 0.0, 0.0, 2.0, 9.81) == pytest.approx(0.65)
    # tilted 10 deg: only the vertical part holds the vehicle up
    c = math.cos(math.radians(10.0))
    assert hover_from_hold([0.7], [c], 0.0, 0.0, 2.0, 9.81) == pytest.approx(0.7 * c)
    # climbing faster (down velocity -0.2 -> -1.18 m/s in 2 s: 0.49 m/s^2 up): less hovers
    assert hover_from_hold([0.63], [1.0], -0.2, -1.181, 2.0, 9.81) == pytest.approx(
        0.63 / 1.05, rel=1e-3)


def test_attitude_targets_keep_thrust_and_tilt_of_those_with_an_attitude():
    """ATTITUDE_TARGET as MavlinkDirect hands it over (fields as JSON): kept with an attitude,
    not with ATTITUDE_IGNORE (0x80), a non-unit or missing quaternion, or bad JSON."""
    from types import SimpleNamespace

    from rcac_companion.flight.inflight_learning import AttitudeTargets

    half = math.radians(10.0) / 2  # rolled 10 deg
    fields = [{"type_mask": 0, "q": [math.cos(half), math.sin(half), 0, 0], "thrust": 0.6},
              {"type_mask": 128, "q": [1, 0, 0, 0], "thrust": 0.7},
              {"type_mask": 0, "q": [0, 0, 0, 0], "thrust": 0.7}, {"type_mask": 0}]
    targets = AttitudeTargets(None)
    for f in fields:
        targets._on_message(SimpleNamespace(fields_json=json.dumps(f)), None)
    targets._on_message(SimpleNamespace(fields_json="{"), None)
    assert len(targets.samples) == 1
    assert targets.samples[0] == pytest.approx((0.6, math.cos(math.radians(10.0))))


def test_inflight_rcac_from_zero_is_ct_rcac_on_held_signals():
    """With theta0 = 0 and R_theta as given, the discretized RCAC (exact filter, the
    information by Simpson) is CT-RCAC integrated finely with the same held signals."""
    hp = load_hyperparameters("default")
    fl = InFlightRCAC(hp, np.zeros((3, 3)))
    rng = np.random.default_rng(3)
    loops = [CTRCAC(3, hp.loops[k].gf_num, hp.loops[k].gf_den, hp.loops[k].r_z,
                    hp.loops[k].r_theta) for k in ("x", "y", "z")]
    states = [c.initial_state() for c in loops]
    h, fine = 0.02, 200
    for _ in range(100):
        z, phi, u = rng.normal(size=3) * 0.1, rng.normal(size=(3, 3)) * 0.1, rng.normal(size=3)
        fl.advance(h, z, phi, u)
        for i, c in enumerate(loops):
            for _ in range(fine):  # RK4 of the ODE with the signals held
                s = states[i]
                k1 = c.derivative(s, z[i], phi[i], u[i])
                k2 = c.derivative(s + 0.5 * h / fine * k1, z[i], phi[i], u[i])
                k3 = c.derivative(s + 0.5 * h / fine * k2, z[i], phi[i], u[i])
                k4 = c.derivative(s + h / fine * k3, z[i], phi[i], u[i])
                states[i] = s + h / fine / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    want = np.array([c.gains(s) for c, s in zip(loops, states)])
    got = fl.gains()
    assert np.allclose(got, want, rtol=1e-4, atol=1e-9), (got, want)
    assert fl.time_s == pytest.approx(2.0)


def test_inflight_rcac_starts_at_the_start_gains_and_moves_less_with_a_heavier_prior():
    hp = load_hyperparameters("default")
    light, heavy = InFlightRCAC(hp, START), InFlightRCAC(hp, START, r_theta_scale=100.0)
    assert np.array_equal(light.gains(), START)
    rng = np.random.default_rng(1)
    for _ in range(200):
        args = (rng.normal(size=3) * 0.05, rng.normal(size=(3, 3)) * 0.05, rng.normal(size=3))
        light.advance(0.02, *args)
        heavy.advance(0.02, *args)
    assert np.abs(heavy.gains() - START).max() < np.abs(light.gains() - START).max()


def test_start_gains_baseline_and_files():
    b = start_gains("baseline", X500)
    assert b.values.shape == (6, 3) and np.all(b.values[:3, :2] > 0) and b.label == "baseline"
    assert np.array_equal(b.values, baseline_gains(X500))
    # PX4's defaults in the law's terms: mapped forward, PX4's own position gains again
    from rcac_companion.transfer.px4_mapping import gains_to_px4
    from sim.px4_parameters import px4_defaults

    mapped, defaults = gains_to_px4(b.values, X500).values, px4_defaults(X500.px4_airframe)
    for name in ("MPC_XY_P", "MPC_XY_VEL_P_ACC", "MPC_XY_VEL_I_ACC", "MPC_Z_P",
                 "MPC_Z_VEL_P_ACC", "MPC_Z_VEL_I_ACC"):
        assert mapped[name] == pytest.approx(defaults[name], rel=1e-9), name


def test_start_gains_for_another_vehicle_or_that_do_not_fly_are_refused(tmp_path):
    values = np.vstack([START, np.ones((3, 3))])
    other = save_gains(GainSet(values, {"vehicle": {"name": "paper"}}), tmp_path / "p.toml")
    with pytest.raises(RcacError, match="learned for the vehicle 'paper'"):
        start_gains(other, X500)
    values[0, 1] = -1.0
    bad = save_gains(GainSet(values, {"vehicle": {"name": "x500"}}), tmp_path / "b.toml")
    with pytest.raises(RcacError, match="must be positive"):
        start_gains(bad, X500)


# ---------------------------------------------------------------- the supervisor
def test_supervisor_passes_calm_ticks_and_gains_within_bounds():
    sup = Supervisor(START)
    for k in range(50):
        t = 0.02 * k
        assert sup.gains(t, START * (1 + 0.001 * k)) is None
        assert sup.tick(t, 2.0, 0.6, 0.1, 0.01) is None
    assert sup.breach is None and sup.max_gap_seen_s == pytest.approx(0.02)
    timing = sup.timing()
    assert timing["setpoint_period"]["p99_s"] == pytest.approx(0.02)
    assert timing["estimate_age"]["p50_s"] == pytest.approx(0.01)


@pytest.mark.parametrize("change, reason", [
    (lambda g: g.__setitem__((0, 0), 1.8 * 1.6), "gain x.k_p1 = 2.88 left its bound"),
    (lambda g: g.__setitem__((2, 2), 1.5), "gain z.k_i = 1.5 left its bound"),
    (lambda g: g.__setitem__((1, 2), np.nan), "gains not finite: y.k_i"),
])
def test_supervisor_gain_bounds(change, reason):
    g = START.copy()
    change(g)
    assert Supervisor(START).gains(0.0, g).startswith(reason)


def test_supervisor_gain_rate_and_sign():
    sup = Supervisor(START, SupervisorLimits(gain_rel=5.0, gain_abs=5.0))
    assert sup.gains(0.0, START) is None
    g = START.copy()
    g[1, 1] += 0.02  # 1.0 /s over 0.02 s: the bound is 0.25 x 2.45 = 0.61 /s
    assert "y.k_p2 changing at 1/s, above its rate bound 0.613/s" in sup.gains(0.02, g)
    sup = Supervisor(START, SupervisorLimits(gain_rel=5.0, gain_abs=5.0))
    g = START.copy()
    g[2, 0] = -0.1
    assert "z.k_p1 = -0.1 changed sign" in sup.gains(0.0, g)


def test_supervisor_gain_bound_is_the_larger_of_relative_and_absolute():
    """|theta - theta0| <= max(0.5 |theta0|, 1.0): z's k_i (-0.035) may move by 1.0 (its
    relative bound would be 0.0175), x's k_p1 (1.8) by 1.0 too (0.9 relative), y's k_p2
    (2.45) by 1.225 (the relative one); just past each bound is a breach."""
    for (r, c), bound in (((2, 2), 1.0), ((0, 0), 1.0), ((1, 1), 0.5 * 2.45)):
        inside, outside = START.copy(), START.copy()
        inside[r, c] += 0.99 * bound
        outside[r, c] += 1.01 * bound
        assert Supervisor(START).gains(0.0, inside) is None, (r, c)
        assert "left its bound" in Supervisor(START).gains(0.0, outside), (r, c)
    assert np.allclose(Supervisor(START).bound, [1.0, 1.25, 1.0, 1.0, 1.225, 1.0, 1.0, 1.35,
                                                 1.0])


def test_supervisor_keeps_the_sign_of_p_and_damping_zero_included_not_of_k_i():
    wide = SupervisorLimits(gain_rel=5.0, gain_abs=5.0)
    for (r, c), value in (((0, 1), -0.3), ((1, 1), 0.0), ((2, 0), 0.0)):
        g = START.copy()
        g[r, c] = value
        label = f"{'xyz'[r]}.{('k_p1', 'k_p2')[c]}"
        assert f"gain {label} = {value:.4g} changed sign" in Supervisor(START, wide).gains(0.0, g)
    g = START.copy()
    g[2, 2] = 0.2  # z's k_i from -0.035 to 0.2: an integral may change sign
    assert Supervisor(START, wide).gains(0.0, g) is None


def test_supervisor_gain_rate_is_tick_to_tick():
    """Steps of 0.005 every 0.02 s are 0.25 /s, under k_p2's 0.61 /s however far they add
    up; one step of 0.015 is 0.75 /s."""
    sup = Supervisor(START)
    g = START.copy()
    for k in range(20):
        g[1, 1] = START[1, 1] + 0.005 * k
        assert sup.gains(0.02 * k, g) is None, k
    assert sup.max_rate_fraction == pytest.approx(0.25 / (0.25 * 2.45))
    g[1, 1] += 0.015
    assert "y.k_p2 changing at 0.75/s" in sup.gains(0.4, g)


@pytest.mark.parametrize("tick, reason", [
    ((0.5, 40.0, 0.6, 0.1, 0.01), "tilt 40.0 deg above 30 deg"),
    ((0.5, 2.0, 0.95, 0.1, 0.01), "thrust 0.950 outside [0.08, 0.92]"),
    ((0.5, 2.0, 0.05, 0.1, 0.01), "thrust 0.050 outside"),
    ((0.5, 2.0, 0.6, 1.2, 0.01), "tracking error 1.20 m above 1 m"),
    ((0.5, 2.0, 0.6, 0.1, 0.5), "watchdog: the position estimate is 0.500 s old"),
    ((0.9, 2.0, 0.6, 0.1, 0.01), "watchdog: 0.500 s since the last setpoint (limit 0.3 s)"),
    ((0.5, float("nan"), 0.6, 0.1, 0.01), "tilt not finite"),
    ((0.5, 2.0, 0.6, 0.1, float("nan")), "watchdog: the position estimate is nan s old"),
    ((0.5, 2.0, 0.6, 0.1, float("inf")), "watchdog: the position estimate is inf s old"),
])
def test_supervisor_tick_bounds(tick, reason):
    sup = Supervisor(START)
    assert sup.tick(0.4, 2.0, 0.6, 0.1, 0.01) is None
    assert sup.tick(*tick).startswith(reason)
    assert sup.breach.startswith(reason)


def test_supervisor_limits_refuse_nonsense():
    with pytest.raises(RcacError, match="max_gap_s must be positive"):
        SupervisorLimits(max_gap_s=0.0)
    with pytest.raises(RcacError, match="thrust bounds"):
        SupervisorLimits(thrust_min=0.9, thrust_max=0.5)


def test_learn_hover_parameter_keeps_mpc_thr_hover_and_measures_nothing(tmp_path):
    """``--learn-hover parameter``: the Hold's thrust is not read (an autopilot with no
    MavlinkDirect is not touched) and the law flies MPC_THR_HOVER; ``hold``, the default,
    tries and says why it keeps the parameter."""
    import asyncio
    from types import SimpleNamespace

    from rcac_companion.cli import build_parser
    from rcac_companion.cli.fly import learning_request
    from rcac_companion.flight.inflight_learning import InFlightLearningFlight, LearningConfig
    from rcac_companion.flight.offboard_flight import FlightPlan
    from rcac_companion.missions import load_mission

    for flag, measured in (("parameter", False), ("hold", True)):
        args = build_parser().parse_args(["fly", "helix", "--params", "baseline",
                                          "--learn-in-flight", "--learn-hover", flag])
        lr = learning_request(args, X500, SimpleNamespace(kind="params", path=None))
        assert lr.measure_hover is measured
        config = LearningConfig(lr.start, lr.hyperparameters, X500.mass_kg, X500.gravity_m_s2,
                                0.51, lr.limits, measure_hover=lr.measure_hover)
        flight = InFlightLearningFlight(SimpleNamespace(), FlightPlan(load_mission("helix")),
                                        config)
        asyncio.run(flight._in_hold_before_offboard())
        assert flight.law.hover == 0.51 and not flight.hover_measured
        said = [text for _, level, text in flight.events if level == "warning"]
        if measured:
            assert len(said) == 1 and "ATTITUDE_TARGET not subscribed" in said[0], said
            assert "keeps 0.510 from MPC_THR_HOVER" in said[0], said
        else:
            assert said == [], said


def test_the_flight_multiplies_x_and_y_by_the_swing_factor_before_the_supervisor_sees_them():
    """``_send`` on a stub autopilot: CT-RCAC's gains, x row times the monitor's factor, y and
    z as they are, are what the supervisor checks and the law flies; the monitor is armed
    in the mission only, and absent with ``--no-adapt``."""
    from types import SimpleNamespace

    from rcac_companion.flight.inflight_learning import InFlightLearningFlight, LearningConfig
    from rcac_companion.flight.offboard_flight import FlightPlan
    from rcac_companion.flight.swing_monitor import SwingLimits
    from rcac_companion.missions import load_mission

    sent = []
    ap = SimpleNamespace(offboard=SimpleNamespace(set_attitude=sent.append))
    start = start_gains("baseline", X500)
    hp = load_hyperparameters("default")
    config = LearningConfig(start, hp, X500.mass_kg, X500.gravity_m_s2, 0.6,
                            swing=SwingLimits())
    flight = InFlightLearningFlight(ap, FlightPlan(load_mission("helix")), config)
    flight.tel.position, flight.tel.velocity = np.array([0.1, -0.2, -2.0]), np.zeros(3)
    checked, armed = [], []
    flight.supervisor.gains = lambda t, theta: checked.append(theta.copy())
    flight.supervisor.tick = lambda *a: None  # this stub streams no estimates
    update = flight.swing.update
    flight.swing.update = lambda t, dt, e, a: armed.append(a) or update(t, dt, e, a)
    flight.swing.factor[:] = flight.swing.target[:] = (0.8, 1.0)
    ref = np.array([0.0, 0.0, -2.0])
    for phase in ("transfer", "transfer", "transfer", "mission", "mission"):
        flight.phase = phase
        flight._send(ref, np.zeros(3), 0.0)
    rcac = flight.rcac.gains()
    assert np.allclose(flight.law.gains[0], 0.8 * rcac[0])
    assert np.allclose(flight.law.gains[1:], rcac[1:])
    assert np.allclose(checked[-1], flight.law.gains) and len(sent) == 5
    # the first tick primes the stream, the second holds the first signals: then learning,
    # the monitor armed in the mission only
    assert armed == [False, True, True]
    fixed = InFlightLearningFlight(ap, FlightPlan(load_mission("helix")),
                                   LearningConfig(start, hp, X500.mass_kg, X500.gravity_m_s2,
                                                  0.6, learn=False, swing=SwingLimits()))
    assert fixed.swing is None


# ---------------------------------------------------------------- flights
def fly(args, tmp_path, timeout=240):
    """``rcac-companion fly ... --json`` in its own process: (code, summary, stderr)."""
    env = dict(os.environ, RCAC_COMPANION_LOGS=str(tmp_path / "logs"))
    proc = subprocess.run([sys.executable, "-m", "rcac_companion.cli", "fly", *args, "--json"],
                          capture_output=True, text=True, timeout=timeout, env=env)
    doc = json.loads(proc.stdout) if proc.stdout.strip() else None
    return proc.returncode, doc, proc.stderr


def learning_args(v, gains, *more, duration_s: float = 40.0):
    return ["helix", "--gains", str(gains), "--clamp", "--connect", api_url(v),
            "--speed-factor", str(SPEED), "--learn-in-flight", "--duration", f"{duration_s:g}",
            "--learn-watchdog", "1.0", *more]  # 0.2 s of wall time: a busy 2-core machine
    # holds this process back that long now and then (the watchdog's own test is a unit test)


def outer_relative_change(start, final, floor=0.2):
    """Per gain |final - start| / max(|start|, floor): a gain near zero (z's k_i, -0.03)
    is measured against the floor, not its own size."""
    start, final = np.asarray(start), np.asarray(final)
    return np.abs(final - start) / np.maximum(np.abs(start), floor)


@pytest.mark.slow
def test_learning_from_the_sim_learned_gains_flies_no_worse_and_uploads_verified(
        x500_gains, tmp_path):
    with running_vehicle(speed_factor=SPEED, boot_s=0.5, seed=4) as v:
        code0, fixed, err0 = fly(learning_args(v, x500_gains, "--no-adapt"), tmp_path)
    assert code0 == 0, err0[-3000:]
    rrd = tmp_path / "learning.rrd"
    with running_vehicle(speed_factor=SPEED, boot_s=0.5, seed=4) as v:
        code, doc, err = fly(learning_args(v, x500_gains, "--upload-learned", "--rerun",
                                           f"save:{rrd}"), tmp_path)
        assert code == 0, err[-3000:]
        on_vehicle = {n: float(v.table[n]) for n in doc["learned_uploaded"]}
    assert doc["result"] == "completed" and fixed["result"] == "completed"
    learn = doc["learning"]
    # tracking no worse than the same gains flown without learning (same seed), within noise
    h, h0 = doc["rms"]["horizontal"], fixed["rms"]["horizontal"]
    assert h <= 1.1 * h0 + 0.005, (h, h0)
    assert h < 0.15
    # the gains moved, and stayed within 20 % of the start, all but z's k_i: it starts near
    # zero (-0.035 N/m) and, with the thrust scale measured in PX4's Hold (no thrust offset
    # left to hold the vehicle up against the climb's lag), moved 0.05-0.15 N/m in 40 s in
    # the flights measured (docs/flight.md): held here to 0.3 N/m, twice the largest seen
    # (the adaptation's own move: the applied x and y rows over the swing monitor's factor)
    swing = learn["swing"]
    factor = np.array([swing["factor"]["x"], swing["factor"]["y"], 1.0])[:, None]
    own = np.asarray(learn["final_outer"]) / factor
    rel = outer_relative_change(learn["start_outer"], own)
    assert 0.0 < np.delete(rel.ravel(), 8).max() <= 0.2, (rel, swing)
    assert abs(own[2][2] - learn["start_outer"][2][2]) < 0.3, rel
    assert 40.0 <= learn["learned_s"] <= 46.0  # the transfer, the hold, the mission
    assert learn["supervisor_breach"] is None and fixed["learning"]["max_relative_change"] == 0
    # nothing swings on the x500 flown on time. A loaded machine that holds the loop back
    # (setpoint gaps in the mission: 0.1-0.2 s with x5 -> x2.5 in one 3-worker suite run)
    # adds a delay that swung y by 0.18 m and growing: backing that off is the monitor's job
    t0 = doc["timing"]["mission_t0_s"]
    held_back = [g for g in doc["timing"]["setpoint_gaps"]["list"] if t0 <= g[0] <= t0 + 40]
    assert not swing["backoffs"] or held_back, swing
    assert min(swing["factor"].values()) >= 0.6 - 1e-9
    # the gains over time in the recording, the last row the final gains
    t, g = read_outer_gains(Path(doc["recording"]))
    assert len(t) >= 0.9 * 40 * 50 and np.allclose(g[-1], np.ravel(learn["final_outer"]))
    assert np.allclose(g[0], np.ravel(learn["start_outer"]), rtol=1e-3)
    # ... and in the live Rerun view: every gains row the recording has, the same values
    from rerun.chunk import RrdReader

    from rcac_companion.records.rerun_entities import GAINS

    assert doc["rerun"]["gains_sent"] == len(t) and doc["rerun"]["gains_dropped"] == 0
    assert all(doc["rerun"]["rows"][e] == len(t) for e in GAINS)
    z_ki = [row["Scalars:scalars"][0] for c in RrdReader(str(rrd)).stream()
            if c.entity_path == f"/{GAINS[8]}" for row in c.to_record_batch().to_pylist()]
    assert len(z_ki) == len(t) and z_ki[-1] == pytest.approx(g[-1, 8])
    # the thrust scale from PX4's own Hold, within 2 % of the x500's m g / T_max
    assert learn["hover_from"].startswith("PX4's Hold") and learn["hover_parameter"] == \
        pytest.approx(0.6)
    assert learn["hover"] == pytest.approx(X500.hover_thrust_fraction, rel=0.02)
    # the gains file beside the recording, with provenance
    path = Path(doc["learned_gains"])
    assert path.parent == Path(doc["recording"]).parent and path.name.endswith(
        "-inflight-gains.toml")
    saved = load_gains(path)
    assert np.allclose(saved.values[:3], learn["final_outer"])
    assert np.allclose(saved.values[3:], load_gains(x500_gains).values[3:])
    prov = saved.provenance
    assert prov["complete"] and prov["vehicle"]["name"] == "x500"
    assert prov["flight"] == doc["recording"] and prov["created_utc"]
    assert prov["swing"] == {"amplitude_m": 0.1, "backoffs": len(swing["backoffs"]),
                             "factor": swing["factor"]}
    # uploaded (verified): what is on the vehicle is the mapping of the learned gains
    from rcac_companion.transfer.px4_mapping import gains_to_px4, with_phase_margin

    mapped = with_phase_margin(gains_to_px4(saved.values, X500, clamp=True), X500)
    assert set(on_vehicle) == {n for n in mapped.values if n.startswith("MPC_")}
    assert on_vehicle and all(on_vehicle[n] == pytest.approx(mapped.values[n], rel=1e-5)
                              for n in on_vehicle)
    assert "--upload-learned: " in err and "uploaded (verified)" in err


def last_rms(recording: Path, window_s: float) -> dict:
    """Horizontal and z RMS of the tracking error over the mission's last ``window_s`` [m]."""
    from rcac_companion.records.metrics import error_stats
    from rcac_companion.records.read_log import read_flight_log

    log = read_flight_log(recording)
    start, end = log.scoring_window
    return error_stats(log.tracking.t, log.tracking.value, (end - window_s, end))["rms"]


@pytest.mark.slow
def test_learning_recovers_the_sag_of_a_hover_thrust_parameter_15_percent_low(x500_gains,
                                                                              tmp_path):
    """MPC_THR_HOVER 0.51 on the x500 (0.592 to hover) as the law's thrust scale
    (``--learn-hover parameter``: as on a PX4 that does not stream ATTITUDE_TARGET): the
    sim-learned z loop (integral gain -0.035 N/m) hangs the vehicle low; learning moves z's
    integral gain positive and tracks as the x500 with its true hover does."""
    low = {"MPC_THR_HOVER": 0.51}
    # with the sag, the transfer peaks at 0.88-0.91 m of tracking error 2.5 s into offboard
    # (4 runs), 0.1 m under the supervisor's 1-m bound; one loaded suite run's learning
    # flight ended with exit code 1 there: 1.5 m here (inside the 2-m box)
    args = ("--learn-hover", "parameter", "--learn-max-error", "1.5")
    with running_vehicle(low, speed_factor=SPEED, boot_s=0.5, seed=6) as v:
        code0, fixed, err0 = fly(learning_args(v, x500_gains, "--no-adapt", *args,
                                               duration_s=30), tmp_path)
    assert code0 == 0, err0[-3000:]
    with running_vehicle(low, speed_factor=SPEED, boot_s=0.5, seed=6) as v:
        code, doc, err = fly(learning_args(v, x500_gains, *args, duration_s=30), tmp_path)
    assert code == 0, err[-3000:]
    for d in (fixed, doc):
        assert d["learning"]["hover"] == pytest.approx(0.51) and \
            d["learning"]["hover_from"] == "MPC_THR_HOVER" and not d["learning"]["hover_measured"]
    before, after = last_rms(Path(fixed["recording"]), 10.0), last_rms(Path(doc["recording"]),
                                                                        10.0)
    assert before["z"] > 0.3, before  # the sag: 14 % of m g missing, no integral to hold it
    assert after["z"] < 0.15 and after["z"] < 0.3 * before["z"], (after, before)
    assert after["horizontal"] <= 1.1 * before["horizontal"] + 0.005, (after, before)
    start, final = np.asarray(doc["learning"]["start_outer"]), np.asarray(
        doc["learning"]["final_outer"])
    assert start[2, 2] < 0.0 < final[2, 2], final  # z's integral gain turned positive
    rel = outer_relative_change(start, final)
    assert rel[:2].max() <= 0.2, rel  # x and y barely move: nothing to recover there


@pytest.mark.slow
def test_a_swing_on_an_airframe_of_more_inertia_is_backed_off_and_the_flight_completes(
        x500_gains, tmp_path):
    """The x500 with 1.5 times its inertia under the x500's sim-learned gains (PX4's attitude
    loops slower than they were mapped for): the companion's horizontal loop swings until the
    supervisor lands it, learning or not (docs/flight.md); the swing monitor backs the x and y
    gains off and the same flight completes."""
    import dataclasses

    heavy = dataclasses.replace(X500, name="x500-inertia1.5",
                                inertia_kg_m2=tuple(1.5 * i for i in X500.inertia_kg_m2))
    with running_vehicle(vehicle=heavy, speed_factor=SPEED, boot_s=0.5, seed=7) as v:
        code0, off, err0 = fly(learning_args(v, x500_gains, "--learn-swing", "0"), tmp_path)
    assert off is not None, err0[-3000:]
    with running_vehicle(vehicle=heavy, speed_factor=SPEED, boot_s=0.5, seed=7) as v:
        code, doc, err = fly(learning_args(v, x500_gains), tmp_path)
    assert code0 != 0 and off["result"] == "aborted", off["reason"]
    assert off["reason"].startswith(("supervisor: tracking error", "supervisor: tilt")), \
        off["reason"]
    assert off["learning"]["swing"] is None
    assert code == 0 and doc["result"] == "completed", (doc["reason"], err[-3000:])
    swing = doc["learning"]["swing"]
    assert swing["backoffs"] and min(swing["factor"].values()) < 0.9, swing
    assert min(swing["factor"].values()) >= 0.6 - 1e-9
    assert all(b["amplitude_m"] > 0.1 for b in swing["backoffs"])
    assert any(e["text"].startswith("swing ") for e in doc["events"])
    assert last_rms(Path(doc["recording"]), 10.0)["horizontal"] < 0.12
    # the gains applied are the backed-off ones (the adaptation's own moves are under 3 %
    # here), inside the supervisor's bounds
    start, final = np.asarray(doc["learning"]["start_outer"]), np.asarray(
        doc["learning"]["final_outer"])
    for row, axis in enumerate(("x", "y")):
        ratio = final[row, :2] / start[row, :2]
        assert np.allclose(ratio, swing["factor"][axis], rtol=0.03), (axis, ratio, swing)
    assert doc["learning"]["supervisor_breach"] is None


def bad_hyperparameters(tmp_path) -> Path:
    """The default preset with R_theta 1e-4 and R_z 1e6 on the outer loops: the gains leap."""
    text = (Path(__file__).resolve().parents[1] / "rcac_companion" / "presets"
            / "default.toml").read_text()
    text = text.replace("r_theta = 3e3", "r_theta = 1e-4").replace("r_theta = 1e2",
                                                                   "r_theta = 1e-4")
    for loop in ("x", "y", "z"):
        head = f"[loops.{loop}]"
        i = text.index(head)
        j = text.index("r_z = 1e4", i)
        text = text[:j] + "r_z = 1e6" + text[j + len("r_z = 1e4"):]
    path = tmp_path / "diverge.toml"
    path.write_text(text)
    return path


def box_excursion(recording: Path, abort_t: float) -> tuple[float, float]:
    """Largest horizontal (|north|, |east|) excursion from the last setpoint sent, over the
    whole offboard flight and the Hold and landing after, and the largest vertical one until
    the abort (after it the vehicle lands) [m]."""
    from rcac_companion.records.mcap_format import SETPOINT_COLUMNS, STATE_COLUMNS
    from rcac_companion.records.mcap_reader import sample_columns
    from rcac_companion.records.mcap_scan import scan_mcap

    scan = scan_mcap(recording, ["/samples/state", "/samples/setpoint"])
    st = sample_columns(scan, "/samples/state", tuple(k for k, _ in STATE_COLUMNS))
    sp = sample_columns(scan, "/samples/setpoint", tuple(k for k, _ in SETPOINT_COLUMNS))
    after = st["t_s"] >= sp["t_s"][0]
    idx = np.clip(np.searchsorted(sp["t_s"], st["t_s"][after], side="right") - 1, 0, None)
    d = np.column_stack([st[k][after] - sp[k][idx] for k in ("x_m", "y_m", "z_m")])
    before = st["t_s"][after] <= abort_t
    return float(np.abs(d[:, :2]).max()), float(np.abs(d[before, 2]).max())


@pytest.mark.slow
def test_a_diverging_learning_run_is_caught_inside_the_2_m_box_and_uploads_nothing(
        x500_gains, tmp_path):
    with running_vehicle(speed_factor=SPEED, boot_s=0.5, seed=5) as v:
        code, doc, err = fly(learning_args(
            v, x500_gains, "--upload-learned", "--learn-r-theta-scale", "1",
            "--learn-hyperparameters", str(bad_hyperparameters(tmp_path))), tmp_path)
        uploaded_xy = float(v.table["MPC_XY_P"])
    assert code != 0 and doc["result"] == "aborted"
    assert doc["reason"].startswith("supervisor: gain "), doc["reason"]
    assert doc["landed"] and doc["disarmed"] and not doc["link_lost"]
    abort = next(e["t_s"] for e in doc["events"] if e["text"].startswith("abort: supervisor"))
    horizontal, vertical = box_excursion(Path(doc["recording"]), abort)
    assert horizontal < 2.0 and vertical < 2.0, (horizontal, vertical)
    assert doc["learned_uploaded"] == {}
    assert "--upload-learned: nothing uploaded (the flight did not complete)" in err
    path = Path(doc["learned_gains"])
    assert path.name.endswith("-inflight-gains-partial.toml")
    assert not load_gains(path).provenance["complete"]
    # the vehicle keeps what fly uploaded before the flight (the sim-learned mapping)
    from rcac_companion.transfer.px4_mapping import gains_to_px4, with_phase_margin

    flown = with_phase_margin(gains_to_px4(load_gains(x500_gains).values, X500, clamp=True),
                              X500)
    assert uploaded_xy == pytest.approx(flown.values["MPC_XY_P"], rel=1e-5)


@pytest.mark.slow
def test_a_link_drop_mid_learning_saves_partial_gains_and_uploads_nothing(x500_gains,
                                                                          tmp_path):
    from sim.mavlink_link import LinkFaults
    from sim.px4_commander import Mode

    env = dict(os.environ, RCAC_COMPANION_LOGS=str(tmp_path / "logs"))
    with running_vehicle(speed_factor=SPEED, boot_s=0.5) as v:
        v.table.set("COM_DL_LOSS_T", 5)
        before = float(v.table["MPC_XY_P"])
        proc = subprocess.Popen([sys.executable, "-m", "rcac_companion.cli", "fly",
                                 # the tracking bound widened: this test is the link's (a
                                 # loaded CI machine once held the 250-Hz-of-wall law back
                                 # into a 1.00-m transient 1 s into offboard, before the cut)
                                 *learning_args(v, x500_gains, "--upload-learned",
                                                "--learn-max-error", "3"), "--json"],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=env)
        assert wait_until(lambda: v.commander.s.mode is Mode.OFFBOARD, 60.0)
        t_offboard = v.time_s
        assert wait_until(lambda: v.time_s > t_offboard + 20.0, 60.0)  # into the mission
        for link in v.links.values():  # cut, both ways, for good
            link.faults = LinkFaults(cut_at_s=v.time_s)
        try:
            out, err = proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
            raise AssertionError(err[-3000:]) from None
        assert wait_until(lambda: not v.commander.s.armed, 120.0)  # PX4's failsafe lands
        after = float(v.table["MPC_XY_P"])
    doc = json.loads(out)
    assert proc.returncode != 0 and doc["result"] == "aborted", err[-3000:]
    learn = doc["learning"]
    assert learn["learned_s"] > 3.0, (doc["reason"], doc["events"])
    path = Path(doc["learned_gains"])
    assert path.name.endswith("-inflight-gains-partial.toml") and path.exists()
    saved = load_gains(path)
    assert not saved.provenance["complete"]
    assert np.allclose(saved.values[:3], learn["final_outer"])
    assert doc["learned_uploaded"] == {}
    assert "--upload-learned: nothing uploaded" in err
    assert after == before or after == pytest.approx(
        float(json.loads(json.dumps(doc["uploaded"]))["MPC_XY_P"]), rel=1e-5)


# ---------------------------------------------------------------- bad input, before any link
@pytest.mark.parametrize("args, said", [
    (["--start-gains", "baseline"], "--start-gains needs --learn-in-flight"),
    (["--upload-learned"], "--upload-learned needs --learn-in-flight"),
    (["--learn-hover", "parameter"], "--learn-hover needs --learn-in-flight"),
    (["--learn-swing", "0"], "--learn-swing needs --learn-in-flight"),
    (["--learn-in-flight", "--learn-swing", "-1"], "swing amplitude -1 m must be >= 0"),
    (["--learn-in-flight", "--rate", "2"], "needs a setpoint rate above 3 Hz"),
    (["--learn-swing", "0.1"], "--learn-swing needs --learn-in-flight"),
    (["--learn-in-flight", "--upload-learned", "--restore-after"], "contradict each other"),
    (["--learn-in-flight", "--upload-learned", "--no-adapt"], "nothing is learned"),
    (["--learn-in-flight", "--start-gains", "PAPER"], "learned for the vehicle 'paper'"),
    (["--learn-in-flight", "--learn-hyperparameters", "nonesuch"],
     "unknown hyperparameters 'nonesuch'"),
])
def test_bad_learning_input_is_one_line_before_any_connection(args, said, tmp_path, capsys,
                                                              logs_tmp):
    from rcac_companion.cli import main

    paper = save_gains(GainSet(np.vstack([START, np.ones((3, 3))]),
                             {"vehicle": {"name": "paper"}}), tmp_path / "paper.toml")
    args = [str(paper) if a == "PAPER" else a for a in args]
    # an unreachable URL: anything that got as far as connecting would say so instead
    code = main(["fly", "helix", "--params", "baseline", "--connect", "udpin://127.0.0.1:9",
                 "--connect-timeout", "1", *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code != 0 and said in err[-1] and len(err) == 1, err


@pytest.mark.slow
def test_a_vehicle_that_ignores_offboard_attitude_is_not_flown_offboard(x500_gains, tmp_path,
                                                                        monkeypatch):
    """A vehicle that drops SET_ATTITUDE_TARGET (as an autopilot without offboard attitude
    would): offboard never starts, the flight ends as an abort (Hold, land) with MAVSDK's
    reason, nothing learned, nothing uploaded."""
    from sim.mavlink_vehicle import SimulatedVehicle

    monkeypatch.setitem(SimulatedVehicle._handlers, "SET_ATTITUDE_TARGET",
                        lambda self, link, msg: None)
    with running_vehicle(speed_factor=SPEED, boot_s=0.5) as v:
        code, doc, err = fly(learning_args(v, x500_gains, "--upload-learned"), tmp_path)
    assert code != 0 and doc["result"] == "aborted", err[-2000:]
    assert doc["reason"].startswith("OffboardError: COMMAND_DENIED"), doc["reason"]
    assert doc["landed"] and doc["disarmed"]
    assert doc["learning"]["learned_ticks"] == 0 and doc["learned_uploaded"] == {}
    assert Path(doc["learned_gains"]).name.endswith("-inflight-gains-partial.toml")
