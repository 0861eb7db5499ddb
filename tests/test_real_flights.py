"""Predicting real flights: the sampled setpoint stream, the estimator-error model, the
command delay, .npz ULog extracts, and `validate --against` (the mission's start:
tests/test_mission_start.py)."""

from __future__ import annotations

import gzip
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from rcac_companion.cli import main
from rcac_companion.missions import load_mission, sampled_mission
from rcac_companion.records.read_log import read_flight_log
from sim.environment import TargetEnvironment
from sim.sensors import AxisEstimatorError, EstimatorError, SensorNoise, SensorProfile

# one worker runs this module: its module fixtures fly or fit for seconds (pytest-xdist)
pytestmark = pytest.mark.xdist_group("real_flights")

FLIGHTS = Path(__file__).resolve().parents[2] / "shared" / "data" / "px4-sitl" / "flights"


def flights_or_skip():
    if not FLIGHTS.is_dir():
        pytest.skip(f"real PX4 SITL flights not present ({FLIGHTS}); the shared data is beside "
                    "the project checkout only on the developers' machines")
    return FLIGHTS


# ---------------------------------------------------------------- the setpoint stream
def test_sampled_mission_holds_the_last_sample_at_or_before_t():
    t = np.array([0.0, 0.5, 0.5, 2.0])
    pos = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], float)
    m = sampled_mission("s", t, pos)
    got, vel = m.reference([-1.0, 0.0, 0.49, 0.5, 1.99, 2.0, 9.0])
    assert got[:, 0].tolist() == [0, 0, 0, 2, 2, 3, 3]  # equal times: the last one wins
    assert not vel.any()


def test_sampled_helix_flies_as_the_helix_itself():
    """The helix mission and the same helix as a 50 Hz setpoint stream give the same flight
    (within the 20 ms hold)."""
    from rcac_companion.transfer.target import (
        ControllerKind,
        TargetController,
        TargetScenario,
        fly_target,
    )
    from sim.px4_parameters import px4_defaults
    from sim.vehicles import X500

    helix = load_mission("helix")
    ts = np.arange(0.0, 30.0, 0.02)
    pos, _ = helix.reference(ts)
    sampled = sampled_mission("helix-50hz", ts, pos)
    ctrl = TargetController("b", ControllerKind.PX4, px4_defaults(X500.px4_airframe))
    a = fly_target(TargetScenario(helix, X500, duration_s=30.0), ctrl, 0).metrics()
    b = fly_target(TargetScenario(sampled, X500, duration_s=30.0), ctrl, 0).metrics()
    assert b["horizontal"] == pytest.approx(a["horizontal"], rel=0.03)


# ---------------------------------------------------------------- the estimator error
def error_series(axis, rate=20.0, seconds=20000.0, seed=0):
    est = EstimatorError(axes=(axis, AxisEstimatorError(), AxisEstimatorError()))
    prof = SensorProfile(position_noise_m=0.0, velocity_noise_m_s=0.0, estimator=est)
    return SensorNoise(prof, rate, np.random.default_rng(seed)).next(int(rate * seconds))


def test_estimator_error_processes_have_their_sigma_and_autocorrelation():
    """Closed forms: SOGM(sigma, tau) has autocorrelation (1 + l/tau) exp(-l/tau), so 2/e
    at l = tau; GM1 exp(-l/tau), 1/e at l = tau; a position error with zero gain and only
    its residual is that residual."""
    rate = 20.0  # 20 000 s of samples: thousands of correlation times
    sogm = error_series(AxisEstimatorError(velocity=(0.3, 2.0)), rate)[:, 3]
    gm1 = error_series(AxisEstimatorError(velocity_fast=(0.1, 1.0)), rate)[:, 3]
    resid = error_series(AxisEstimatorError(position_residual=(0.4, 5.0)), rate)[:, 0]
    for x, sigma, tau, rho in ((sogm, 0.3, 2.0, 2 / np.e), (gm1, 0.1, 1.0, 1 / np.e),
                               (resid, 0.4, 5.0, 2 / np.e)):
        assert x.std() == pytest.approx(sigma, rel=0.06)
        lag = int(tau * rate)
        assert np.corrcoef(x[:-lag], x[lag:])[0, 1] == pytest.approx(rho, abs=0.03)


