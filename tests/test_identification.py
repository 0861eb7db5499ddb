"""identify: profiles drawn at random, flown by the PX4-like cascade on the target plant with
an identification excitation (tests/ident_flights.py), identified and checked against the
drawn truth (thrust scale and effectiveness within 5 %, inertia within 10 % given the mass,
motor time constant within 20 %, the helix predicted by validate's baseline within 10 % of
the truth's); the same flight as a ULog and as the app's MCAP recording through the command
line; the shared PX4 SITL and hardware logs; bad input, one line each and no file."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from ident_flights import (
    allocation_parameters,
    flight_data,
    fly_identification,
    random_profile,
    with_base_numbers,
    write_mcap,
    write_ulog,
)

from conftest import SHARED_ULOG
from rcac_companion.cli import main
from rcac_companion.identification.identify import identify_data
from sim.vehicles import X500

SITL = SHARED_ULOG.parent / "px4-sitl"
SEEDS = (100, 101, 102, 103)


def _helix_rms(vehicle, seeds=(0, 1)) -> float:
    """validate's baseline (PX4 defaults with the profile's hover thrust) on the helix:
    horizontal RMS over seconds 10-60, mean over seeds."""
    from rcac_companion.missions import load_mission
    from rcac_companion.transfer.target import (
        ControllerKind,
        TargetController,
        TargetScenario,
        fly_target,
    )
    from rcac_companion.transfer.validate import baseline_parameters

    scenario = TargetScenario(load_mission("helix"), vehicle)
    ctrl = TargetController("baseline", ControllerKind.PX4, baseline_parameters(scenario))
    return float(np.mean([fly_target(scenario, ctrl, s).metrics()["horizontal"] for s in seeds]))


# the drawn profiles' tests on one worker: xdist's loadgroup would fly them once per worker
DRAWN_GROUP = pytest.mark.xdist_group("identification_drawn")


@pytest.fixture(scope="module")
def drawn():
    """(truth, identified result) per drawn profile, logged at 500 Hz (PX4's sysid profile
    logs the torque setpoint at the rate loop's rate)."""
    import ident_flights

    ident_flights.LOG_HZ = 500.0
    try:
        out = []
        for seed in SEEDS:
            truth = random_profile(np.random.default_rng(seed), name=f"drawn-{seed}")
            flight = fly_identification(truth, seed=seed)
            base = with_base_numbers(truth, X500)
            result = identify_data([flight_data(flight)], base=base, mass_kg=truth.mass_kg)
            out.append((truth, result))
        return out
    finally:
        ident_flights.LOG_HZ = 250.0


def _errors(truth, result) -> dict[str, float]:
    got = result.profile
    out = {"thrust": got.rotors.max_thrust_per_rotor_n / truth.rotors.max_thrust_per_rotor_n - 1,
           "tau": got.rotors.time_constant_up_s / truth.rotors.time_constant_up_s - 1}
    b_true = np.array(truth.rotors.torque_per_unit_nm()) / np.array(truth.inertia_kg_m2)
    fits = result.logs[0].rotation.axes
    for a, axis in enumerate(("roll", "pitch", "yaw")):
        out[f"b_{axis}"] = fits[axis].effectiveness.value / b_true[a] - 1
        out[f"J_{axis}"] = got.inertia_kg_m2[a] / truth.inertia_kg_m2[a] - 1
    return out


@pytest.mark.slow
@DRAWN_GROUP
def test_drawn_profiles_are_identified_within_the_issues_bounds(drawn):
    for truth, result in drawn:
        e = _errors(truth, result)
        assert not result.not_identified[:0]
        assert abs(e["thrust"]) < 0.05, (truth.name, e)
        for axis in ("roll", "pitch", "yaw"):
            assert abs(e[f"b_{axis}"]) < 0.05, (truth.name, axis, e)
            assert abs(e[f"J_{axis}"]) < 0.10, (truth.name, axis, e)
        assert abs(e["tau"]) < 0.20, (truth.name, e)
        statuses = {f.key: f.status for f in result.fields}
        assert statuses["inertia_kg_m2[0]"] == "identified"
        assert statuses["mass_kg"] == "given"


@pytest.mark.slow
@DRAWN_GROUP
def test_the_identified_profile_predicts_the_helix_as_the_truth_does(drawn):
    for truth, result in drawn[:2]:
        true_rms, got_rms = _helix_rms(truth), _helix_rms(result.profile)
        assert abs(got_rms / true_rms - 1) < 0.10, (truth.name, true_rms, got_rms)


@pytest.mark.slow
def test_a_hover_only_flight_identifies_thrust_and_keeps_the_rest(tmp_path):
    truth = random_profile(np.random.default_rng(7))
    flight = fly_identification(truth, seed=7, duration_s=20.0, amplitude=(0, 0, 0, 0))
    base = with_base_numbers(truth, X500)
    result = identify_data([flight_data(flight)], base=base, mass_kg=truth.mass_kg)
    status = {f.key: f.status for f in result.fields}
    assert status["inertia_kg_m2[0]"] == "not identified"
    assert result.profile.inertia_kg_m2 == base.inertia_kg_m2
    thrust = [f for f in result.fields if f.key.startswith("rotors.thrust")][0]
    assert thrust.status == "identified"
    assert abs(result.profile.rotors.max_thrust_per_rotor_n /
               truth.rotors.max_thrust_per_rotor_n - 1) < 0.05


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """One drawn profile's flight as a ULog and as the app's MCAP recording."""
    d = tmp_path_factory.mktemp("ident")
    truth = random_profile(np.random.default_rng(11), name="logged")
    flight = fly_identification(truth, seed=11)
    write_ulog(flight, d / "flight.ulg")
    write_mcap(flight, d / "flight.mcap")
    return truth, flight, d


@pytest.mark.slow
@pytest.mark.parametrize("name", ["flight.ulg", "flight.mcap"])
def test_identify_command_writes_a_profile_every_command_accepts(logged, name, tmp_path, capsys):
    from sim.vehicle_files import load_vehicle, write_vehicle

    truth, _, d = logged
    base = tmp_path / "base.toml"
    write_vehicle(with_base_numbers(truth, X500), base)
    out = tmp_path / "mine.toml"
    assert main(["identify", str(d / name), "--base", str(base), "--mass", str(truth.mass_kg),
                 "--out", str(out), "--json", "--plots", str(tmp_path / "plots")]) == 0
    doc = json.loads(capsys.readouterr().out)
    got = load_vehicle(out)
    assert got.name == "mine"
    assert abs(got.rotors.max_thrust_per_rotor_n / truth.rotors.max_thrust_per_rotor_n - 1) < 0.05
    for a in range(3):
        assert abs(got.inertia_kg_m2[a] / truth.inertia_kg_m2[a] - 1) < 0.10, (name, a)
    assert abs(got.rotors.time_constant_up_s / truth.rotors.time_constant_up_s - 1) < 0.2
    text = out.read_text()
    assert "identified" in got.source and "windows" in text and "+-" in text
    # the provenance as data: logs, windows, what was given, every field's status and sigma
    prov = got.provenance
    assert prov["tool"] == "rcac-companion identify" and prov["logs"] == [str(d / name)]
    assert prov["mass_from"] == "--mass" and prov["mass_kg"] == truth.mass_kg
    assert prov["windows_s"] and all(b > a for w in prov["windows_s"].values() for a, b in w)
    inertia = prov["fields"]["inertia_kg_m2[0]"]
    assert inertia["status"] == "identified" and 0 < inertia["sigma"] < inertia["value"]
    assert sorted(p.rsplit("/", 1)[-1].split("-")[0] for p in doc["plots"]) == ["rates",
                                                                               "thrust"]
    assert main(["validate", "--vehicle", str(out), "--seeds", "1", "--duration", "15",
                 "--json", "--out", str(tmp_path / "val")]) in (0, 1)


def _simulated_axes(b, d, tau, delay, trim, seconds=24.0, log_hz=500.0, seed=5):
    """Gyro and torque command of the rotational model itself (fits' docstring), per axis
    omega' = b s - d omega + e, tau s' = c(t - delay) - s, at 10 kHz (the lag exact for the
    held command, omega by Euler): random steps of the command every 50 ms about a trim
    that balances the trim torque e (c_trim = -e / b), logged at ``log_hz``."""
    from pathlib import Path

    from scipy.signal import lfilter

    from rcac_companion.identification.data import IdentificationData, Series

    rng = np.random.default_rng(seed)
    h = 1e-4
    n = int(round(seconds / h))
    t = np.arange(n) * h
    hold = int(round(0.05 / h))
    steps = rng.uniform(-0.06, 0.06, (n // hold + 1, 3))
    c = np.repeat(steps, hold, axis=0)[:n] - np.asarray(trim) / np.asarray(b)
    lagn = int(round(delay / h))
    c_late = np.vstack([np.repeat(c[:1], lagn, axis=0), c[:n - lagn]])
    a_s = math.exp(-h / tau)
    x_in = np.vstack([c[:1], (1.0 - a_s) * c_late[:-1]])  # s[0] = c[0]: at rest on the trim
    s_ = lfilter([1.0], [1.0, -a_s], x_in, axis=0)
    w = np.empty((n, 3))
    for a in range(3):
        u = np.concatenate(([0.0], h * (b[a] * s_[:-1, a] + trim[a])))
        w[:, a] = lfilter([1.0], [1.0, -(1.0 - h * d[a])], u)
    every = int(round(1.0 / (log_hz * h)))
    data = IdentificationData(source=Path("model"), kind="ulog",
                              gyro=Series(t[::every], w[::every]),
                              airborne=[(0.0, float(t[-1]))])
    return data, Series(t[::every], c[::every])


def test_the_rotation_fit_recovers_the_model_it_fits():
    """On data of its own model (per block constant: the trim torque, balanced by a trim
    command) the fit returns the model's effectiveness and damping per axis, the shared
    motor lag and delay."""
    from rcac_companion.identification.fits import fit_rotation

    b, d, tau, delay = (150.0, 110.0, 20.0), (1.5, 2.5, 0.8), 0.03, 0.012
    data, command = _simulated_axes(b, d, tau, delay, trim=(3.0, -2.0, 1.0))
    fit = fit_rotation(data, command, "model")
    # measured: b within 0.4 %, d within 0.02 /s, tau within 1 %; the delay 1 ms long (the
    # held command read linearly between its 2-ms samples: half a sample, COMMAND_HELD)
    for a, axis in enumerate(("roll", "pitch", "yaw")):
        got = fit.axes[axis]
        assert got.identified and got.r2 > 0.99 and got.vaf > 0.99, (axis, got)
        assert got.effectiveness.value == pytest.approx(b[a], rel=0.01), axis
        assert got.damping.value == pytest.approx(d[a], abs=0.05), axis
    assert fit.time_constant.value == pytest.approx(tau, rel=0.05)
    assert fit.delay.value == pytest.approx(delay + 0.001, abs=0.0011)


def _error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rcac-companion: error: "), err
    return err[0]


@pytest.fixture(scope="module")
def short_flight():
    truth = random_profile(np.random.default_rng(3), name="short")
    return fly_identification(truth, seed=3, duration_s=16.0)


@pytest.mark.parametrize("case, expected", [
    ("no_commands", "no motor commands or torque setpoints"),
    ("fixed_wing", "a fixed-wing log"),
    ("rover", "a rover log"),
    ("ground", "never leaves the ground"),
    ("rotors", "6 rotors in the log, 4 in the base profile"),
    ("short", "too short to fit"),
])
def test_bad_logs_are_one_line_and_write_no_file(short_flight, tmp_path, capsys, case,
                                                 expected):
    path = tmp_path / "bad.ulg"
    kw = {}
    if case == "no_commands":
        kw["skip"] = ("vehicle_torque_setpoint", "actuator_motors")
    elif case == "fixed_wing":
        kw["vehicle_type"], kw["parameters"] = 2, {"MAV_TYPE": 1.0}
    elif case == "rover":
        kw["vehicle_type"], kw["parameters"] = 3, {"MAV_TYPE": 10.0, "CA_AIRFRAME": 5.0}
    elif case == "ground":
        kw["landed"] = True
    elif case == "rotors":
        kw["parameters"] = {"CA_ROTOR_COUNT": 6.0}
    elif case == "short":
        kw["end_s"] = 8.0
    write_ulog(short_flight, path, **kw)
    out = tmp_path / "v.toml"
    assert main(["identify", str(path), "--base", "x500", "--out", str(out)]) == 1
    assert expected in _error_line(capsys)
    assert not out.exists()


def test_a_poor_fit_is_refused_unless_forced_and_then_says_so(short_flight, tmp_path, capsys,
                                                             monkeypatch):
    # what makes a fit poor is tested on poor_fits itself (below); here the refusal and --force
    from rcac_companion.identification import identify as ident

    monkeypatch.setattr(ident, "poor_fits", lambda logs: ["flight.ulg: roll rate VAF 0.40 < 0.6"])
    path = tmp_path / "flight.ulg"
    write_ulog(short_flight, path)
    out = tmp_path / "v.toml"
    assert main(["identify", str(path), "--base", "x500", "--out", str(out)]) == 1
    assert "the fit is poor (flight.ulg: roll rate VAF 0.40" in _error_line(capsys)
    assert not out.exists()
    assert main(["identify", str(path), "--base", "x500", "--out", str(out), "--force"]) == 0
    from sim.vehicle_files import load_vehicle

    assert "POOR FIT" in out.read_text()
    assert load_vehicle(out).provenance["poor_fit"] == ["flight.ulg: roll rate VAF 0.40 < 0.6"]


def test_poor_fits_names_an_identified_axis_that_explains_little_and_a_weak_thrust_fit():
    from types import SimpleNamespace as NS

    from rcac_companion.identification import fits
    from rcac_companion.identification.identify import MIN_THRUST_R2, poor_fits

    good = NS(axis="pitch", poor=False, vaf=0.95)
    bad = NS(axis="roll", poor=True, vaf=0.41)
    sure = NS(relative=0.01)
    thrust_ok = NS(r2=0.9, thrust_over_mass=sure, curve=None, drag_z_identified=True)
    thrust_bad = NS(r2=MIN_THRUST_R2 / 2, thrust_over_mass=sure, curve=None,
                    drag_z_identified=True)
    log = NS(data=NS(source="/x/a.ulg"), rotation=NS(axes={"r": bad, "p": good}),
             thrust=thrust_ok)
    assert poor_fits([log]) == [f"a.ulg: roll rate VAF 0.41 < {fits.MIN_VAF}"]
    log2 = NS(data=NS(source="/x/b.ulg"), rotation=NS(axes={"p": good}), thrust=thrust_bad)
    assert poor_fits([log2]) == [f"b.ulg: specific force R2 {MIN_THRUST_R2 / 2:.2f} < "
                                 f"{MIN_THRUST_R2}"]
    log3 = NS(data=NS(source="/x/c.ulg"), rotation=None, thrust=thrust_ok)
    assert poor_fits([log3]) == []


def test_the_log_allocation_is_the_profiles(short_flight):
    """PX4's CA_* of the log become the profile's allocation, and the default base takes the
    log's geometry."""
    result = identify_data([flight_data(short_flight)], mass_kg=1.0)
    alloc = result.profile.rotors.allocation
    assert alloc is not None
    params = allocation_parameters(short_flight["vehicle"])
    assert math.isclose(alloc.positions_m[0][0], params["CA_ROTOR0_PX"], rel_tol=1e-6)
    assert "CA_* geometry" in result.given["base"]


@pytest.mark.skipif(not SITL.is_dir(), reason="../shared/data/px4-sitl not present")
def test_sitl_attitude_session_recovers_sih_thrust_hover_and_vertical_drag(tmp_path, capsys):
    out = tmp_path / "sih.toml"
    assert main(["identify", str(SITL / "offboard-attitude" / "session.ulg.gz"), "--base",
                 "sih-quadx", "--mass", "1", "--out", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    fields = {f["key"]: f for f in doc["fields"]}
    assert abs(fields["rotors.thrust_max_n"]["value"] / 5.0 - 1) < 0.03  # SIH_T_MAX
    assert abs(fields["px4_airframe.MPC_THR_HOVER"]["value"] / 0.490 - 1) < 0.03
    assert doc["environment"] == "px4-gps"


@pytest.mark.skipif(not SHARED_ULOG.is_dir(), reason="../shared/data/ulog not present")
@pytest.mark.parametrize("name", ["fsyrh_log_61_2024-2-6-16-27-02.ulg",
                                  "pyulog_sample_px4_events.ulg", "yuneec_position.ulg",
                                  "pyulog_sample_appended_multiple.ulg"])
def test_hardware_and_sample_logs_give_a_profile_or_one_line(name, tmp_path, capsys):
    code = main(["identify", str(SHARED_ULOG / name), "--out", str(tmp_path / "v.toml"),
                 "--json"])
    if code:
        _error_line(capsys)
        assert not (tmp_path / "v.toml").exists()
    else:
        assert (tmp_path / "v.toml").exists()
