"""Bad input never ends in a traceback (issue 10): one line on stderr,
``rcac-companion: error: ...``, a non-zero exit status, nothing written, and no work started.

One test (or one parametrized row) per input of the issue's table, plus the upper bounds of
the command-line numbers and the reference integrator's divergence guard.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from conftest import learning_run
from rcac_companion.cli import common as cli
from rcac_companion.cli import main
from rcac_companion.errors import DivergedError, GainsFileError, HyperparameterError, RcacError
from rcac_companion.gains import MAX_ABS_GAIN, GainSet, load_gains, save_gains
from rcac_companion.learning.hyperparameters import load_hyperparameters, preset_path

NOT_UTF8 = b'name = "caf\xe9"\n'  # Latin-1, as an editor on another system might save it


def one_line_error(capsys, code, expected_code=None):
    """The stderr of a refused command: exactly one line with the error prefix."""
    err = capsys.readouterr().err
    assert code != 0 if expected_code is None else code == expected_code, err
    assert err.count("\n") == 1 and err.startswith("rcac-companion: error: "), err
    return err


def small_gains(tmp_path, edit=None):
    """A valid gains file (all 18 gains distinct, within bounds), optionally edited."""
    path = save_gains(GainSet(np.arange(1, 19, dtype=float).reshape(6, 3) / 7.0),
                      tmp_path / "gains.toml")
    if edit is not None:
        path.write_text(edit(path.read_text()))
    return path


def nothing_in(folder):
    return not folder.exists() or not any(folder.iterdir())


# ---------------------------------------------------------------- non-UTF-8 files
@pytest.mark.parametrize("argv", [
    ["learn", "--mission", "{bad}", "--out", "{out}/g.toml"],
    ["learn", "--hyperparameters", "{bad}", "--out", "{out}/g.toml"],
    ["validate", "{bad}", "--out", "{out}"],
    ["validate", "{gains}", "--mission", "{bad}", "--out", "{out}"],
    ["params", "export", "{bad}", "--out", "{out}/x500"],
    ["tune", "--space", "{bad}", "--out", "{out}"],
], ids=["mission", "hyperparameters", "gains-validate", "mission-validate", "gains-export",
        "space"])
def test_non_utf8_files_are_one_line(tmp_path, logs_tmp, capsys, argv):
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(NOT_UTF8)
    gains = small_gains(tmp_path)
    out = tmp_path / "out"
    argv = [a.format(bad=bad, out=out, gains=gains) for a in argv]
    err = one_line_error(capsys, main(argv + (["--no-plots"] if argv[0] != "params" else [])))
    assert f"{bad}: not a text file in UTF-8" in err
    assert not out.exists() and not logs_tmp.exists()


# ---------------------------------------------------------------- tune seeds
@pytest.mark.parametrize("argv, match", [
    (["--seed", "-1"], "argument --seed: must be a whole number >= 0, got '-1'"),
    (["--seed", "4294967296", "--method", "de"],
     "argument --seed: must be at most 4294967295 (seeds are 32-bit)"),
    (["--seed", "1.5"], "'1.5' is not a whole number"),
])
def test_bad_tune_seeds_are_refused_before_any_work(tmp_path, capsys, argv, match):
    out = tmp_path / "o"
    err = one_line_error(capsys, main(["tune", *argv, "--budget", "2", "--out", str(out)]), 2)
    assert match in err
    assert not out.exists()


def tiny_space(tmp_path):
    p = tmp_path / "space.toml"
    p.write_text('base = "paper"\n[dimensions.r]\nloops = ["x", "y"]\nfield = "r_theta"\n'
                 "low = 1e3\nhigh = 1e5\npoints = 2\n")
    return str(p)


def test_search_refuses_bad_seeds_and_writes_nothing(tmp_path):
    from rcac_companion.tuning.search import Executor, search

    for seed in (-1, 2**32, 1.5, True):
        with pytest.raises(RcacError, match="seed must be a whole number from 0 to 4294967295"):
            search(tiny_space(tmp_path), ["waypoint"], "de", 2, "source", Executor(1),
                   tmp_path / "o", seed=seed)
    assert not (tmp_path / "o").exists()


def test_a_search_that_fails_before_any_point_leaves_nothing_to_resume(tmp_path):
    """The corrected command must not be told to pass --resume (issue 10)."""
    from rcac_companion.tuning.search import Executor, search

    class Broken(Executor):
        def map_chunks(self, task, chunks):
            raise RuntimeError("scheduler lost")
            yield  # a generator, as the real one

    out = tmp_path / "o"
    with pytest.raises(RuntimeError, match="scheduler lost"):
        search(tiny_space(tmp_path), ["waypoint"], "grid", 1, "source", Broken(1), out)
    assert not (out / "results.jsonl").exists() and not (out / "search.json").exists()
    result = search(tiny_space(tmp_path), ["waypoint"], "grid", 1, "source", Executor(1), out)
    assert result.evaluated == 1 and (out / "search.json").exists()


def test_an_unreadable_search_json_is_one_line(tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "results.jsonl").write_text("")
    (out / "search.json").write_bytes(b"\xff\xfe{")
    err = one_line_error(capsys, main(["tune", "--space", tiny_space(tmp_path), "--method",
                                       "grid", "--budget", "1", "--workers", "1", "--out",
                                       str(out), "--resume", "--no-plots"]), 1)
    assert "not a readable search.json" in err


# ---------------------------------------------------------------- learn: steps and --out
@pytest.fixture
def no_learning(monkeypatch):
    """Fail the test if a learning run starts: refusals must come before the work."""
    import rcac_companion.learning.learn as learn

    def refuse(*args, **kwargs):
        raise AssertionError("the learning run started")

    monkeypatch.setattr(learn, "learn_gains", refuse)


@pytest.mark.parametrize("argv, match", [
    (["--integrator", "rk4", "--step", "1e-300"],
     "--step: 1e-300 s would take 1e+302 RK4 steps for 100 s; at most 1e+07 (a step of at "
     "least 1e-05 s)"),
    (["--integrator", "rk4", "--step", "1e-6"], "would take 1e+08 RK4 steps for 100 s"),
    (["--integrator", "rk4", "--duration", "1000", "--step", "1e-5"],
     "at most 1e+07 (a step of at least 0.0001 s)"),
    (["--step", "1e-300"], "--step: 1e-300 s is below the smallest Dormand-Prince step 1e-10 s"),
])
def test_steps_that_would_run_for_hours_are_refused(tmp_path, logs_tmp, capsys, no_learning,
                                                    argv, match):
    out = tmp_path / "g.toml"
    err = one_line_error(capsys, main(["learn", *argv, "--out", str(out), "--no-plots"]), 1)
    assert match in err
    assert not out.exists() and not logs_tmp.exists()


def test_simulate_refuses_too_many_rk4_steps_at_once():
    from rcac_companion.learning.learn import MAX_RK4_STEPS, ClosedLoop, simulate
    from rcac_companion.missions import load_mission
    from sim.vehicles import PAPER

    loop = ClosedLoop(load_mission("helix"), load_hyperparameters("default"), PAPER)
    started = time.perf_counter()
    for step in (1e-300, 100.0 / MAX_RK4_STEPS / 2):
        with pytest.raises(ValueError, match="RK4 steps for 100 s; at most 1e"):
            simulate(loop, 100.0, step, integrator="rk4")
    assert time.perf_counter() - started < 1.0


def test_learn_help_states_the_step_limit(capsys):
    from rcac_companion.learning.learn import MAX_RK4_STEPS

    assert main(["learn", "--help"]) == 0
    assert f"more than {MAX_RK4_STEPS:.0e} steps" in " ".join(capsys.readouterr().out.split())


def test_learn_out_existing_folder_is_refused_before_the_run(tmp_path, logs_tmp, capsys,
                                                              no_learning):
    folder = tmp_path / "existing"
    folder.mkdir()
    plots = tmp_path / "p"
    err = one_line_error(capsys, main(["learn", "--out", str(folder), "--plots", str(plots)]), 1)
    assert f"--out {folder}: is a folder; give the gains file to write, e.g. " \
           f"{folder / 'gains.toml'}" in err
    assert nothing_in(folder) and not plots.exists() and not logs_tmp.exists()


@pytest.mark.parametrize("argv", [
    ["learn", "--out", ""],
    ["learn", "--plots", " "],
    ["validate", "--out", ""],
    ["validate", "--record", ""],
    ["tune", "--out", ""],
    ["params", "export", "--out", ""],
])
def test_empty_output_paths_are_usage_errors(tmp_path, logs_tmp, capsys, no_learning, argv):
    err = one_line_error(capsys, main(argv), 2)
    assert "an empty path names no file or folder" in err
    assert not logs_tmp.exists()


def test_params_export_out_existing_folder_is_refused(tmp_path, logs_tmp, capsys):
    folder = tmp_path / "params"
    folder.mkdir()
    err = one_line_error(capsys, main(["params", "export", str(small_gains(tmp_path)),
                                       "--out", str(folder), "--clamp"]), 1)
    assert f"--out {folder}: is a folder; give a path without suffix, e.g. {folder}/x500" in err
    assert nothing_in(folder) and not (tmp_path / "params.params").exists()


def test_tune_out_that_is_a_file_is_refused(tmp_path, capsys):
    out = tmp_path / "o"
    out.write_text("not a folder")
    err = one_line_error(capsys, main(["tune", "--space", tiny_space(tmp_path), "--budget", "1",
                                       "--workers", "1", "--out", str(out)]), 1)
    assert f"{out}: {out} exists and is not a folder" in err


# ---------------------------------------------------------------- absurd gains
@pytest.mark.parametrize("value, shown", [("1e300", "1e+300"), ("-2e4", "-20000"),
                                          ("10000.5", "10000.5")])
@pytest.mark.parametrize("command", [["validate", "{g}", "--out", "{out}", "--no-plots"],
                                     ["params", "export", "{g}", "--clamp", "--out",
                                      "{out}/x500"]], ids=["validate", "export"])
def test_absurd_gains_are_refused_on_load_with_the_limit(tmp_path, logs_tmp, capsys, value,
                                                         shown, command):
    def edit(text):
        row = next(line for line in text.splitlines() if line.startswith("pitch"))
        return text.replace(row, f"pitch = [{value}, 0.5, 0.25]")

    gains = small_gains(tmp_path, edit)
    out = tmp_path / "out"
    err = one_line_error(capsys, main([a.format(g=gains, out=out) for a in command]), 1)
    assert f"{gains}: [gains]: pitch k_p1 = {shown}: outside the sane bound |k| <= 10000 in " \
           "SI units" in err
    assert not out.exists() and not logs_tmp.exists()


def test_the_gain_bound_is_inclusive_and_built_sets_are_checked(tmp_path):
    assert MAX_ABS_GAIN == 1e4
    edge = np.full((6, 3), 0.5)
    edge[5, 2] = -MAX_ABS_GAIN
    assert load_gains(save_gains(GainSet(edge), tmp_path / "g.toml")).values[5, 2] == -1e4
    edge[1, 1] = 1.0001e4
    with pytest.raises(GainsFileError, match=r"within \|k\| <= 10000 \(SI units\); y k_p2 = "
                                             r"10001"):
        GainSet(edge)


# ---------------------------------------------------------------- the clamp's sign flip
def test_clamp_that_reverses_a_sign_warns_and_says_what_it_does(tmp_path, logs_tmp, capsys):
    """The default helix run learns z k_i < 0, mapped MPC_Z_VEL_I_ACC = -0.0144: PX4's range
    [0.2, 3] holds no negative value, so --clamp makes it +0.2 (warned, not refused)."""
    gains = save_gains(GainSet(learning_run("helix").gains), tmp_path / "gains.toml")
    assert learning_run("helix").gains[2, 2] < 0.0
    prefix = tmp_path / "p" / "x500"
    assert main(["params", "export", str(gains), "--clamp", "--out", str(prefix), "--json"]) == 0
    captured = capsys.readouterr()
    warnings = [line for line in captured.err.splitlines() if line.startswith("WARNING")]
    assert len(warnings) == 1
    line = warnings[0]
    assert line.startswith("WARNING MPC_Z_VEL_I_ACC: --clamp reversed its sign, -")
    assert "-> 0.2 (PX4's range [0.2, 3.0]" in line
    assert "the integral action of this loop now acts against the learned law's" in line
    assert "the weakest PX4 allows" in line
    doc = json.loads(captured.out)
    assert doc["warnings"] == warnings
    assert doc["parameters"]["MPC_Z_VEL_I_ACC"] == 0.2
    assert json.loads(prefix.with_suffix(".json").read_text())["warnings"] == warnings


def test_no_warning_when_the_clamp_keeps_every_sign(tmp_path, capsys):
    values = learning_run("helix").gains.copy()
    values[2, 2] = abs(values[2, 2])
    gains = save_gains(GainSet(values), tmp_path / "gains.toml")
    assert main(["params", "export", str(gains), "--clamp", "--out", str(tmp_path / "x"),
                 "--json"]) == 0
    captured = capsys.readouterr()
    assert "WARNING" not in captured.err and json.loads(captured.out)["warnings"] == []


# ---------------------------------------------------------------- validate --delay
@pytest.mark.parametrize("argv, code, match", [
    (["--delay", "0.0004"], 1, "--delay 0.0004 s is not a whole number of the plant target's "
                               "1 ms steps (it would be flown as 0 s); give 0 or 0.001"),
    (["--delay", "0.0125"], 1, "(it would be flown as 0.012 s); give 0.012 or 0.013"),
    (["--delay", "1e6"], 2, "argument --delay: must be at most 1 s, got '1e6'"),
    (["--delay", "-0.001"], 2, "must be a non-negative number"),
])
def test_validate_delays_between_steps_or_huge_are_refused(tmp_path, logs_tmp, capsys, argv,
                                                           code, match):
    out = tmp_path / "v"
    err = one_line_error(capsys, main(["validate", str(small_gains(tmp_path)), *argv, "--out",
                                       str(out), "--no-plots"]), code)
    assert match in err
    assert not out.exists() and not logs_tmp.exists()


@pytest.mark.parametrize("delay, step", [(0.0, 1e-3), (0.003, 1e-3), (0.007, 1e-3),
                                         (0.012, 4e-3), (1.0, 1e-3)])
def test_whole_step_delays_pass(delay, step):
    cli.check_delay(delay, step, "plant")  # 0.003 / 0.001 = 2.9999999999999996


def test_rotorpy_delay_resolution_is_its_control_tick():
    with pytest.raises(RcacError, match="rotorpy target's 4 ms steps .* give 0.008 or 0.012"):
        cli.check_delay(0.010, 1.0 / 250.0, "rotorpy")


# ---------------------------------------------------------------- hyperparameter files
def edited_preset(tmp_path, name, old, new, count=1):
    text = preset_path(name).read_text()
    assert old in text
    p = tmp_path / "hp.toml"
    p.write_text(text.replace(old, new, count))
    return p


def test_covariance_reading_with_r_theta_is_refused_naming_the_keys(tmp_path, logs_tmp, capsys,
                                                                    no_learning):
    hp = edited_preset(tmp_path, "default", 'p0_reading = "r_theta"',
                       'p0_reading = "covariance"')
    with pytest.raises(HyperparameterError, match=r"\[loops\] \[x\]: r_theta: p0_reading = "
                                                  r"\"covariance\" reads only p0"):
        load_hyperparameters(str(hp))
    out = tmp_path / "g.toml"
    err = one_line_error(capsys, main(["learn", "--hyperparameters", str(hp), "--out", str(out),
                                       "--no-plots"]), 1)
    assert "would have no effect on this r_theta" in err
    assert not out.exists()


def test_made_for_px4_ready_travels_with_a_renamed_copy_and_nonsense_is_refused(tmp_path,
                                                                                 logs_tmp,
                                                                                 capsys):
    """A user's copy of the px4-ready preset under another name still says, when it
    diverges without the projection, what its weights rely on; an unknown ``made_for`` is
    one line naming it."""
    mine = edited_preset(tmp_path, "px4-ready", 'name = "px4-ready"', 'name = "mine"')
    assert load_hyperparameters(str(mine)).made_for == "px4-ready"
    assert load_hyperparameters(str(mine)).as_dict()["made_for"] == "px4-ready"
    assert "made_for" not in load_hyperparameters("default").as_dict()
    out = tmp_path / "g.toml"
    err = one_line_error(capsys, main(["learn", "--hyperparameters", str(mine), "--out",
                                       str(out), "--no-plots"]), 1)
    assert "diverged" in err and "'mine' are made for learn --px4-ready" in err
    assert not out.exists()
    bad = edited_preset(tmp_path, "px4-ready", 'made_for = "px4-ready"', 'made_for = "rotorpy"')
    with pytest.raises(HyperparameterError, match=r"made_for: 'rotorpy' is not one of"):
        load_hyperparameters(str(bad))


def test_covariance_reading_with_p0_still_loads():
    hp = load_hyperparameters("paper-literal")
    assert hp.p0_reading == "covariance" and hp.loops["z"].r_theta == (1e-5,) * 3


@pytest.mark.parametrize("name, old, new, match", [
    ("paper", "r_z = 1e4", "r_z = 1e300", r"\[x\]: r_z: 1e\+300 is outside the sane range "
                                          r"\[1e-12, 1e\+12\]"),
    ("default", "r_theta = 3e3", "r_theta = 1e-13", r"r_theta: 1e-13 is outside the sane"),
    ("paper", "p0 = 1e5", "p0 = 1e13", r"\[z\]: p0: 1e\+13 is outside the sane range"),
    ("paper", "gf_den = [1.0, 2.0]", "gf_den = [1.0, 2e6]",
     r"\[roll\]: gf_den: a pole at 2e\+06 rad/s is faster than 1000 rad/s"),
    ("paper", "gf_den = [1.0, 2.0]", "gf_den = [1.0, 7, 21, 35, 35, 21, 7, 1]",
     r"gf_den: order 7 is above 6"),
])
def test_hyperparameters_outside_their_sane_bounds_are_refused(tmp_path, name, old, new, match):
    with pytest.raises(HyperparameterError, match=match):
        load_hyperparameters(str(edited_preset(tmp_path, name, old, new)))


@pytest.mark.parametrize("dim, match", [
    ('field = "r_theta"\nlow = 1e3\nhigh = 1e13', r"r_theta from 1000 to 1e\+13 leaves"),
    ('field = "pole_scale"\nlow = 1\nhigh = 1e4', r"pole_scale up to 10000 puts a pole at "
                                                  r"5000 rad/s"),
])
def test_search_spaces_whose_range_leaves_the_bounds_are_refused(tmp_path, dim, match):
    from rcac_companion.tuning.search import SpaceError, load_space

    p = tmp_path / "s.toml"
    p.write_text(f'base = "paper"\n[dimensions.a]\nloops = ["x"]\n{dim}\n')
    with pytest.raises(SpaceError, match=match):
        load_space(p)


def huge_grid(tmp_path, points=20):
    p = tmp_path / "grid.toml"
    p.write_text('base = "paper"\n' + "".join(
        f'[dimensions.d{i}]\nloops = ["{loop}"]\nfield = "r_z"\nlow = 1e3\nhigh = 1e5\n'
        f"points = {points}\n" for i, loop in enumerate(("x", "y", "z", "roll", "pitch"))))
    return str(p)


def test_a_grid_too_large_to_list_is_refused_without_a_budget(tmp_path, capsys):
    out = tmp_path / "o"
    err = one_line_error(capsys, main(["tune", "--space", huge_grid(tmp_path), "--method",
                                       "grid", "--workers", "1", "--out", str(out)]), 1)
    assert "has 3.2e+06 points, more than 100000: give a budget" in err
    assert not (out / "results.jsonl").exists() and not (out / "search.json").exists()


def test_a_large_grid_with_a_budget_lists_only_its_first_points(tmp_path):
    from rcac_companion.tuning.search import grid_points, load_space

    pts = grid_points(load_space(huge_grid(tmp_path)), 3)
    assert len(pts) == 3 and pts[0]["d4"] == pytest.approx(1e3) and pts[1]["d4"] > 1.1e3
    assert pts[2]["d0"] == pts[0]["d0"]  # the last dimension varies fastest


def test_too_many_levels_in_one_dimension_are_refused(tmp_path):
    from rcac_companion.tuning.search import SpaceError, load_space

    with pytest.raises(SpaceError, match=r"\[d0\]: points: at most 1000, found 1001"):
        load_space(huge_grid(tmp_path, points=1001))


# ---------------------------------------------------------------- bounds of CLI numbers
BOUNDS = [
    (["learn", "--duration", "1e9"], 1, "at most 3600 s"),
    (["learn", "--duration", "3601", "--no-plots"], 1, "--duration 3601 s: at most 3600 s"),
    (["validate", "--seeds", "101"], 2, "argument --seeds: must be at most 100"),
    (["validate", "--duration", "3601"], 1, "--duration: flight duration must be in (0, 3600] s"),
    (["validate", "--seeds", "100", "--duration", "3600"], 1,
     "the 4 controllers would fly 1.44e+06 s in all (about 66 GB of records held in memory); "
     "at most 14400 s, e.g. --seeds 100 --duration 36"),
    (["validate", "--motor-lag", "2"], 2, "argument --motor-lag: must be at most 1 s"),
    (["validate", "--gusts", "1e300"], 2, "argument --gusts: must be at most 50 m/s"),
    (["validate", "--min-phase-margin", "180"], 2, "must be at most 90 deg"),
    (["params", "export", "--min-phase-margin", "1e9"], 2, "must be at most 90 deg"),
    (["tune", "--budget", "100001"], 2, "argument --budget: must be at most 100000"),
    (["tune", "--workers", "100000"], 2, "argument --workers: must be at most 256"),
    (["fly", "helix", "--seed", "-3"], 2, "argument --seed: must be a whole number >= 0"),
    (["fly", "helix", "--duration", "1e6"], 2, "argument --duration: must be at most 3600 s"),
    (["fly", "helix", "--speed-factor", "1e9"], 2, "argument --speed-factor: must be at most "
                                                   "100"),
    (["fly", "helix", "--rate", "1e6"], 2, "argument --rate: must be at most 200 Hz"),
    (["fly", "helix", "--health-timeout", "1e9"], 2, "must be at most 3600 s"),
    (["params", "diff", "--connect-timeout", "1e9"], 2, "must be at most 3600 s"),
    (["sim-vehicle", "--seed", "4294967296"], 2, "must be at most 4294967295"),
    (["sim-vehicle", "--instance", "101"], 2, "argument --instance: must be at most 100"),
    (["sim-vehicle", "--speed-factor", "0.001"], 2, "must be at least 0.01"),
    (["sim-vehicle", "--boot-time", "1e9"], 2, "argument --boot-time: must be at most 600 s"),
    (["sim-vehicle", "--latency", "1e9"], 2, "argument --latency: must be at most 10 s"),
    (["sim-vehicle", "--packet-loss", "1"], 2, "argument --packet-loss: must be at most 0.99"),
]


@pytest.mark.parametrize("argv, code, match", BOUNDS, ids=[" ".join(b[0]) for b in BOUNDS])
def test_cli_numbers_have_upper_bounds(tmp_path, logs_tmp, capsys, no_learning, argv, code,
                                       match):
    if argv[0] == "validate":
        argv = [argv[0], str(small_gains(tmp_path)), *argv[1:]]
    err = one_line_error(capsys, main(argv), code)
    assert match in err
    assert not logs_tmp.exists()


def test_cli_bounds_agree_with_the_libraries():
    """The CLI states its bounds without importing the heavy modules: they must not drift."""
    from rcac_companion.transfer import target as transfer
    from rcac_companion.tuning import search as tune

    assert cli.MAX_FLIGHT_S == transfer.MAX_FLIGHT_S
    assert cli.MAX_SEED == tune.MAX_SEED == 2**32 - 1
    assert cli.MAX_BUDGET == tune.MAX_GRID


# ---------------------------------------------------------------- the reference's guard
@pytest.mark.timeout(60)
@pytest.mark.parametrize("setup, match", [
    ("paper-literal", r"reference run diverged at t = 0\.0\d\d s: left the bounds"),
    ("negative-gains", r"reference run diverged at t = \d+\.\d{3} s: left the bounds"),
])
def test_reference_integrator_stops_a_diverging_law_fast(setup, match):
    """A broken law once ran solve_ivp for 10 CPU-minutes into 6.4 GB: it must fail fast."""
    from rcac_companion.learning.learn import ClosedLoop, simulate_reference
    from rcac_companion.missions import load_mission
    from sim.vehicles import PAPER

    if setup == "paper-literal":
        loop = ClosedLoop(load_mission("helix"), load_hyperparameters("paper-literal"), PAPER)
    else:  # every gain of the wrong sign, adaptation off
        loop = ClosedLoop(load_mission("helix"), load_hyperparameters("default"), PAPER,
                          fixed_gains=-np.ones((6, 3)))
    started = time.perf_counter()
    with pytest.raises(DivergedError, match=match), np.errstate(all="ignore"):
        simulate_reference(loop, 100.0)
    assert time.perf_counter() - started < 10.0


@pytest.mark.timeout(60)
def test_reference_integrator_has_an_evaluation_budget():
    """A law that neither converges nor leaves the bounds is stopped by the budget."""
    from rcac_companion.learning.learn import (
        REFERENCE_MAX_EVALUATIONS,
        ClosedLoop,
        simulate_reference,
    )
    from rcac_companion.missions import load_mission
    from sim.vehicles import PAPER

    assert REFERENCE_MAX_EVALUATIONS == 1_000_000
    loop = ClosedLoop(load_mission("helix"), load_hyperparameters("default"), PAPER)
    with pytest.raises(DivergedError, match=r"reference run stopped at t = \d+\.\d{3} s after "
                                            r"300 evaluations"):
        simulate_reference(loop, 100.0, max_evaluations=300)
    ok = simulate_reference(loop, 1.0)
    assert ok.success and ok.y.shape[1] == 1 and ok.t[-1] == 1.0