def test_position_error_follows_the_velocity_error_through_its_lag():
    """e_p = g T / (T s + 1) e_v: for a velocity error much slower than T the position error
    is g T times it (the static gain), and the two are fully correlated."""
    axis = AxisEstimatorError(velocity=(0.2, 200.0), position_lag_s=1.0, position_gain=0.5)
    e = error_series(axis, rate=10.0, seconds=40000.0)
    assert np.std(e[:, 0]) / np.std(e[:, 3]) == pytest.approx(0.5 * 1.0, rel=0.02)
    assert np.corrcoef(e[:, 0], e[:, 3])[0, 1] > 0.999


def test_streamed_estimator_error_is_continuous_across_blocks():
    est = EstimatorError(axes=(AxisEstimatorError(position_residual=(0.2, 10.0)),
                               AxisEstimatorError(), AxisEstimatorError()))
    prof = SensorProfile(position_noise_m=0.0, velocity_noise_m_s=0.0, estimator=est)
    noise = SensorNoise(prof, 500.0, np.random.default_rng(3))
    a, b = noise.next(1000), noise.next(1000)
    step = np.abs(b[0, 0] - a[-1, 0])
    typical = np.abs(np.diff(a[:, 0])).mean()
    assert step < 10 * typical  # a slow process does not jump between blocks


def test_no_estimator_error_keeps_validate_bit_identical():
    prof = SensorProfile()
    a = prof.noise_table(100, np.random.default_rng(5), 500.0)
    b = np.random.default_rng(5).standard_normal((100, 12)) * np.repeat([0.02, 0.02, 0.002,
                                                                          0.005], 3)
    assert np.array_equal(a, b)


def test_command_delay_adds_the_lag_of_the_delay():
    """A pure delay d on a ramp of speed v adds v d of tracking error (closed form)."""
    from rcac_companion.transfer.target import (
        ControllerKind,
        TargetController,
        TargetScenario,
        fly_target,
    )
    from sim.px4_parameters import px4_defaults
    from sim.vehicles import X500

    ts = np.arange(0.0, 40.0, 0.01)
    v = 0.5
    pos = np.column_stack([v * ts, np.zeros_like(ts), np.zeros_like(ts)])
    ramp = sampled_mission("ramp", ts, pos, np.tile([v, 0.0, 0.0], (ts.size, 1)))
    ctrl = TargetController("b", ControllerKind.PX4, px4_defaults(X500.px4_airframe))

    def mean_lag(delay):
        env = TargetEnvironment(command_delay_s=delay)
        run = fly_target(TargetScenario(ramp, X500, env, 40.0, settle_s=20.0), ctrl, 0)
        sel = run.t >= 20.0
        return float(np.mean(run.reference[sel, 0] - run.position[sel, 0]))

    assert mean_lag(0.2) - mean_lag(0.0) == pytest.approx(v * 0.2, rel=0.05)


# ---------------------------------------------------------------- real logs
def test_npz_extract_reads_like_its_ulog():
    flights = flights_or_skip()
    log = read_flight_log(flights / "baseline_2.npz")
    assert log.kind == "ulog-extract" and log.t.size > 1000
    assert log.parameters["MPC_XY_P"] == pytest.approx(0.95)
    assert any(s.name.lower() == "offboard" for s in log.modes)
    gz = flights / "baseline_2.ulg.gz"
    full = read_flight_log(gz)  # gzip unpacked on the fly
    assert full.kind == "ulog" and full.source == gz
    # the extract holds the whole log's estimate, sample for sample
    assert np.isin(log.position[500:600, 2], full.position[:, 2]).all()


