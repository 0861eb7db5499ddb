"""Predicting real flights: the sampled setpoint stream, the estimator-error model, the
command delay, .npz ULog extracts, and `validate --against`."""

from __future__ import annotations

import gzip
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from rcac_companion.cli import main
from rcac_companion.missions import load_mission, sampled_mission
from rcac_companion.records.flight_log import read_flight_log
from sim.environment import TargetEnvironment
from sim.sensors import EstimatorError, SensorNoise, SensorProfile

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
    from rcac_companion.transfer import ControllerKind, TargetController, TargetScenario, fly_target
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
def test_estimator_error_is_gauss_markov_with_its_sigma_and_tau():
    est = EstimatorError((0.2, 0.3), (4.0, 2.0), (0.05, 0.0), (1.0, 1.0))
    prof = SensorProfile(position_noise_m=0.0, velocity_noise_m_s=0.0, estimator=est)
    rate = 20.0  # 20 000 s of samples: about 5 000 correlation times of the slowest column
    table = SensorNoise(prof, rate, np.random.default_rng(0)).next(int(rate * 20000))
    for col, sigma, tau in ((0, 0.2, 4.0), (2, 0.3, 2.0), (3, 0.05, 1.0)):
        x = table[:, col]
        assert x.std() == pytest.approx(sigma, rel=0.08)
        lag = int(tau * rate)  # closed form: correlation exp(-lag / tau) = e^-1 at lag tau
        assert np.corrcoef(x[:-lag], x[lag:])[0, 1] == pytest.approx(np.exp(-1.0), abs=0.03)
    assert not table[:, 5].any()  # vertical velocity: sigma 0, nothing added


def test_streamed_estimator_error_is_continuous_across_blocks():
    est = EstimatorError((0.2, 0.2), (10.0, 10.0))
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
    from rcac_companion.transfer import ControllerKind, TargetController, TargetScenario, fly_target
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
    assert len(err) == 1 and "the flight ends" in err[0] or "no hold" in err[0]
    bad = tmp_path / "bad.ulg.gz"
    bad.write_bytes(gzip.compress(b"not a ulog"))
    assert main(["validate", "--against", str(bad)]) == 1
    assert "neither an MCAP recording nor a PX4 ULog" in capsys.readouterr().err
