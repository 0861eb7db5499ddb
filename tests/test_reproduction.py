"""Issue 12, reproducing the paper's gain table: the preset that does, the options the study
(benchmarks/reproduction_study.py, docs/reproduction.md) tests, and their validation.

Every learning run here is the deterministic 100-s run of ``simulate`` (dopri5 unless
stated), cached per session; the pinned numbers were measured with this code.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rcac_companion.cli import main
from rcac_companion.errors import HyperparameterError
from rcac_companion.gains import LOOPS
from rcac_companion.learning.controller import (
    M_SIZE,
    ControllerOptions,
    InnerRates,
    ppi_update,
)
from rcac_companion.learning.hyperparameters import (
    controller_options,
    load_hyperparameters,
    preset_path,
)
from rcac_companion.learning.learn import ClosedLoop, simulate
from rcac_companion.learning.paper import PAPER_GAINS
from rcac_companion.learning.setup import LearningSetup
from rcac_companion.missions import load_mission
from sim.rotations import quat_to_rotation, rotation_to_euler321
from sim.vehicles import PAPER

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ("waypoint", "helix")
KP = (0, 1)  # k_p1, k_p2: the gains the reproduction is scored on


@functools.cache
def run_with(mission: str, preset: str = "paper", controller: tuple = (), setup: tuple = (),
             integrator: str = "dopri5"):
    """A 100-s learning run of ``preset`` with some [controller] and [setup] fields set."""
    hp = load_hyperparameters(preset)
    hp = dataclasses.replace(
        hp, controller=dataclasses.replace(hp.controller, **dict(controller)),
        setup=dataclasses.replace(hp.setup, **dict(setup)))
    return simulate(ClosedLoop(load_mission(mission), hp, PAPER), 100.0, integrator=integrator)


def gain(run, loop: str, k: int) -> float:
    assert run.status == "ok", run.message
    return float(run.gains[LOOPS.index(loop), k])


def log_ratios(run, mission: str) -> np.ndarray:
    """(6, 2) log10(learned / paper) of k_p1, k_p2 (a gain <= 0 counts as -3)."""
    paper = np.array([PAPER_GAINS[mission][loop] for loop in LOOPS])[:, KP]
    ours = run.gains[:, KP]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(ours > 0.0, np.log10(ours / paper), -3.0)


# ------------------------------------------------------------------ the reproduction itself

def test_paper_reproduction_is_within_2x_of_the_table_and_paper_is_not():
    """The deliverable: every k_p1 and k_p2 of both missions within a factor of 2; the
    ``paper`` preset is not (distance 0.609, worst 1.48 as measured)."""
    best = np.concatenate([log_ratios(run_with(m, "paper-reproduction"), m) for m in MISSIONS])
    paper = np.concatenate([log_ratios(run_with(m, "paper"), m) for m in MISSIONS])
    assert np.max(np.abs(best)) <= 0.30          # measured 0.28 (helix pitch k_p1)
    assert np.mean(best ** 2) < 0.03             # measured 0.022
    assert np.max(np.abs(paper)) > 1.0           # measured 1.48 (helix yaw k_p2)
    assert np.mean(paper ** 2) > 0.5             # measured 0.609


# Measured with this code (rounded to 10 digits). Margin: relative 1e-6. The run is
# deterministic (same inputs, same bits), so 1e-6 only leaves room for another machine's
# libm; what the reproduction depends on moves these by far more (one degree less of yaw
# step moves the helix x k_p2 by 10-15%, the exact minimizer moves roll k_p1 8x).
PINNED = {
    "waypoint": [[0.1980007906, 0.6059111652], [0.1686976563, 0.6776343483],
                 [0.6447360723, 0.5061687842], [0.095157934, 0.0286147673],
                 [0.0774313696, 0.0207838167], [0.4074875718, 0.4569714414]],
    "helix": [[0.3195788967, 0.2834878006], [0.3408520873, 0.2274399936],
              [0.767870307, 0.5631642682], [0.0774214196, 0.0363849268],
              [0.1056921343, 0.0350410238], [0.4074032592, 0.4569779562]],
}


@pytest.mark.parametrize("mission", MISSIONS)
def test_paper_reproduction_gains_are_pinned(mission):
    run = run_with(mission, "paper-reproduction")
    np.testing.assert_allclose(run.gains[:, KP], PINNED[mission], rtol=1e-6)


def test_yaw_gains_are_the_same_in_both_missions_as_in_the_paper():
    """The paper's clue: its yaw gains are identical in both missions to four digits. With
    the reference yaw step, ours are too (the yaw loop learns in its first seconds, before
    the outer loops move), and its k_i is ~0 as the paper's (1e-9, 1.7e-8)."""
    wp, hx = (run_with(m, "paper-reproduction") for m in MISSIONS)
    for k in KP:
        assert gain(wp, "yaw", k) == pytest.approx(gain(hx, "yaw", k), rel=1e-3)
    assert abs(gain(wp, "yaw", 2)) < 1e-6 and abs(gain(hx, "yaw", 2)) < 1e-6
    base_wp, base_hx = (run_with(m, "paper") for m in MISSIONS)
    assert gain(base_wp, "yaw", 0) / gain(base_hx, "yaw", 0) > 2.0  # the paper preset: 3x apart


