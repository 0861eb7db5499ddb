"""replay and report on recordings: the fly contract (same RMS as the flight printed), a
simulated validate flight recorded and replayed to TargetRun.metrics(), the report's numbers
against numpy on the raw samples, the figures, the Rerun hand-over and usage errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from rcac_companion.cli import main
from rcac_companion.records.metrics import error_stats
from rcac_companion.records.recorder import FlightRecorder, record_target_run


def _fly(path, seed: int, gain: float, n: int = 3000, window=(2.0, 11.0)) -> dict:
    """A flight as ``fly`` would record it; returns its raw samples and the RMS it printed."""
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.003, 0.005, n))  # about 250 Hz, jittered
    ref = np.column_stack((np.cos(0.3 * t), np.sin(0.3 * t), -2.0 - 0.1 * t))
    err = gain * rng.normal(size=(n, 3)) * [0.05, 0.04, 0.02]
    yaw_err = gain * rng.normal(size=n) * 0.01
    thrust, torque = 15.0 + rng.normal(size=n), 0.01 * rng.normal(size=(n, 3))
    with FlightRecorder(path, mission_name="helix", metadata={}) as rec:
        rec.flight_mode(0.0, "offboard", armed=True, in_air=True)
        for i in range(n):
            rec.setpoint(t[i], ref[i], None, 0.0)
            rec.state(t[i], ref[i] + err[i], (0, 0, 0), (1.0, 0.0, 0.0, 0.0))
            rec.tracking_error(t[i], err[i], yaw_err[i])
            rec.actuation(t[i], thrust[i], torque[i])
        rec.scoring(*window)
    printed = error_stats(t, np.column_stack((err, yaw_err)), window)  # what fly prints
    return {"t": t, "err": err, "yaw_err": yaw_err, "thrust": thrust, "torque": torque,
            "printed": printed, "window": window}


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    d = tmp_path_factory.mktemp("flights")
    return {name: (d / f"{name}.mcap", _fly(d / f"{name}.mcap", seed, gain))
            for name, seed, gain in (("baseline", 1, 1.0), ("degraded", 2, 2.0),
                                     ("learned", 3, 0.8))}


def _json(capsys, argv) -> dict:
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out)


def test_replay_of_a_fly_recording_gives_the_rms_fly_printed(flights, tmp_path, capsys):
    path, raw = flights["baseline"]
    doc = _json(capsys, ["replay", str(path), "--json", "--no-plots", "--out", str(tmp_path)])
    assert doc["source"] == "recorded tracking error" and doc["window"] == [2.0, 11.0]
    for axis in ("x", "y", "z", "horizontal", "yaw"):
        assert doc["rms"][axis] == raw["printed"]["rms"][axis]  # bit for bit
        assert doc["p95"][axis] == raw["printed"]["p95"][axis]


def test_report_rms_equals_numpy_on_the_raw_samples(flights, tmp_path, capsys):
    paths = [str(flights[n][0]) for n in ("baseline", "degraded", "learned")]
    doc = _json(capsys, ["report", *paths, "--labels", "baseline,degraded,learned", "--json",
                         "--no-plots", "--out", str(tmp_path)])
    assert list(doc["flights"]) == ["baseline", "degraded", "learned"]
    for label, row in doc["flights"].items():
        raw = flights[label][1]
        t = raw["t"]
        sel = (t >= raw["window"][0]) & (t <= raw["window"][1])
        # independent time weighting: each sample stands for half of each neighbouring interval
        dt = np.diff(t)
        w = 0.5 * (np.r_[dt[0], dt] + np.r_[dt, dt[-1]])[sel]

        def rms(v, w=w):
            return math.sqrt(np.sum(w * v ** 2) / np.sum(w))

        e = raw["err"][sel]
        for j, axis in enumerate("xyz"):
            assert row["rms"][axis] == pytest.approx(rms(e[:, j]), rel=1e-12), (label, axis)
        assert row["rms"]["horizontal"] == pytest.approx(rms(np.hypot(e[:, 0], e[:, 1])))
        assert row["rms"]["yaw"] == pytest.approx(rms(raw["yaw_err"][sel]), rel=1e-12)
        assert row["rms"]["thrust"] == pytest.approx(rms(raw["thrust"][sel]), rel=1e-12)
        for j, axis in enumerate(("tau_x", "tau_y", "tau_z")):
            assert row["rms"][axis] == pytest.approx(rms(raw["torque"][sel, j]), rel=1e-12)
        assert row["units"]["thrust"] == "N" and row["units"]["tau_x"] == "N m"
    assert doc["flights"]["degraded"]["rms"]["x"] > 1.5 * doc["flights"]["baseline"]["rms"]["x"]


def test_report_writes_both_bar_charts_and_a_table(flights, tmp_path, capsys):
    paths = [str(flights[n][0]) for n in ("baseline", "degraded")]
    assert main(["report", *paths, "--out", str(tmp_path)]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "baseline" in out and "degraded" in out and "RMS per flight" in out
    for name in ("rms_position_yaw.png", "rms_thrust_torque.png", "report.json"):
        assert (tmp_path / name).stat().st_size > 1000


def test_report_labels_must_match_the_files(flights, tmp_path, capsys):
    path = str(flights["baseline"][0])
    assert main(["report", path, path, "--labels", "a", "--out", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--labels: give 2" in err[0]
    doc = _json(capsys, ["report", path, path, "--json", "--no-plots", "--out", str(tmp_path)])
    assert list(doc["flights"]) == ["baseline", "baseline-2"]


def test_replay_default_folder_table_and_figures(flights, logs_tmp, capsys):
    path, _ = flights["learned"]
    assert main(["replay", str(path)]) == 0
    out = " ".join(capsys.readouterr().out.split())  # rich wraps at the terminal width
    assert "recorded tracking error" in out and "recovery: complete file" in out
    folder = logs_tmp / "replay-learned"
    for name in ("replay.json", "tracking.png", "xy_track.png", "error_distribution.png"):
        assert (folder / name).stat().st_size > 1000


def test_a_simulated_validate_flight_replays_to_its_own_metrics(tmp_path, capsys):
    """record_target_run of a real fly_target run: replay gives TargetRun.metrics() (a plain
    mean over a uniform 100 Hz record; the time weighting agrees on uniform samples)."""
    from rcac_companion.missions import load_mission
    from rcac_companion.transfer.target import (
        ControllerKind,
        TargetController,
        TargetScenario,
        fly_target,
    )
    from sim.px4_parameters import px4_defaults
    from sim.vehicles import X500

    scenario = TargetScenario(load_mission("helix"), X500, duration_s=5.0, settle_s=1.0)
    controller = TargetController("baseline", ControllerKind.PX4,
                                  px4_defaults(X500.px4_airframe))
    run = fly_target(scenario, controller, 0)
    path = record_target_run(run, tmp_path / "baseline-0.mcap", mission_name="helix",
                             metadata={"vehicle": "x500"})
    doc = _json(capsys, ["replay", str(path), "--json", "--no-plots", "--out",
                         str(tmp_path / "o")])
    expected = run.metrics()
    for key in ("x", "y", "z", "horizontal", "yaw"):
        assert doc["rms"][key] == pytest.approx(expected[key], rel=1e-9), key
    for key in ("thrust", "tau_x", "tau_y", "tau_z"):
        assert doc["actuation"]["rms"][key] == pytest.approx(expected[key], rel=1e-9), key
    assert doc["samples"] == int(np.sum(run.t >= run.settle_s))
    assert doc["flight"]["metadata"]["label"] == "baseline"


def test_rerun_needs_its_module(flights, tmp_path, capsys, monkeypatch):
    """Without the live view module (or rerun), --rerun is one line; with both, it saves."""
    path, _ = flights["baseline"]
    try:
        from rcac_companion.records.live import log_recorded_flight  # noqa: F401
    except ImportError:
        argv = ["replay", str(path), "--no-plots", "--rerun", "save:x.rrd", "--out",
                str(tmp_path)]
        assert main(argv) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--rerun" in err[0]
        return
    pytest.importorskip("rerun")
    rrd = tmp_path / "flight.rrd"
    doc = _json(capsys, ["replay", str(path), "--json", "--no-plots", "--rerun",
                         f"save:{rrd}", "--out", str(tmp_path)])
    assert rrd.stat().st_size > 0 and isinstance(doc["rerun"], dict)
