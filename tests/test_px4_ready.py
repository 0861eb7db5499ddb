"""Learning on the vehicle that will fly and inside PX4's feasible set (issue 19).

- the projection onto the PX4-feasible set lands in it and is idempotent (any gains), and
  what lands there maps to PX4 without a clamp and passes the margin step unchanged;
- the vehicle plant of the learning run: the ideal default is the paper's model to the bit,
  the rotors' wrench equals the target plant's for the same rotor states, the lags follow;
- a --px4-ready run's mapped gains need no clamp and no margin step;
- a run on a vehicle plant integrates at its own default tolerance, whose gains stay within
  the stated bound of a tight reference (the ideal default keeps rtol 1e-8);
- bad input (no actuator dynamics, ranges with no feasible gain) is one line.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from rcac_companion.cli import main
from rcac_companion.errors import RcacError
from rcac_companion.learning import px4_ready as pr
from rcac_companion.learning.hyperparameters import load_hyperparameters
from rcac_companion.learning.learn import (
    VEHICLE_TOLERANCE,
    VEHICLE_TOLERANCE_BOUND,
    ClosedLoop,
    learn_gains,
    simulate,
)
from rcac_companion.learning.vehicle_plant import (
    LearningPlant,
    delays_of,
    with_vehicle_limits,
)
from rcac_companion.missions import load_mission
from rcac_companion.transfer.loop_margins import attitude_gain_limits, axis_margins
from rcac_companion.transfer.px4_mapping import (
    gains_to_px4,
    learning_setup,
    px4_feasible_set,
    with_phase_margin,
)
from sim.environment import ENVIRONMENTS
from sim.px4_parameters import PX4_PARAMETERS
from sim.target_plant import plant_parameters, rotor_wrench
from sim.vehicles import PAPER, SIH_QUADX, X500

ENVS = {"default": ENVIRONMENTS["default"], "px4-gps": ENVIRONMENTS["px4-gps"]}
SETS = {v.name: px4_feasible_set(v, ENVS) for v in (X500, SIH_QUADX)}

gain = st.floats(-5.0, 20.0, allow_nan=False)
gains_st = st.lists(gain, min_size=18, max_size=18).map(lambda g: np.array(g).reshape(6, 3))


@settings(max_examples=150, deadline=None)
@given(gains_st, st.sampled_from(sorted(SETS)))
# found by hypothesis: a k_p1 of 2.6e-12 lost its digits in the inverse mapping's small root
@example(g=np.array([0.0] * 12 + [2.597668356378094e-12, 2.0, 13.0, 0.0, 0.0, 0.0]
                    ).reshape(6, 3), name="sih-quadx")
def test_projection_lands_in_the_feasible_set_and_is_idempotent(g, name):
    fs = SETS[name]
    p = fs.project(g)
    assert np.all(np.isfinite(p))
    assert fs.contains(p)
    assert np.array_equal(fs.project(p), p)  # a point of the set is left as it is, bit for bit


@settings(max_examples=60, deadline=None)
@given(gains_st, st.sampled_from(sorted(SETS)))
def test_projected_gains_map_without_clamp_and_pass_the_margin_step(g, name):
    fs = SETS[name]
    vehicle = X500 if name == "x500" else SIH_QUADX
    mapped = gains_to_px4(fs.project(g), vehicle)  # raises if any value is out of range
    for value_name, value in mapped.values.items():
        assert PX4_PARAMETERS[value_name].in_range(float(np.float32(value)))
        if value_name.endswith(("_I", "_I_ACC")):
            assert value >= 0.0  # no sign PX4 cannot store
    for env in ENVS.values():
        assert with_phase_margin(mapped, vehicle, env).margin_limited == ()


def test_projection_moves_an_infeasible_point_and_keeps_a_feasible_one():
    fs = SETS["x500"]
    inside = fs.project(np.zeros((6, 3)))
    assert fs.contains(inside) and not fs.contains(np.zeros((6, 3)))
    # the default learned helix gains are not PX4-feasible (MPC_Z_P, MC_ROLL_P, ...)
    outside = np.array([[1.633, 2.436, 0.1535], [1.56, 2.625, 0.1736], [1.963, 2.814, -0.0402],
                        [1.088, 0.1099, 0.5735], [1.095, 0.138, 0.3302],
                        [0.07578, 0.07092, 0.07523]])
    assert not fs.contains(outside)
    projected = fs.project(outside)
    assert fs.contains(projected) and not np.allclose(projected, outside)
    assert np.array_equal(projected[0], projected[1])  # PX4 shares x and y


def test_x_and_y_fly_the_projection_of_their_mean():
    """PX4 shares x and y: in the identity metric their common minimizer is the mean of the
    two estimates, so two estimates 0.1 % either side of a point of F both fly that point
    (not either estimate)."""
    fs = SETS["x500"]
    row = fs.rows[0]
    k = row[pr.R_K0] + 0.3 * (row[pr.R_K1] - row[pr.R_K0])
    p = row[pr.R_P0] + 0.3 * (row[pr.R_P1] - row[pr.R_P0])
    i_lo = max(row[pr.R_I0], 0.0)
    i = i_lo + 0.3 * (min(row[pr.R_I1], k * pr.image_factor.py_func(p)) - i_lo)
    assert pr.feasible_px4.py_func(row, fs.kmax, k, p, i)
    law = np.array(pr.inverse_px4.py_func(k, p, i, 1e9))
    rest = fs.project(np.zeros((6, 3)))[2:]
    out = fs.project(np.vstack([1.001 * law, 0.999 * law, rest]))
    assert np.allclose(out[0], law, rtol=1e-12, atol=0) and np.array_equal(out[0], out[1])
    assert np.array_equal(out[2:], rest) and fs.contains(out)


def test_every_gain_the_set_admits_keeps_the_tables_phase_margin():
    """On the margin boundary of roll and pitch (K at the set's own limit, at the tables'
    grid rate P and between their rate I points, where the interpolation is least sure), a
    gain the set admits keeps the margin the tables hold (45 + PM_TABLE_SLACK_DEG) in every
    environment the set was built for: the interpolation's error stays inside the 3 % the
    limit is taken lower (MARGIN_SAFETY)."""
    from rcac_companion.transfer.px4_mapping import PM_TABLE_SLACK_DEG

    checked, worst = 0, math.inf
    for name, fs in SETS.items():
        vehicle = X500 if name == "x500" else SIH_QUADX
        base = fs.project(np.zeros((6, 3)))
        for r, axis, k_name in ((2, "roll", "MC_ROLL_P"), (3, "pitch", "MC_PITCH_P")):
            row = fs.rows[r]
            unit = row[pr.R_UNIT]
            gp = np.geomspace(row[pr.R_GP0], row[pr.R_GP1], fs.kmax.shape[1])
            gi = np.linspace(0.0, row[pr.R_GI1], fs.kmax.shape[2])
            for p in gp[:-1]:
                for i in 0.5 * (gi[:-1] + gi[1:]):
                    k = pr.margin_limit.py_func(row, fs.kmax, p * unit, i * unit) * (1 - 1e-9)
                    if k >= row[pr.R_K1] or k * p < i:  # K the larger root: k > I / P
                        continue
                    g = base.copy()
                    g[r + 1] = pr.inverse_px4.py_func(k, p * unit, i * unit, 1e9)
                    if not fs.contains(g):
                        continue
                    values = gains_to_px4(g, vehicle).values
                    assert values[k_name] == pytest.approx(k, rel=1e-6)
                    pm = min(axis_margins(axis, values, vehicle, env).attitude_phase_margin_deg
                             for env in ENVS.values())
                    worst = min(worst, pm)
                    checked += 1
    assert checked >= 100
    assert worst >= 45.0 + PM_TABLE_SLACK_DEG, worst


def _damping_for_every_point(row, kmax, p, i, k):
    """_damping_for as it was written first: every grid point's exp, none skipped."""
    n_p = kmax.shape[1]
    lo, hi = math.log(row[pr.R_GP0]), math.log(row[pr.R_GP1])
    for j in range(n_p):
        pj = math.exp(lo + (hi - lo) * j / (n_p - 1)) * row[pr.R_UNIT]
        pj = min(max(pj, row[pr.R_P0] * (1.0 + pr.INSET)), row[pr.R_P1] * (1.0 - pr.INSET))
        if pj >= p and pr.margin_limit.py_func(row, kmax, pj, i) >= k:
            return pj
    return 0.0