def test_the_preset_records_its_setup_in_the_gains_file_provenance(tmp_path, capsys):
    out = tmp_path / "g.toml"
    assert main(["learn", "--mission", "waypoint", "--hyperparameters", "paper-reproduction",
                 "--no-plots", "--json", "--out", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(np.array(summary["gains"]["roll"][:2]),
                               PINNED["waypoint"][3], rtol=1e-6)
    from rcac_companion.gains import load_gains

    hp = load_gains(out).provenance["hyperparameters"]
    assert hp["name"] == "paper-reproduction"
    assert hp["setup"] == {"initial_euler_deg": [0.0, 0.0, 0.0], "yaw_step_deg": 15.0,
                           "yaw_step_s": 0.0, "minimizer": "printed", "performance": "r-y"}


def test_study_prints_both_distances_from_one_command():
    res = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "reproduction_study.py"),
                          "--only", "paper", "best", "--json"], capture_output=True, text=True,
                         timeout=300, cwd=ROOT, env={"PYTHONPATH": str(ROOT), "PATH": ""})
    assert res.returncode == 0, res.stderr
    results = {r["name"]: r for r in json.loads(res.stdout)["results"]}
    assert results["paper"]["distance"] == pytest.approx(0.609, abs=0.001)
    assert results["best"]["distance"] == pytest.approx(0.022, abs=0.001)
    assert results["best"]["max_abs"] <= 0.30 < results["paper"]["max_abs"]


# ------------------------------------------- each option moves the gains as the study says

def test_a_start_yaw_error_makes_the_yaw_loop_learn_the_same_in_both_missions():
    """paper preset: yaw k_p1 0.0785 (waypoint) and 0.026 (helix) with no yaw excitation;
    an initial yaw 30 deg off the reference: 0.655 and 0.652 (the paper's 0.6490 in both;
    with the exact minimizer the later roll/pitch coupling still adds 0.6%)."""
    setup = (("initial_euler_deg", (0.0, 0.0, 30.0)),)
    wp, hx = (run_with(m, setup=setup) for m in MISSIONS)
    assert gain(wp, "yaw", 0) > 5 * gain(run_with("waypoint"), "yaw", 0)
    assert gain(wp, "yaw", 0) == pytest.approx(gain(hx, "yaw", 0), rel=0.01)
    assert np.degrees(wp.euler[0, 2]) == pytest.approx(30.0, abs=1e-9)


def test_a_yaw_reference_step_starts_at_its_time_and_excites_the_yaw_loop():
    now = run_with("waypoint", setup=(("yaw_step_deg", 30.0),))
    assert gain(now, "yaw", 0) > 5 * gain(run_with("waypoint"), "yaw", 0)  # 0.648 vs 0.0785
    later = run_with("waypoint", setup=(("yaw_step_deg", 30.0), ("yaw_step_s", 50.0)))
    yaw_ref = np.degrees(later.euler_reference[:, 2])
    assert np.all(yaw_ref[later.t < 50.0] == 0.0)
    assert np.allclose(yaw_ref[later.t >= 50.0], 30.0)


