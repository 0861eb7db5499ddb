"""The learning closed loop pinned outside its own output: the law and the 12-dof model
written out by hand at one asymmetric state, the paper's plant numbers, the RMS of a
synthetic record against its closed form, integrators against scipy, and learning
thresholds close to what is measured (so that, e.g., gains at half their value fail).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import learning_run
from rcac_companion.learning.controller import ControllerOptions
from rcac_companion.learning.hyperparameters import load_hyperparameters
from rcac_companion.learning.learn import (
    INTEG,
    OUT_EULER,
    OUT_EULER_REF,
    OUT_FORCE,
    OUT_PHI,
    OUT_REF,
    OUT_SIZE,
    OUT_THRUST,
    OUT_TORQUE,
    OUT_Z,
    RMS_WINDOW_S,
    ClosedLoop,
    Run,
    gains_of_state,
    simulate,
    simulate_reference,
)
from rcac_companion.missions import load_mission
from sim.vehicles import PAPER

# method.md section 1: the paper's plant
PAPER_MASS, PAPER_J, PAPER_G = 1.56, (0.03, 0.03, 0.05), 9.81

GAINS = np.array([[1.0, 2.0, 0.5], [0.5, 1.0, 0.25], [2.0, 3.0, 1.0],
                  [0.4, 0.05, 0.02], [0.3, 0.04, 0.01], [0.1, 0.03, 0.005]])
POINT = (1.0, -2.0, -3.0)
ROLL0, PITCH0, YAW0, YAW_REF = 0.3, -0.2, -3.0, 3.0  # yaw error wraps: 6 rad -> -0.283
POS, VEL = np.array([0.1, -0.2, 0.05]), np.array([0.3, 0.1, -0.2])
RATES = np.array([0.1, -0.05, 0.2])
INTEGRALS = np.array([0.01, -0.02, 0.03, 0.004, -0.005, 0.006])


def euler_rates(roll, pitch, w):
    sr, cr, tp, cp = math.sin(roll), math.cos(roll), math.tan(pitch), math.cos(pitch)
    return np.array([[1.0, sr * tp, cr * tp], [0.0, cr, -sr], [0.0, sr / cp, cr / cp]]) @ w


def law(g, e, rate, integral):
    e_v = g[0] * e - rate
    return g[0] * e + g[1] * e_v + g[2] * integral, e_v


def wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def point_mission(tmp_path, yaw=YAW_REF):
    p = tmp_path / "point.toml"
    p.write_text(f'name = "point"\nframe = "local_ned"\nyaw_rad = {yaw}\nduration_s = 10.0\n'
                 f'[trajectory]\nkind = "waypoints"\npoints_m = [{list(POINT)}]\n'
                 'times_s = [0.0]\n')
    return load_mission(str(p))


def state_and_loop(tmp_path, options=None):
    hp = load_hyperparameters("default")
    if options is not None:
        hp = dataclasses.replace(hp, controller=options)
    loop = ClosedLoop(point_mission(tmp_path), hp, PAPER, fixed_gains=GAINS)
    x = loop.initial_state()
    xq, yq, zq, wq = Rotation.from_euler("ZYX", [YAW0, PITCH0, ROLL0]).as_quat()
    x[0:3], x[3:6], x[6:10], x[10:13] = POS, VEL, (wq, xq, yq, zq), RATES
    x[INTEG:INTEG + 6] = INTEGRALS
    return loop, x


def by_hand(options=None):
    options = options or ControllerOptions()
    e_pos = np.array(POINT) - POS
    force, ev = np.empty(3), np.empty(6)
    for i in range(3):
        force[i], ev[i] = law(GAINS[i], e_pos[i], VEL[i], INTEGRALS[i])
    f = force - [0.0, 0.0, PAPER_MASS * PAPER_G]
    fy = Rotation.from_euler("z", YAW_REF).inv().apply(f)
    roll_d = math.atan2(fy[1], math.hypot(fy[0], fy[2]))
    pitch_d = math.atan2(-fy[0], -fy[2])
    e_att = np.array([wrap(roll_d - ROLL0), wrap(pitch_d - PITCH0), wrap(YAW_REF - YAW0)])
    rates = euler_rates(ROLL0, PITCH0, RATES)
    tau = np.empty(3)
    for i in range(3):
        tau[i], ev[3 + i] = law(GAINS[3 + i], e_att[i], rates[i], INTEGRALS[3 + i])
    if options.max_torque_nm is not None:
        tau = np.clip(tau, -np.array(options.max_torque_nm), options.max_torque_nm)
    return dict(e_pos=e_pos, f=f, thrust=float(np.linalg.norm(f)), e_att=e_att, ev=ev,
                tau=tau, roll_d=roll_d, pitch_d=pitch_d)


def evaluate(loop, x):
    dx = loop.rhs()(0.5, x)
    out = loop.outputs(0.5, x)
    assert np.all(np.isfinite(dx)) and np.all(np.isfinite(out))
    return dx, out


def test_the_paper_plant_numbers():
    assert (PAPER.mass_kg, tuple(PAPER.inertia_kg_m2), PAPER.gravity_m_s2) == (
        PAPER_MASS, PAPER_J, PAPER_G)


def test_closed_loop_law_at_an_asymmetric_tilted_state_by_hand(tmp_path):
    """The outer loops, the force -> attitude, the inner loops on wrapped Euler errors with
    Euler rates S(Theta) w, the integrator derivatives (d/dt int e_v = e_v) and z = y - r."""
    loop, x = state_and_loop(tmp_path)
    dx, out = evaluate(loop, x)
    ex = by_hand()
    assert abs(ex["e_att"][2]) < 0.3  # wrapped, not 6 rad
    np.testing.assert_allclose(out[OUT_REF:OUT_REF + 3], POINT)
    np.testing.assert_allclose(out[OUT_FORCE:OUT_FORCE + 3], ex["f"], rtol=1e-12)
    assert out[OUT_THRUST] == pytest.approx(ex["thrust"], rel=1e-12)
    np.testing.assert_allclose(out[OUT_EULER:OUT_EULER + 3], [ROLL0, PITCH0, YAW0], atol=1e-12)
    np.testing.assert_allclose(out[OUT_EULER_REF:OUT_EULER_REF + 3],
                               [ex["roll_d"], ex["pitch_d"], YAW_REF], atol=1e-12)
    np.testing.assert_allclose(out[OUT_TORQUE:OUT_TORQUE + 3], ex["tau"], rtol=1e-10)
    np.testing.assert_allclose(dx[INTEG:INTEG + 6], ex["ev"], rtol=1e-10)
    z = np.concatenate((-ex["e_pos"], -ex["e_att"]))
    np.testing.assert_allclose(out[OUT_Z:OUT_Z + 6], z, rtol=1e-12)
    for i in range(6):  # regressor [e, e_v, int e_v]
        phi = out[OUT_PHI + 3 * i:OUT_PHI + 3 * i + 3]
        np.testing.assert_allclose(phi, [-z[i], ex["ev"][i], INTEGRALS[i]], rtol=1e-10)


def test_closed_loop_rigid_body_is_newton_euler_with_the_paper_numbers(tmp_path):
    """m v' = m g e3 - T R e3 and J w' = tau - w x J w, with the thrust and torque the law
    asked for (no limits by default)."""
    loop, x = state_and_loop(tmp_path)
    dx, _ = evaluate(loop, x)
    ex = by_hand()
    rot = Rotation.from_euler("ZYX", [YAW0, PITCH0, ROLL0]).as_matrix()
    acc = np.array([0.0, 0.0, PAPER_G]) - ex["thrust"] * rot[:, 2] / PAPER_MASS
    np.testing.assert_allclose(dx[3:6], acc, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(dx[0:3], VEL)
    j = np.diag(PAPER_J)
    w_dot = np.linalg.solve(j, ex["tau"] - np.cross(RATES, j @ RATES))
    np.testing.assert_allclose(dx[10:13], w_dot, rtol=1e-10)


def test_closed_loop_torque_limits_per_axis(tmp_path):
    tau = by_hand()["tau"]
    limits = (10.0, 0.5 * abs(tau[1]), 10.0)
    options = ControllerOptions(max_torque_nm=limits)
    loop, x = state_and_loop(tmp_path, options)
    _, out = evaluate(loop, x)
    np.testing.assert_allclose(out[OUT_TORQUE:OUT_TORQUE + 3], by_hand(options)["tau"],
                               rtol=1e-10)
    assert abs(out[OUT_TORQUE + 1]) == pytest.approx(limits[1])


def test_a_run_starts_level_at_rest_at_the_origin():
    loop = ClosedLoop(load_mission("waypoint"), load_hyperparameters("default"), PAPER)
    x = loop.initial_state()
    expected = np.zeros(x.size)
    expected[6] = 1.0
    np.testing.assert_array_equal(x, expected)


# ---------------------------------------------------------------- RMS over the last 20 s
def synthetic_run(t, err, yaw_err):
    n = t.size
    state = np.zeros((n, 13))
    state[:, 0] = err
    state[:, 1] = 2.0 * err
    outputs = np.zeros((n, OUT_SIZE))
    outputs[:, OUT_EULER + 2] = wrap_each(yaw_err + 3.1)  # 3.2 rad is recorded as -3.08
    outputs[:, OUT_EULER_REF + 2] = 3.1
    return Run(loop=None, t=t, state=state, outputs=outputs, final_state=np.zeros(13),
               gains=np.zeros((6, 3)), status="ok", message="", step_s=0.01)


def wrap_each(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def test_rms_last_is_the_time_rms_over_exactly_the_last_20_s_of_a_non_uniform_record():
    """e(t) = t - 80 on [80, 100] has RMS 20 / sqrt(3) over the window (closed form). Before
    80 s the error is 100 m (a 21 s window would see it); the record is 10x denser in the
    first half of the window, where a plain sample mean would over-weight small errors."""
    rng = np.random.default_rng(5)
    dense = np.cumsum(rng.uniform(0.0005, 0.0015, 10000)) + 80.0
    t = np.concatenate((np.arange(0.0, 80.0, 0.01), [80.0], dense[dense < 90.0],
                        np.arange(90.0, 100.0, 0.01), [100.0]))
    err = np.where(t < 80.0 - 1e-9, 100.0, t - 80.0)
    yaw = 0.1 * np.ones_like(t)  # across the +-pi seam
    run = synthetic_run(t, err, yaw)
    rms = run.rms_last()
    closed = 20.0 / math.sqrt(3.0)
    assert rms["x"] == pytest.approx(closed, rel=1e-4)
    assert rms["y"] == pytest.approx(2.0 * closed, rel=1e-4)
    assert rms["yaw"] == pytest.approx(0.1, rel=1e-9)
    sel = t >= 80.0
    assert abs(np.sqrt(np.mean(err[sel] ** 2)) - closed) > 0.5  # a plain mean is far off
    assert RMS_WINDOW_S == 20.0
    assert run.rms_last(10.0)["x"] == pytest.approx(math.sqrt((20**3 - 10**3) / 3 / 10),
                                                    rel=1e-4)


# ---------------------------------------------------------------- integrators against scipy
def test_compiled_integrators_match_solve_ivp_over_ten_seconds_of_learning():
    """The first 10 s of the waypoint learning run (gains from zero, the fastest-changing
    part): Dormand-Prince at rtol 1e-8 and RK4 at 2 ms against scipy's DOP853 at rtol 1e-11,
    every gain within 1e-6 relative (measured 1.4e-7 and 2e-8) and the rigid body within
    1e-6 (measured 9e-8 and 9e-9)."""
    loop = ClosedLoop(load_mission("waypoint"), load_hyperparameters("default"), PAPER)
    ref = simulate_reference(loop, 10.0, rtol=1e-11, atol=1e-12)
    assert ref.success and np.all(np.isfinite(ref.y[:, -1]))
    g_ref = gains_of_state(loop, ref.y[:, -1])
    for kw in ({"integrator": "dopri5"}, {"integrator": "rk4", "step_s": 0.002}):
        fast = simulate(loop, 10.0, **kw)
        assert fast.status == "ok" and np.all(np.isfinite(fast.gains))
        np.testing.assert_allclose(fast.gains, g_ref, rtol=1e-6, atol=1e-12, err_msg=str(kw))
        np.testing.assert_allclose(fast.final_state[:13], ref.y[:13, -1], rtol=0.0, atol=1e-6)


def test_reported_gains_are_those_of_the_final_state():
    run = learning_run("helix")
    assert run.status == "ok" and np.all(np.isfinite(run.gains))
    np.testing.assert_array_equal(run.gains, gains_of_state(run.loop, run.final_state))


# ---------------------------------------------------------------- thresholds near the measured
# Measured (default hyperparameters, 100 s, dopri5): learning-run RMS over the last 20 s,
# waypoint x 0.25 mm, y 0.01 mm, z 2.2 mm; helix x 2.90, y 3.79, z 4.53 cm. Frozen re-fly
# of the learned gains: waypoint x 0.15 mm; helix x 2.86, y 3.74 cm. Halving every gain
# re-flies at waypoint x 0.96 mm, helix x 4.51, y 5.67 cm.
LEARNED = {"waypoint": {"x": 0.00025, "y": 0.00001, "z": 0.0022},
           "helix": {"x": 0.0290, "y": 0.0379, "z": 0.0453}}
MARGIN = 1.5          # learning run: 50 % over the measured value ...
FLOOR_M = 0.001       # ... or 1 mm, whichever is larger
REFLY = {"waypoint": {"x": 0.00015}, "helix": {"x": 0.0286, "y": 0.0374}}
REFLY_MARGIN = 1.25   # frozen re-fly: 25 % over the measured value (halved gains: +56 %)


@pytest.mark.parametrize("mission", ["waypoint", "helix"])
def test_learning_meets_thresholds_close_to_the_measured_rms(mission):
    run = learning_run(mission)
    assert run.status == "ok" and np.all(np.isfinite(run.gains)), run.message
    rms = run.rms_last()
    for axis, measured in LEARNED[mission].items():
        assert rms[axis] <= max(MARGIN * measured, FLOOR_M), (axis, rms)


@pytest.mark.parametrize("mission", ["waypoint", "helix"])
def test_the_reported_gains_refly_as_well_as_measured(mission):
    """The gains as reported, frozen and flown again from rest: within 25 % of the measured
    re-fly RMS on the axes that tell (halved gains miss it by 50 % or more)."""
    run = learning_run(mission)
    assert np.all(np.isfinite(run.gains))
    loop = ClosedLoop(load_mission(mission), load_hyperparameters("default"), PAPER,
                      fixed_gains=run.gains)
    refly = simulate(loop, 100.0)
    assert refly.status == "ok", refly.message
    rms = refly.rms_last()
    for axis, measured in REFLY[mission].items():
        assert rms[axis] <= REFLY_MARGIN * measured, (axis, rms)


# ---------------------------------------------------------------- integrator guards
def test_adaptive_steps_respect_max_step_where_the_tolerance_would_allow_more():
    loop = ClosedLoop(load_mission("waypoint"), load_hyperparameters("default"), PAPER)
    run = simulate(loop, 20.0, rtol=1e-4, atol=1e-6, max_step_s=0.02)
    assert run.status == "ok" and np.all(np.isfinite(run.gains))
    steps = np.diff(run.t)
    assert steps.max() <= 0.02 + 1e-12
    assert np.mean(steps > 0.0199) > 0.5  # the cap binds: loose tolerances want longer steps


def test_a_non_finite_state_stops_the_run_as_diverged():
    """NaN gains: RK4 takes the step and must stop on the non-finite state; Dormand-Prince
    rejects every step (its error norm is not finite) until the step collapses."""
    loop = ClosedLoop(load_mission("waypoint"), load_hyperparameters("default"), PAPER,
                      fixed_gains=np.full((6, 3), np.nan))
    run = simulate(loop, 5.0, integrator="rk4")
    assert run.status == "diverged"
    assert "non-finite state" in run.message and run.t[-1] < 0.05
    assert np.all(np.isnan(run.gains))
    run = simulate(loop, 5.0)
    assert run.status == "diverged" and "step fell below" in run.message
