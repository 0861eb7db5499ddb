"""The learning run's must-shows: thresholds, frozen re-fly, least squares, reference
integrator, determinism, divergence."""

import numpy as np
import pytest

from conftest import learning_run
from rcac_companion.gains import LOOPS
from rcac_companion.learning.hyperparameters import load_hyperparameters
from rcac_companion.learning.learn import (
    STAGE_SIZE,
    ClosedLoop,
    gains_of_state,
    simulate,
    simulate_reference,
)
from rcac_companion.missions import load_mission
from sim.rotations import quat_to_rotation
from sim.vehicles import PAPER

THRESHOLDS = {"waypoint": {"x": 0.05, "y": 0.05, "z": 0.05},
              "helix": {"x": 0.10, "y": 0.10, "z": 0.10, "yaw": 0.05}}


@pytest.mark.parametrize("mission", ["waypoint", "helix"])
def test_default_learning_meets_thresholds(mission):
    run = learning_run(mission)
    assert run.status == "ok", run.message
    assert np.all(np.isfinite(run.gains))
    assert np.all(np.isfinite(run.outputs))
    assert np.abs(run.position - run.reference).max() < 5.0  # bounded transient (peak 3.5 m)
    rms = run.rms_last(20.0)
    for axis, limit in THRESHOLDS[mission].items():
        assert rms[axis] <= limit, (axis, rms)


@pytest.mark.parametrize("mission", ["waypoint", "helix"])
def test_frozen_gains_fly_the_mission_again(mission):
    """Learned gains, frozen and flown from rest with adaptation off: stable, and RMS over
    the last 20 s no worse than 1.5x the learning run's on every axis."""
    run = learning_run(mission)
    loop = ClosedLoop(load_mission(mission), load_hyperparameters("default"), PAPER,
                      fixed_gains=run.gains)
    frozen = simulate(loop, 100.0)
    assert frozen.status == "ok", frozen.message
    assert np.all(np.isfinite(run.gains))  # NaN == NaN in assert_array_equal
    np.testing.assert_array_equal(frozen.theta[-1], run.gains)  # really frozen
    learned, refly = run.rms_last(), frozen.rms_last()
    for axis in ("x", "y", "z"):
        assert refly[axis] <= 1.5 * learned[axis], (axis, learned, refly)


@pytest.mark.parametrize("mission", ["waypoint", "helix"])
def test_papers_table_stays_bounded_with_finite_gains(mission):
    """The paper's table (P(0) column read as R_theta) learns a bounded, finite controller;
    it does not reach this project's thresholds in 100 s (docs/learning.md gives figures)."""
    run = learning_run(mission, "paper")
    assert run.status == "ok", run.message
    assert np.all(np.isfinite(run.gains))
    assert np.abs(run.position - run.reference).max() < 10.0  # transient peak ~5 m, then decays
    assert max(run.rms_last()[a] for a in "xy") > THRESHOLDS[mission]["x"]


def test_literal_p0_reading_diverges_early():
    run = learning_run("waypoint", "paper-literal")
    assert run.status == "diverged"
    assert run.t[-1] < 0.1
    assert "diverged at t = 0.0" in run.message
    assert np.all(np.isnan(run.gains))


@pytest.mark.parametrize("mission, preset, integrator", [
    ("helix", "default", "dopri5"), ("waypoint", "default", "dopri5"),
    ("waypoint", "paper", "rk4"), ("helix", "paper", "rk4"),
])
def test_reported_gains_are_the_least_squares_minimizer_of_J(mission, preset, integrator):
    """Direct check: from the recorded filtered data of every integrator stage and the
    integrator's quadrature weights w (RK4: h/6 [1, 2, 2, 1]; Dormand-Prince: h b_i, one of
    them negative), minimize sum w R_z (z - u_f + Phi_f theta)^2 + theta' R_theta theta
    directly (its normal equations) and compare with the reported gains."""
    run = learning_run(mission, preset, integrator=integrator, record_stages=True)
    hp = load_hyperparameters(preset)
    assert run.stages.shape[2] == STAGE_SIZE and run.stages.shape[:2] == run.stage_weights.shape
    assert np.sum(run.stage_weights) == pytest.approx(100.0, rel=1e-12)  # covers the run
    w = run.stage_weights.ravel()
    for i, loop in enumerate(LOOPS):
        data = run.stages[:, :, 5 * i:5 * i + 5].reshape(-1, 5)
        phi_f, u_f, z = data[:, 0:3], data[:, 3], data[:, 4]
        r_z, r_theta = hp.loops[loop].r_z, np.diag(hp.loops[loop].r_theta)
        normal = r_theta + (w * r_z * phi_f.T) @ phi_f
        rhs = -(w * r_z * phi_f.T) @ (z - u_f)
        theta_ls = np.linalg.solve(normal, rhs)
        rel = np.linalg.norm(run.gains[i] - theta_ls) / np.linalg.norm(theta_ls)
        assert rel <= 1e-6, (loop, run.gains[i], theta_ls)
        # and it is the minimum of J itself: any perturbation costs more
        def cost(th, z=z, u_f=u_f, phi_f=phi_f, r_z=r_z, r_theta=r_theta):
            zhat = z - u_f + phi_f @ th
            return np.sum(w * r_z * zhat ** 2) + th @ r_theta @ th

        for d in np.eye(3) * 1e-3:
            assert cost(run.gains[i] + d) > cost(run.gains[i])
            assert cost(run.gains[i] - d) > cost(run.gains[i])