def test_damping_search_skipping_the_points_below_p_finds_the_same_damping():
    """_damping_for starts one grid cell below P instead of at the grid's first point: the
    same damping, bit for bit, for P anywhere in (and at the ends of) the range, on and
    between the grid points, and K at, below and above the margin limits."""
    checked = 0
    for fs in SETS.values():
        for r in (2, 3):
            row = fs.rows[r]
            unit = row[pr.R_UNIT]
            grid = np.geomspace(row[pr.R_GP0], row[pr.R_GP1], fs.kmax.shape[1]) * unit
            ps = np.concatenate([grid, np.sqrt(grid[:-1] * grid[1:]), grid * (1 + 1e-15),
                                 [row[pr.R_P0] * (1.0 + pr.INSET), row[pr.R_P1] * (1 - 1e-7)]])
            for p in ps:
                for i in (row[pr.R_I0] * (1.0 + pr.INSET), 0.3 * unit):
                    lim = pr.margin_limit.py_func(row, fs.kmax, p, i)
                    for k in (0.5 * lim, lim, 1.5 * lim, 3.0 * lim):
                        want = _damping_for_every_point(row, fs.kmax, p, i, k)
                        assert pr._damping_for(row, fs.kmax, p, i, k) == want
                        checked += want > 0.0
    assert checked >= 100