def test_inner_angles_in_degrees_raise_the_roll_gain():
    """Measured: roll k_p1 0.654 -> 1.99 (the study: degrees move away from the paper)."""
    deg = run_with("waypoint", controller=(("inner_angle_unit", "deg"),))
    assert gain(deg, "roll", 0) > 2 * gain(run_with("waypoint"), "roll", 0)


def test_body_rates_lower_the_yaw_rate_gain():
    """Measured: yaw k_p2 0.092 -> 0.030 (the Euler-rate coupling of roll and pitch into the
    yaw rate is what excites the yaw loop in the paper preset's run)."""
    body = run_with("waypoint", controller=(("inner_rates", InnerRates.BODY),))
    assert gain(body, "yaw", 1) < 0.5 * gain(run_with("waypoint"), "yaw", 1)


def test_a_larger_torque_per_unit_of_u_lowers_the_inner_gains():
    """Measured (torque = 3 u): yaw k_p1 0.0785 -> 0.024, roll k_p2 0.059 -> 0.037."""
    scaled = run_with("waypoint", controller=(("inner_torque_scale", (3.0, 3.0, 3.0)),))
    base = run_with("waypoint")
    assert gain(scaled, "yaw", 0) < 0.5 * gain(base, "yaw", 0)
    assert gain(scaled, "roll", 1) < 0.8 * gain(base, "roll", 1)


def test_an_acceleration_output_of_the_outer_loop_lowers_the_x_gain():
    """Measured (F_d = m u): x k_p1 0.360 -> 0.292."""
    scaled = run_with("waypoint", controller=(("outer_force_scale", (1.56, 1.56, 1.56)),))
    assert gain(scaled, "x", 0) < 0.9 * gain(run_with("waypoint"), "x", 0)


@pytest.mark.parametrize("setup", [
    (("minimizer", "printed"),),      # theta = P b with z = y - r: -2 theta*, positive feedback
    (("performance", "r-y"),),        # the exact minimizer with z = r - y: positive feedback
])
def test_one_sign_flip_alone_is_positive_feedback_and_diverges(setup):
    run = run_with("waypoint", setup=setup)
    assert run.status == "diverged" and float(run.message.split("t = ")[1].split(" ")[0]) < 10.0


def test_the_printed_minimizer_with_z_r_minus_y_lowers_the_inner_gains_tenfold():
    """The reading that closes the inner-loop gap: roll k_p1 0.654 -> 0.083 (paper 0.060)."""
    printed = run_with("waypoint", setup=(("minimizer", "printed"), ("performance", "r-y")))
    assert gain(printed, "roll", 0) < 0.2 * gain(run_with("waypoint"), "roll", 0)
    assert gain(printed, "roll", 0) == pytest.approx(PAPER_GAINS["waypoint"]["roll"][0],
                                                     rel=0.5)


def test_matlab_ode45_tolerances_change_the_gains_by_under_a_percent():
    """The solver is excluded as the cause: ode45 at RelTol 1e-3 and max step 2 s gives other
    gains than dopri5 at 1e-8 (the option does something), but within 1%."""
    loose = run_with("waypoint", integrator="ode45")
    tight = run_with("waypoint")
    assert not np.array_equal(loose.gains, tight.gains)
    np.testing.assert_allclose(loose.gains[:, KP], tight.gains[:, KP], rtol=0.01)
    assert np.max(np.diff(loose.t)) > 0.1  # larger steps than dopri5's 0.1-s cap


# ---------------------------------------------------------------- defaults and validation

def test_the_new_options_default_to_the_old_law():
    assert ControllerOptions().as_dict() == {"gravity_feedforward": True,
                                             "velocity_feedforward": False,
                                             "thrust_mode": "magnitude"}
    assert "setup" not in load_hyperparameters("paper").as_dict()
    assert load_hyperparameters("default").setup == LearningSetup()