def test_progress_chunks_do_not_change_the_result():
    """Progress reports pause the integrator between steps; they never shorten a step, so
    a run cut into 50 pieces (as `learn` does) equals one in a single piece, to the bit."""
    loop = ClosedLoop(load_mission("waypoint"), load_hyperparameters("default"), PAPER)
    one, many = simulate(loop, 100.0, chunks=1), simulate(loop, 100.0, chunks=50)
    # assert_array_equal holds for NaN == NaN: a diverged pair would pass without this
    assert one.status == many.status == "ok" and np.all(np.isfinite(one.gains))
    np.testing.assert_array_equal(one.gains, many.gains)
    np.testing.assert_array_equal(one.t, many.t)
    assert one.t[-1] == 100.0


def test_two_runs_give_identical_gains():
    loop = ClosedLoop(load_mission("helix"), load_hyperparameters("default"), PAPER)
    a, b = simulate(loop, 100.0), simulate(loop, 100.0)
    # assert_array_equal holds for NaN == NaN: a diverged pair would pass without this
    assert a.status == b.status == "ok"
    assert np.all(np.isfinite(a.gains)) and np.all(np.isfinite(a.outputs))
    np.testing.assert_array_equal(a.gains, b.gains)
    np.testing.assert_array_equal(a.outputs, b.outputs)


def test_attitude_follows_the_body_rates_through_learning():
    """Unit norm and an orthonormal R hold by construction (the integrators renormalize),
    so they prove nothing on their own: the recorded attitude must also follow the recorded
    body rates, q(t + dt) = q(t) exp(w dt / 2) with w the mean of the step's two rates (R' = R
    [w]x), on a finite, undiverged run. Measured: at most 4e-5 rad per step (steps rotate
    up to 0.14 rad); the limit is 2e-4 rad."""
    from scipy.spatial.transform import Rotation

    run = learning_run("helix")
    assert run.status == "ok", run.message
    assert np.all(np.isfinite(run.state)) and np.all(np.isfinite(run.gains))
    q = run.state[:, 6:10]
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)
    r = np.array(quat_to_rotation(*q[len(q) // 2])).reshape(3, 3)
    np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-12)
    att = Rotation.from_quat(q[:, [1, 2, 3, 0]])  # scipy: scalar last
    w_mean = 0.5 * (run.state[:-1, 10:13] + run.state[1:, 10:13])
    step = Rotation.from_rotvec(w_mean * np.diff(run.t)[:, None])
    miss = ((att[:-1] * step).inv() * att[1:]).magnitude()
    assert np.all(np.isfinite(miss)) and miss.max() < 2e-4, miss.max()
    assert att.magnitude().max() > 0.1  # the attitude really moved


@pytest.mark.slow
@pytest.mark.parametrize("mission", ["waypoint", "helix"])
@pytest.mark.parametrize("preset", ["default", "paper"])
@pytest.mark.parametrize("integrator", ["dopri5", "rk4"])
def test_fast_integrators_match_solve_ivp(mission, preset, integrator):
    """The compiled integrators at their defaults (Dormand-Prince rtol 1e-8; RK4 10 ms) vs
    scipy's DOP853 at rtol 1e-9 on the same right-hand side: every learned gain (each entry,
    the smallest included) within 1e-4 relative."""
    loop = ClosedLoop(load_mission(mission), load_hyperparameters(preset), PAPER)
    ref = simulate_reference(loop, 100.0, rtol=1e-9, atol=1e-9)
    assert ref.success
    g_ref = gains_of_state(loop, ref.y[:, -1])
    fast = learning_run(mission, preset, integrator=integrator)
    np.testing.assert_allclose(fast.gains, g_ref, rtol=1e-4, atol=0.0)


def test_dopri5_lands_on_the_duration_and_caps_its_step():
    run = learning_run("helix")
    assert run.t[0] == 0.0 and run.t[-1] == 100.0
    assert np.all(np.diff(run.t) > 0.0) and np.diff(run.t).max() <= 0.1 + 1e-12


def test_gains_start_at_zero_and_move():
    run = learning_run("helix")
    np.testing.assert_array_equal(run.theta[0], 0.0)
    assert np.all(np.abs(run.gains[:, 0]) > 0.0)


def test_bad_durations_and_steps_are_refused():
    loop = ClosedLoop(load_mission("helix"), load_hyperparameters("default"), PAPER)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="duration must be a positive number"):
            simulate(loop, bad)
    with pytest.raises(ValueError, match="step must be positive"):
        simulate(loop, 1.0, 2.0)
    with pytest.raises(ValueError, match="at most 3600 s"):
        simulate(loop, 1e9)
    with pytest.raises(ValueError, match="unknown integrator 'euler'; choices: dopri5, rk4"):
        simulate(loop, 1.0, integrator="euler")