def test_a_planted_bug_in_the_projection_is_caught(monkeypatch):
    """The retraction with one bound ignored (I_min) leaves the set: the property fails."""
    fs = SETS["x500"]
    rows = fs.rows.copy()
    rows[1, pr.R_I0] = 0.0  # forget MPC_Z_VEL_I_ACC >= 0.2
    broken = dataclasses.replace(fs, rows=rows)
    p = broken.project(np.array([[1, 2, 0.1]] * 2 + [[1.0, 5.0, -0.5]] + [[1, 0.2, 0.1]] * 3))
    assert not fs.contains(p)


def test_margin_table_agrees_with_the_margin_check():
    """At the table's limit the attitude loop has the asked phase margin (to its grid), a
    little above it has less."""
    p_grid, i_grid = np.array([0.08, 0.15, 0.3]), np.array([0.0, 0.2])
    table = attitude_gain_limits("roll", X500, ENVS["default"], p_grid, i_grid, 45.0)
    checked = 0
    for a, p in enumerate(p_grid):
        for b, i in enumerate(i_grid):
            k = table[a, b]
            if not math.isfinite(k) or k > 12.0:
                continue
            values = {"MC_ROLL_P": 0.99 * k, "MC_ROLLRATE_P": p, "MC_ROLLRATE_I": i,
                      "MC_ROLLRATE_D": 0.0, "MC_ROLLRATE_K": 1.0}
            assert axis_margins("roll", values, X500, ENVS["default"]) \
                .attitude_phase_margin_deg >= 44.5
            values["MC_ROLL_P"] = 1.2 * k
            above = axis_margins("roll", values, X500, ENVS["default"])
            if above.rate_phase_margin_deg > 30.0:  # a resonant rate loop: the table is safe,
                assert above.attitude_phase_margin_deg < 45.0  # not tight (docstring)
            checked += 1
    assert checked >= 3