def test_initial_attitude_is_the_requested_euler_angles():
    setup = LearningSetup(initial_euler_deg=(10.0, -20.0, 135.0))
    r = quat_to_rotation(*setup.initial_quaternion())
    angles = rotation_to_euler321(r[0], r[3], r[6], r[7], r[8])
    np.testing.assert_allclose(np.degrees(angles), [10.0, -20.0, 135.0], atol=1e-12)


def test_the_flight_law_applies_the_inner_and_outer_unit_options():
    """validate flies a gains file's options with ppi_update: a torque scale of 2 doubles the
    torque, a force scale changes the thrust, body rates change what the rate term sees."""
    def torque(options, gyro=(0.1, 0.2, 0.3), tilt=0.3):
        meas = np.zeros(13)
        meas[6:10] = [math.cos(tilt / 2), math.sin(tilt / 2), 0.0, 0.0]  # rolled by tilt
        meas[10:13] = gyro
        gains = np.tile([0.5, 0.2, 0.1], (6, 1))
        mem, u = np.zeros(M_SIZE), np.zeros(4)
        ppi_update(0, 1, 0.004, meas, np.array([1.0, 1.0, -1.0, 0, 0, 0, 0.2]), gains,
                   options.as_array(), 1.56, 9.81, np.eye(4), 100.0, mem, u)
        return mem[9:12].copy(), mem[6]
    base_tau, base_thrust = torque(ControllerOptions())
    tau2, _ = torque(ControllerOptions(inner_torque_scale=(2.0, 2.0, 2.0)))
    np.testing.assert_allclose(tau2, 2 * base_tau, rtol=1e-12)
    _, thrust = torque(ControllerOptions(outer_force_scale=(1.56, 1.56, 1.56)))
    assert thrust != base_thrust
    body, _ = torque(ControllerOptions(inner_rates=InnerRates.BODY))
    assert not np.allclose(body, base_tau)


def test_gains_file_controller_options_round_trip():
    opts = ControllerOptions(inner_angle_unit="deg", inner_rates=InnerRates.BODY,
                             inner_torque_scale=(2.0, 2.0, 1.0), outer_force_scale=(1.56,) * 3)
    assert controller_options(opts.as_dict(), "provenance") == opts


def _file_with(tmp_path: Path, table: str, line: str) -> str:
    text = preset_path("paper").read_text()
    if f"[{table}]" in text:
        text = text.replace(f"[{table}]\n", f"[{table}]\n{line}\n")
    else:
        text += f"\n[{table}]\n{line}\n"
    path = tmp_path / "hp.toml"
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize("table, line, match", [
    ("controller", 'inner_angle_unit = "grad"', "inner_angle_unit"),
    ("controller", 'inner_rates = "gyro"', "inner_rates"),
    ("controller", "inner_torque_scale = 0", "inner_torque_scale: must be positive"),
    ("controller", "inner_torque_scale = [1.0, 2.0]", "expected 3 numbers"),
    ("controller", "outer_force_scale = 1e9", "outer_force_scale needs three numbers in"),
    ("setup", 'minimizer = "P b"', "minimizer"),
    ("setup", 'performance = "e"', "performance"),
    ("setup", "initial_euler_deg = [0.0, 95.0, 0.0]", "within +-80 deg"),
    ("setup", "initial_euler_deg = [0.0, 0.0]", "expected 3 numbers"),
    ("setup", "yaw_step_deg = 200.0", "yaw_step_deg must be within +-180 deg"),
    ("setup", "yaw_step_s = -1.0", "yaw_step_s must be a time >= 0 s"),
    ("setup", "gain_scale = 2.0", "unknown key(s) 'gain_scale'"),
])
def test_bad_new_fields_are_one_clear_line(tmp_path, table, line, match):
    path = _file_with(tmp_path, table, line)
    with pytest.raises(HyperparameterError) as info:
        load_hyperparameters(path)
    message = str(info.value)
    assert match in message and "\n" not in message and path in message


def test_learn_refuses_a_bad_new_field_in_one_line(tmp_path, capsys):
    path = _file_with(tmp_path, "setup", 'minimizer = "P b"')
    out = tmp_path / "g.toml"
    assert main(["learn", "--hyperparameters", path, "--no-plots", "--out", str(out)]) != 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "minimizer" in err and not out.exists()