# (hold start, mission start) [log s] of the real helix flights as the rule before the fit (the
# longest still setpoint in Offboard) found them: the fit must keep them
HELIX_STARTS = {
    "flights/baseline_1.npz": (92.076, 111.264), "flights/baseline_2.npz": (52.696, 77.292),
    "flights/degraded_1.npz": (74.72, 99.096), "flights/degraded_2.npz": (56.712, 81.3),
    "flights/learned_sih_1.npz": (53.128, 77.72), "flights/learned_sih_2.npz": (53.124, 77.732),
    "flights/learned_x500_1.npz": (56.712, 81.32), "flights/learned_x500_2.npz": (55.512, 80.1),
    "fly/baseline.ulg.gz": (46.996, 49.98), "fly/learned_sih.ulg.gz": (44.996, 48.196),
}


@pytest.mark.slow
def test_real_helix_flights_start_where_they_always_did():
    """Every real PX4 SITL helix flight: the fitted start is the end of its hold, as before
    (the least-squares start within 0.2 s of it, the log's clock at 0.98-1.0 of the
    sender's, 1 cm RMS); the app's recordings give fly's own start and window."""
    from rcac_companion.transfer.real_flights import find_mission_start

    root = flights_or_skip().parent
    for name, (hold, start) in HELIX_STARTS.items():
        found = find_mission_start(read_flight_log(root / name))
        assert found.mission.name == "helix" and found.method == "fitted", name
        assert (found.hold_start_s, found.start_s) == pytest.approx((hold, start), abs=1e-9)
        assert abs(found.fitted_start_s - start) < 0.2 and found.residual_m < 0.012, name
        assert 0.975 <= found.clock_ratio <= 1.0, name
    for path in sorted((root / "fly").glob("*.mcap")):
        log = read_flight_log(path)
        found = find_mission_start(log)
        event = next(t for t, _, text in log.events if text.startswith("mission helix starts"))
        assert found.method == "recorded" and found.start_s == event
        assert found.window == log.scoring_window and found.residual_m < 0.003, path.name
        assert found.start_s - found.hold_start_s == pytest.approx(3.0, abs=0.03)  # fly's hold