def test_ideal_default_is_bit_identical_to_no_plant():
    mission, hp = load_mission("waypoint"), load_hyperparameters("default")
    a = simulate(ClosedLoop(mission, hp, PAPER), 30.0, chunks=1)
    b = simulate(ClosedLoop(mission, hp, PAPER, plant=None, feasible=None), 30.0, chunks=1)
    assert np.array_equal(a.gains, b.gains) and np.array_equal(a.state, b.state)


def test_rotor_wrench_is_the_target_plants():
    """The learning's rotors produce the wrench the target plant computes from the same
    rotor states (thrust model, geometry, moment ratio), for both thrust models."""
    from rcac_companion.learning.learn import ClosedLoop as CL
    from rcac_companion.learning.learn import rhs_kernel

    for v in (X500, SIH_QUADX):
        loop = CL(load_mission("waypoint"), load_hyperparameters("default"), v,
                  plant=LearningPlant(v))
        x = loop.initial_state()
        n = v.rotors.count
        lo, hi = v.rotors.state_limits
        x[x.size - n:] = np.linspace(lo + 0.2 * (hi - lo), lo + 0.8 * (hi - lo), n)
        dx, out = np.empty_like(x), np.empty(91)
        rhs_kernel(0.0, x, dx, out, *loop.args(), np.empty(64))
        p, xy, d = plant_parameters(v)
        body = np.concatenate([x[:13], x[x.size - n:]])
        t, tx, ty, tz = rotor_wrench(body, p, xy, d)
        assert out[72] == pytest.approx(t, rel=1e-12)
        assert out[73:76] == pytest.approx([tx, ty, tz], rel=1e-12, abs=1e-12)


def test_vehicle_plant_changes_the_learning_and_lags_follow():
    mission, hp = load_mission("helix"), with_vehicle_limits(load_hyperparameters("default"),
                                                             SIH_QUADX)
    plant = LearningPlant(SIH_QUADX, delays=delays_of(ENVS["px4-gps"], "px4-gps"))
    run, gs = learn_gains(mission, hp, SIH_QUADX, 40.0, plant=plant)
    ideal, ideal_gs = learn_gains(mission, load_hyperparameters("default"), SIH_QUADX, 40.0)
    assert not np.allclose(run.gains, ideal.gains, rtol=1e-3)
    assert (run.rtol, run.atol) == VEHICLE_TOLERANCE and (ideal.rtol, ideal.atol) == (1e-8, 1e-10)
    assert gs.provenance["integrator"].startswith(
        "adaptive Dormand-Prince 5(4), rtol 1e-6, atol 1e-8, max step 0.1 s (the vehicle")
    assert ideal_gs.provenance["integrator"] == \
        "adaptive Dormand-Prince 5(4), rtol 1e-8, atol 1e-10, max step 0.1 s"
    assert gs.provenance["learning_plant"]["feedback_lags"]["environment"] == "px4-gps"
    assert "rotors" in gs.provenance["method"]
    # the lagged position follows the true one within the lag's reach
    x = run.final_state
    d0 = x.size - 12
    assert np.allclose(x[d0:d0 + 3], x[0:3], atol=0.01)


def test_vehicle_default_tolerance_keeps_the_gains_within_its_bound():
    """The vehicle plant's default tolerance (rtol 1e-6, atol 1e-8) against the same run at
    rtol 1e-11: every learned gain within VEHICLE_TOLERANCE_BOUND (1e-3) relative. The x500
    waypoint run on the vehicle is the one of the eight measured (bench_learning.py
    --tolerance) that comes closest (5.3e-4; 1.0e-3 at rtol 3e-6, 1.6e-3 at 1e-5)."""
    hp, plant, feasible = learning_setup(load_hyperparameters("default"), X500, "vehicle",
                                         "px4-gps")
    run, gs = learn_gains(load_mission("waypoint"), hp, X500, plant=plant)
    assert (run.rtol, run.atol) == VEHICLE_TOLERANCE
    tight = simulate(run.loop, 100.0, rtol=1e-11, atol=1e-13, chunks=1)
    rel = np.max(np.abs(run.gains - tight.gains) / np.abs(tight.gains))
    assert rel <= VEHICLE_TOLERANCE_BOUND, rel


@pytest.mark.parametrize("vehicle", ["x500", "sih-quadx"])
def test_px4_ready_run_needs_no_clamp_and_no_margin_step(tmp_path, capsys, vehicle):
    out = tmp_path / "g.toml"
    assert main(["learn", "--mission", "waypoint", "--vehicle", vehicle, "--environment",
                 "px4-gps", "--px4-ready", "--out", str(out), "--no-plots", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["px4_ready"]["in_feasible_set"] and summary["px4_ready"]["changed"] == []
    from rcac_companion.gains import load_gains

    v = X500 if vehicle == "x500" else SIH_QUADX
    mapped = gains_to_px4(load_gains(out).values, v)  # no clamp asked: raises if needed
    assert mapped.clamped == ()
    assert with_phase_margin(mapped, v, ENVS["default"]).margin_limited == ()
    assert with_phase_margin(mapped, v, ENVS["px4-gps"]).margin_limited == ()


@pytest.mark.parametrize("argv, match", [
    (["--px4-ready"], "--px4-ready needs --vehicle"),
    (["--vehicle", "{norotors}", "--px4-ready"], "has no actuator dynamics"),
    (["--vehicle", "{norotors}", "--environment", "px4-gps"], "has no actuator dynamics"),
    (["--vehicle", "x500", "--environment", "mars"], "unknown environment 'mars'"),
    (["--vehicle", "x500", "--px4-ready", "--plant", "ideal"], "cannot be combined"),
])
def test_bad_input_is_one_line(tmp_path, capsys, argv, match):
    norotors = tmp_path / "bare.toml"
    norotors.write_text('name = "bare"\nmass_kg = 1.2\ninertia_kg_m2 = [0.01, 0.01, 0.02]\n')
    argv = [a.format(norotors=norotors) for a in argv]
    out = tmp_path / "g.toml"
    code = main(["learn", *argv, "--out", str(out), "--no-plots"])
    err = capsys.readouterr().err
    assert code != 0 and match in err
    assert err.count("\n") == 1 and err.startswith("rcac-companion: error: ")
    assert not out.exists()


def test_ranges_leaving_no_feasible_gain_are_one_line(monkeypatch):
    """MPC_Z_VEL_I_ACC's minimum raised so far that no MPC_Z_P in range can hold it in the
    law (I <= K (sqrt(1 + P) - 1)^2): refused naming the loop."""
    import sim.px4_parameters as pp

    old = pp.PX4_PARAMETERS["MPC_Z_VEL_I_ACC"]
    monkeypatch.setitem(pp.PX4_PARAMETERS, "MPC_Z_VEL_I_ACC",
                        dataclasses.replace(old, minimum=50.0, maximum=60.0))
    with pytest.raises(RcacError) as exc:
        px4_feasible_set(X500, ENVS)
    text = str(exc.value)
    assert "no feasible gain" in text and "z loop" in text and "\n" not in text


def test_tune_predicted_px4_scores_the_predicted_flight(tmp_path):
    from rcac_companion.tuning.search import Task, evaluate_point

    space = tmp_path / "space.toml"
    space.write_text('base = "default"\n[dimensions.r_theta_xy]\nloops = ["x", "y"]\n'
                     'field = "r_theta"\nlow = 1e3\nhigh = 1e4\n')
    task = Task(str(space), ("waypoint",), "predicted-px4", duration_s=40.0,
                vehicle="sih-quadx", px4_ready=True)
    res = evaluate_point(task, {"r_theta_xy": 3e3})
    assert res["status"] == "ok", res["reason"]
    pred = res["predicted"]["waypoint"]
    assert res["score"] == pytest.approx(pred["learned_m"] / pred["baseline_m"])
    assert res["mapping_changes"] == 0


def test_lumped_lags_add_no_states_and_lengthen_the_rotor_lag():
    env = ENVS["px4-gps"]
    d = delays_of(env, "px4-gps")
    lumped = LearningPlant(X500, delays=d, lumped=True)
    separate = LearningPlant(X500, delays=d)
    assert lumped.extra_states() == 4 and separate.extra_states() == 16
    ext, _ = lumped.arrays(100)
    from rcac_companion.learning import vehicle_plant as vp

    assert ext[vp.EXT_TUP] == pytest.approx(X500.rotors.time_constant_up_s + d.rate_s)
    assert ext[vp.EXT_DELAYS] == 0.0 and ext[vp.EXT_CMD_DELAY] == env.command_delay_s
    assert d.rate_s == pytest.approx(0.005 + 0.001 + math.sqrt(2) / (2 * math.pi * 40.0))


def test_fly_uploads_a_px4_ready_gains_file_without_clamp(tmp_path, capsys):
    """fly's own mapping (flight/session.gains_parameters, clamp off, the margin step on)
    takes a --px4-ready gains file as learned: nothing refused, nothing lowered."""
    from rcac_companion.flight.session import gains_parameters

    out = tmp_path / "g.toml"
    assert main(["learn", "--mission", "helix", "--vehicle", "sih-quadx", "--px4-ready",
                 "--duration", "60", "--out", str(out), "--no-plots", "--json"]) == 0
    capsys.readouterr()
    source = gains_parameters(out, SIH_QUADX, clamp=False)
    assert not any(n.startswith(("CLAMPED", "MARGIN", "WARNING")) for n in source.notes)


@pytest.mark.parametrize("argv, match", [
    (["--objective", "source", "--px4-ready"], "applies to --objective predicted-px4 only"),
    (["--objective", "predicted-px4", "--vehicle", "{norotors}"], "has no actuator dynamics"),
    (["--objective", "predicted-px4", "--environment", "mars"], "unknown environment 'mars'"),
])
def test_tune_bad_input_is_one_line(tmp_path, capsys, argv, match):
    norotors = tmp_path / "bare.toml"
    norotors.write_text('name = "bare"\nmass_kg = 1.2\ninertia_kg_m2 = [0.01, 0.01, 0.02]\n')
    argv = [a.format(norotors=norotors) for a in argv]
    code = main(["tune", *argv, "--budget", "1", "--workers", "1", "--out",
                 str(tmp_path / "t"), "--no-plots"])
    err = capsys.readouterr().err
    assert code != 0 and match in err
    assert err.count("\n") == 1 and err.startswith("rcac-companion: error: ")
    assert not (tmp_path / "t" / "results.jsonl").exists()


def test_learning_on_a_vehicle_without_px4_ready_says_what_the_mapping_changes(tmp_path,
                                                                                capsys):
    """`learn --vehicle x500` (its rotors, not PX4's ranges): the gains need fly --clamp, and
    learn says which values the mapping changes (on the simulated x500 such helix gains rang
    into the 35-deg tilt abort; validate predicts them unstable). --px4-ready's need none."""
    out = tmp_path / "g.toml"
    assert main(["learn", "--mission", "helix", "--vehicle", "x500", "--duration", "60",
                 "--out", str(out), "--no-plots", "--json"]) == 0
    captured = capsys.readouterr()
    changed = json.loads(captured.out)["px4_mapping_changes"]
    from rcac_companion.gains import load_gains
    from rcac_companion.transfer.px4_mapping import mapping_changes

    assert changed and changed == mapping_changes(load_gains(out).values, X500)
    assert f"the mapping changes {len(changed)} values" in captured.err
    assert "MPC_XY_P" in changed  # learned past PX4's maximum of 2