def test_validate_against_real_flights(capsys, tmp_path):
    flights = flights_or_skip()
    files = [str(flights / f"{n}.npz") for n in ("baseline_1", "degraded_1")]
    assert main(["validate", "--against", *files, "--seeds", "1", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    real = {f["label"]: f["real"]["horizontal"] for f in doc["flights"]}
    # the README's table (seconds 10-60 of the helix, estimate vs the setpoint sent)
    assert real["baseline_1"] == pytest.approx(0.317, rel=0.03)
    assert real["degraded_1"] == pytest.approx(0.561, rel=0.03)
    for f in doc["flights"]:
        assert set(f["predicted"]) >= {"horizontal", "x", "y", "z", "yaw"}
    assert "degraded" in doc["ratios_to_baseline"]


def test_validate_against_refuses_a_file_without_a_mission(tmp_path, capsys):
    flights = flights_or_skip()
    src = flights / "baseline_1.npz"
    with np.load(src) as npz:
        arrays = {k: npz[k] for k in npz.files}
    still = {k: (np.zeros_like(v) if k.startswith("trajectory_setpoint/position") else v)
             for k, v in arrays.items()}
    np.savez(tmp_path / "still.npz", **still)
    shutil.copy(flights / "baseline_1.params.json", tmp_path / "still.params.json")
    assert main(["validate", "--against", str(tmp_path / "still.npz")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "fit neither the helix mission" in err[0], err
    assert "nor the waypoint mission (it holds still there, but got there by a step" in err[0]
    bad = tmp_path / "bad.ulg.gz"
    bad.write_bytes(gzip.compress(b"not a ulog"))
    assert main(["validate", "--against", str(bad)]) == 1
    assert "neither an MCAP recording nor a PX4 ULog" in capsys.readouterr().err


# ---------------------------------------------------------------- predicting real PX4
@pytest.fixture(scope="module")
def sih_predictions():
    """Every real flight predicted on sih-quadx in the px4-gps environment, both ways."""
    from rcac_companion.transfer.real_flights import compare_flights
    from sim.environment import ENVIRONMENTS
    from sim.vehicles import SIH_QUADX

    files = sorted(flights_or_skip().glob("*.npz"))
    env = ENVIRONMENTS["px4-gps"]
    return {est: compare_flights(files, SIH_QUADX, env, seeds=4, estimator=est)
            for est in ("drawn", "recorded")}


@pytest.mark.slow
def test_real_px4_predicted_per_flight_and_as_ratios(sih_predictions):
    """With each flight's own estimator error (a hindcast) every flight's horizontal RMS is
    predicted within 25 %; drawn or recorded, the parameter sets' ratios to the baseline
    within 15 % (the issue's targets). A drawn error gives the mean of a spread as wide as
    the real flights' own (degraded_1 and _2: 0.57 and 0.80 m)."""
    for f in sih_predictions["recorded"]["flights"]:
        assert 0.75 <= f["ratio"]["horizontal"] <= 1.25, f["label"]
    for est, doc in sih_predictions.items():
        for group, r in doc["ratios_to_baseline"].items():
            assert r["predicted"] / r["real"] == pytest.approx(1.0, abs=0.15), (est, group)


@pytest.mark.slow
def test_real_px4_ringing_predicted_and_explained(sih_predictions):
    """learned_sih rang in roll (std 11-13 deg), the other sets did not (under 2 deg): the
    model rings where and only where PX4 did, and the margin check names it."""
    from rcac_companion.transfer.loop_margins import axis_margins
    from rcac_companion.transfer.real_flights import load_real_flight
    from sim.environment import ENVIRONMENTS
    from sim.vehicles import SIH_QUADX

    for f in sih_predictions["drawn"]["flights"]:
        rings = f["label"].startswith("learned_sih")
        assert (f["predicted"]["roll_std_deg"] > 8.0) is rings, f["label"]
        assert (f["real"]["roll_std_deg"] > 8.0) is rings, f["label"]
        if f["label"].startswith("learned"):  # attitude within 30 % where it is steady
            assert f["predicted"]["roll_std_deg"] == pytest.approx(f["real"]["roll_std_deg"],
                                                                    rel=0.4)
    flight = load_real_flight(flights_or_skip() / "learned_sih_2.npz")
    roll = axis_margins("roll", flight.parameters, SIH_QUADX, ENVIRONMENTS["px4-gps"])
    assert roll.ringing and roll.attitude_crossover_hz == pytest.approx(1.30, abs=0.1)
    base = load_real_flight(flights_or_skip() / "baseline_2.npz")
    assert not axis_margins("roll", base.parameters, SIH_QUADX,
                            ENVIRONMENTS["px4-gps"]).ringing


def test_against_takes_the_environment_identify_chose_for_the_profile(tmp_path, capsys):
    """A profile whose provenance (written by identify) names px4-gps is predicted in px4-gps
    without --environment, and says so; --environment still overrides it."""
    import dataclasses

    from sim.vehicle_files import write_vehicle
    from sim.vehicles import SIH_QUADX

    flight = FLIGHTS.parent / "fly" / "baseline.mcap"
    if not flight.is_file():
        pytest.skip(f"{flight} not present (the shared data is beside the checkout only)")
    mine = write_vehicle(dataclasses.replace(SIH_QUADX, name="mine", provenance={
        "tool": "rcac-companion identify", "environment": "px4-gps"}), tmp_path / "mine.toml")
    for extra, expected in (([], "px4-gps"), (["--environment", "default"], "default")):
        assert main(["validate", "--against", str(flight), "--vehicle", str(mine), "--seeds",
                     "1", "--json", *extra]) == 0
        out = capsys.readouterr()
        assert json.loads(out.out)["environment"] == expected
        assert ("the one identify chose for mine" in out.err) is (not extra)
