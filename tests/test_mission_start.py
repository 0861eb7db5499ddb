"""`validate --against`: the mission and its start, taken from the app's own recordings and
fitted in PX4 ULogs, for waypoint and helix flights alike (docs/prediction.md).

The ULogs are written here (tests/test_records_ulog.py's writer) from flight procedures whose
mission start is known: the app's (a line to the mission's start point, a 3-s hold, the
mission), a hold at the origin then a step, the helix with a log clock at 0.98 of the
sender's, and setpoints that follow no mission. The app's recordings are written with the
flight recorder as ``fly`` writes them; the slow tests fly the simulated vehicle."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_records_ulog import ULogWriter

from rcac_companion.cli import main
from rcac_companion.missions import builtin_mission_path, load_mission
from rcac_companion.records.mcap_format import SETPOINT_COLUMNS
from rcac_companion.records.mcap_reader import sample_columns
from rcac_companion.records.mcap_scan import scan_mcap
from rcac_companion.records.read_log import read_flight_log
from rcac_companion.transfer.real_flights import FIT_TOLERANCE_M, find_mission_start

# one worker runs this module: its module fixtures fly or fit for seconds (pytest-xdist)
pytestmark = pytest.mark.xdist_group("mission_start")

TOPICS = {
    "vehicle_local_position": [("uint64_t", "timestamp", 1), ("float", "x", 1),
                               ("float", "y", 1), ("float", "z", 1), ("float", "vx", 1),
                               ("float", "vy", 1), ("float", "vz", 1), ("float", "heading", 1),
                               ("bool", "xy_valid", 1), ("bool", "z_valid", 1)],
    "trajectory_setpoint": [("uint64_t", "timestamp", 1), ("float", "position", 3),
                            ("float", "velocity", 3), ("float", "yaw", 1)],
    "vehicle_land_detected": [("uint64_t", "timestamp", 1), ("bool", "landed", 1)],
    "vehicle_status": [("uint64_t", "timestamp", 1), ("uint8_t", "nav_state", 1),
                       ("uint8_t", "arming_state", 1)],
}
START_US = 1_000_000  # the writer's log start
SP_HZ, EST_HZ = 50, 100  # setpoints as the app streams them; PX4's estimate (logged)
ORIGIN = np.array([3.0, -2.0, -2.0])  # the mission's origin in the log's local frame [m]
HERE = ORIGIN + [0.05, -0.03, 0.1]  # where the take-off left the vehicle [m]
OFFBOARD_S = 8.0  # Offboard from here on (take-off 2-6 s, Hold 6-8 s)
WAYPOINT = load_mission("waypoint")
HELIX = load_mission("helix")


def estimate_error(t: np.ndarray) -> np.ndarray:
    """(n, 3) the fixture's estimate minus its setpoint [m] (a vehicle that tracks well)."""
    return np.column_stack((0.02 * np.sin(0.9 * t), 0.015 * np.cos(0.7 * t + 0.3),
                            0.01 * np.sin(1.3 * t)))


def stream(*pieces) -> tuple[np.ndarray, np.ndarray, list[float]]:
    """Setpoints at SP_HZ from OFFBOARD_S: each piece ``(duration_s, f(tau) -> (3,))``, the
    last one with its end sample (as the app's ticks); the times, the positions and the
    piece boundaries [s]."""
    ts, ps, marks, t0 = [], [], [], OFFBOARD_S
    for i, (duration, f) in enumerate(pieces):
        marks.append(t0)
        n = int(round(duration * SP_HZ))
        ks = range(n + 1) if i == len(pieces) - 1 else range(n)
        ts += [t0 + k / SP_HZ for k in ks]
        ps += [np.asarray(f(k / SP_HZ), dtype=float) for k in ks]
        t0 += n / SP_HZ
    marks.append(t0)
    return np.array(ts), np.array(ps), marks


def line(a, b, speed=1.0):
    d = float(np.linalg.norm(np.asarray(b) - a))
    return d / speed, lambda tau: a + min(1.0, tau * speed / d) * (np.asarray(b) - a)


def still(p, seconds):
    return seconds, lambda tau: p


def app_waypoint():
    """fly waypoint as it flew until 2026-12-18 (and a log flown so by any tool): a line to
    r(0), the waypoint itself, a 3-s hold, 60 s of the mission (the same point). The start a
    ULog can know: the arrival. (fly now holds at the origin and flies the step: see
    stepped_waypoint.)"""
    w = ORIGIN + WAYPOINT.reference(0.0)[0][0]
    t, p, marks = stream(line(HERE, w), still(w, 3.0), still(w, 60.0))
    return t, p, {"start": marks[1], "hold": marks[1], "app_start": marks[2]}


def stepped_waypoint():
    """A hold at the origin for 5 s, then the step to the waypoint, held 62 s."""
    w = ORIGIN + WAYPOINT.reference(0.0)[0][0]
    t, p, marks = stream(line(HERE, ORIGIN), still(ORIGIN, 5.0), still(w, 62.0))
    return t, p, {"start": marks[2], "hold": marks[1]}


def helix(clock=1.0):
    """A line to r(0), a 5-s hold, 60 s of the helix in mission time; the log's clock runs at
    ``clock`` log seconds per mission second (PX4 SITL ran at 0.98 of wall time)."""
    r0 = ORIGIN + HELIX.reference(0.0)[0][0]
    t, p, marks = stream(line(HERE, r0), still(r0, 5.0),
                         (60.0 * clock, lambda tau: ORIGIN + HELIX.reference(tau / clock)[0][0]))
    return t, p, {"start": marks[2], "hold": marks[1]}


def hover():
    """A still setpoint from the start of Offboard for 70 s: no step, no waypoint flight."""
    t, p, _ = stream(still(HERE, 70.0))
    return t, p, {}


def figure_eight():
    """Setpoints that follow no mission: a figure eight for 75 s, never still."""
    t, p, _ = stream((75.0, lambda tau: ORIGIN + [1.5 * math.sin(0.3 * tau),
                                                   0.8 * math.sin(0.6 * tau),
                                                   -0.3 * math.sin(0.2 * tau)]))
    return t, p, {}


def write_ulog(path: Path, procedure) -> dict:
    """A PX4-like ULog of the procedure: take-off, Hold, Offboard with its setpoints, Hold at
    the last setpoint for 3 s, Land; the estimate is the held setpoint plus
    :func:`estimate_error`. Returns the procedure's known times."""
    sp_t, sp, known = procedure
    end_s = float(sp_t[-1]) + 1.0 / SP_HZ
    land_s = end_s + 3.0
    w = ULogWriter(TOPICS)
    for ti, p in zip(sp_t, sp):
        w.data("trajectory_setpoint", _us(ti), {"position": tuple(p), "velocity": (math.nan,) * 3,
                                                "yaw": 0.0})
    hold = sp[-1]
    for k in range(int(3.0 * SP_HZ)):  # PX4's Hold: the position it switched at
        w.data("trajectory_setpoint", _us(end_s + k / SP_HZ),
               {"position": tuple(hold + [0.004, -0.003, 0.002]), "velocity": (math.nan,) * 3,
                "yaw": 0.0})
    est_t = np.arange(0.0, land_s + 6.0, 1.0 / EST_HZ)
    idx = np.searchsorted(sp_t, est_t, side="right") - 1
    pos = np.where((idx >= 0)[:, None], sp[np.clip(idx, 0, None)], HERE) + estimate_error(est_t)
    for ti, p in zip(est_t, pos):
        w.data("vehicle_local_position", _us(ti), {"x": p[0], "y": p[1], "z": p[2], "vx": 0.0,
                                                   "vy": 0.0, "vz": 0.0, "heading": 0.0,
                                                   "xy_valid": 1, "z_valid": 1})
    for ti, landed in ((0.0, 1), (2.5, 0), (land_s + 5.0, 1)):
        w.data("vehicle_land_detected", _us(ti), {"landed": landed})
    for ti, nav in ((0.0, 4), (2.0, 17), (6.0, 4), (OFFBOARD_S, 14), (end_s, 4), (land_s, 18)):
        w.data("vehicle_status", _us(ti), {"nav_state": nav, "arming_state": 2})
    w.write(path, {"MPC_XY_P": 0.95, "MC_ROLL_P": 6.5})
    return known


def _us(t: float) -> int:
    return START_US + int(round(t * 1e6))


def expected_horizontal(window: tuple[float, float]) -> float:
    """The fixture's horizontal RMS over ``window`` where the setpoint is still (float32)."""
    t = np.arange(0.0, window[1] + 1.0, 1.0 / EST_HZ)
    e = estimate_error(t)[(t >= window[0]) & (t <= window[1])].astype(np.float32)
    return float(np.sqrt(np.mean(e[:, 0].astype(float) ** 2 + e[:, 1].astype(float) ** 2)))


@pytest.fixture(scope="module")
def ulogs(tmp_path_factory) -> dict[str, tuple[Path, dict]]:
    folder = tmp_path_factory.mktemp("ulogs")
    out = {}
    for name, procedure in (("app_waypoint", app_waypoint()), ("stepped", stepped_waypoint()),
                            ("helix", helix()), ("helix_slow_clock", helix(0.98)),
                            ("figure_eight", figure_eight()), ("hover", hover())):
        path = folder / f"{name}.ulg"
        out[name] = (path, write_ulog(path, procedure))
    return out


# ---------------------------------------------------------------- ULogs: the fit
def test_waypoint_ulog_starts_where_the_setpoint_arrives_at_the_waypoint(ulogs):
    """The app's waypoint flight in a ULog: 63 s of one still setpoint (the hold and the
    mission). The longest still setpoint ends 60 s after the mission started; the fit takes
    the arrival, says that any start in the next 3 s (the hold) fits as well, and finds the
    mission's origin."""
    path, known = ulogs["app_waypoint"]
    found = find_mission_start(read_flight_log(path))  # no --mission: helix, then waypoint
    assert found.mission.name == "waypoint" and found.method == "fitted"
    assert found.start_s == pytest.approx(known["start"], abs=1e-6)
    assert found.hold_start_s == found.start_s  # it arrived along a line: no hold before
    assert found.ambiguous_s == pytest.approx(known["app_start"] - known["start"], abs=0.11)
    assert found.residual_m < 1e-6 and found.clock_ratio == 1.0
    assert found.offset_ned_m == pytest.approx(ORIGIN, abs=1e-5)
    # the line started where the take-off left it, not quite at the origin
    assert found.step_error_m == pytest.approx(np.linalg.norm(HERE - ORIGIN), abs=1e-5)


def test_stepped_waypoint_ulog_starts_at_the_step_and_flies_it_from_the_hold(ulogs):
    path, known = ulogs["stepped"]
    found = find_mission_start(read_flight_log(path), WAYPOINT)
    assert found.start_s == pytest.approx(known["start"], abs=1e-6)
    assert found.hold_start_s == pytest.approx(known["hold"], abs=1e-6)  # at the origin
    assert found.step_error_m < 1e-5


def test_a_hover_is_not_a_waypoint_flight(ulogs, capsys):
    """A setpoint still all along fits the waypoint's still reference (residual 0) but never
    stepped to it: refused, with why."""
    path, _ = ulogs["hover"]
    assert main(["validate", "--against", str(path), "--mission", "waypoint"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "got there by a step 1.73 m off the mission's" in err[0], err


@pytest.mark.parametrize("name", ["helix", "helix_slow_clock"])
def test_helix_ulog_starts_where_the_hold_ends_whatever_the_log_clock(ulogs, name):
    """The helix's first setpoint is its hold's: the start is the hold's last sample (one
    estimate period after the first helix setpoint at most); a log clock at 0.98 of the
    sender's is fitted (at 1.0 the least-squares start would sit half a second off)."""
    path, known = ulogs[name]
    found = find_mission_start(read_flight_log(path))
    assert found.mission.name == "helix"
    assert known["start"] <= found.start_s <= known["start"] + 1.0 / EST_HZ + 1e-9
    assert found.hold_start_s == pytest.approx(known["hold"], abs=1e-6)
    assert found.clock_ratio == pytest.approx(0.98 if "slow" in name else 1.0, abs=0.0026)
    assert found.residual_m < 0.01 and found.ambiguous_s == 0.0
    assert abs(found.fitted_start_s - found.start_s) < 0.1


def test_validate_against_a_waypoint_ulog_scores_mission_seconds_10_to_60(ulogs, capsys):
    path, known = ulogs["app_waypoint"]
    for extra in (["--mission", "waypoint"], []):
        assert main(["validate", "--against", str(path), *extra, "--seeds", "1",
                     "--json"]) == 0
        flight = json.loads(capsys.readouterr().out)["flights"][0]
        window = (known["start"] + 10.0, known["start"] + 60.0)
        assert flight["mission"] == "waypoint" and flight["window_s"] == pytest.approx(window)
        assert flight["real"]["horizontal"] == pytest.approx(expected_horizontal(window),
                                                             rel=2e-3)
        assert flight["predicted"]["horizontal"] > 0.0
        assert flight["start"]["method"] == "fitted"


def test_validate_against_a_helix_ulog_names_its_start_in_the_table(ulogs, capsys):
    path, _ = ulogs["helix_slow_clock"]
    start = find_mission_start(read_flight_log(path)).start_s
    assert main(["validate", "--against", str(path), "--seeds", "1"]) == 0
    out = capsys.readouterr().out
    assert f"{path.stem}: helix, start fitted at {start:.2f} s" in out
    assert "clock x0.98" in out


def test_setpoints_that_fit_no_mission_are_one_error_line(ulogs, capsys):
    path, _ = ulogs["figure_eight"]
    assert main(["validate", "--against", str(path), "--seeds", "1"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rcac-companion: error: ")
    assert "fit neither the helix mission" in err[0] and "nor the waypoint mission" in err[0]
    assert main(["validate", "--against", str(path), "--mission", "helix"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "do not fit the helix mission" in err[0]
    assert f"at most {FIT_TOLERANCE_M:g} m" in err[0]


def test_a_waypoint_ulog_is_not_taken_for_a_helix_nor_a_helix_for_a_waypoint(ulogs, capsys):
    for name, mission in (("app_waypoint", "helix"), ("helix", "waypoint")):
        assert main(["validate", "--against", str(ulogs[name][0]), "--mission", mission]) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and f"do not fit the {mission} mission" in err[0], err


def test_a_ulog_that_ends_inside_the_window_says_how_early(tmp_path, capsys):
    """A waypoint flight cut 20 s into its mission: the start is still found (fitted over
    the Offboard stretch there is) and the error says how much of the window is missing."""
    t, p, known = app_waypoint()
    keep = t < known["start"] + 20.0
    path = tmp_path / "short.ulg"
    write_ulog(path, (t[keep], p[keep], known))
    assert main(["validate", "--against", str(path), "--mission", "waypoint"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the flight ends" in err[0]
    missing = float(err[0].split("the flight ends ")[1].split(" s ")[0])
    last_estimate = t[keep][-1] + 1.0 / SP_HZ + 9.0  # the fixture: Hold 3 s, Land 6 s
    assert missing == pytest.approx(known["start"] + 60.0 - last_estimate, abs=0.06)


# ---------------------------------------------------------------- the app's recordings
def write_app_recording(path: Path, mission_file: Path, mission_name: str,
                        duration_s: float = 60.0) -> dict:
    """A recording as ``fly`` writes one (50 Hz): take-off, Hold, Offboard: a line to the
    mission's start point, a 3-s hold, the mission for ``duration_s``, Hold and Land; the
    mission file attached, its start logged, the scored window [t0 + 10, t0 + duration]."""
    from rcac_companion.records.attitude import euler321_to_quaternion
    from rcac_companion.records.recorder import FlightRecorder

    mission = load_mission(str(mission_file))
    r0 = ORIGIN + mission.reference(0.0)[0][0]
    t_sp, sp, marks = stream(line(HERE, r0), still(r0, 3.0),
                             (duration_s, lambda tau: ORIGIN + mission.reference(tau)[0][0]))
    t0 = marks[2]
    quat = euler321_to_quaternion(np.zeros((1, 3)))[0]
    with FlightRecorder(path, mission_name=mission_name,
                        metadata={"mission": mission_name, "vehicle": "x500",
                                  "parameters": "baseline", "speed_factor": 1.0}) as rec:
        rec.parameters(0.0, "flown", {"MPC_XY_P": 0.95})
        rec.attachment("mission.toml", mission_file.read_bytes(), "application/toml")
        for t, mode in ((0.0, "HOLD"), (2.0, "TAKEOFF"), (6.0, "HOLD"), (OFFBOARD_S, "OFFBOARD"),
                        (marks[3] + 0.02, "HOLD"), (marks[3] + 1.0, "LAND")):
            rec.flight_mode(t, mode, armed=True, in_air=t >= 2.0)
        rec.event(OFFBOARD_S, "info", "offboard started")
        rec.event(t0, "info", f"mission {mission_name} starts ({duration_s:g} s, "
                              "position-only setpoints at 50 Hz)")
        for t in np.arange(0.0, marks[3] + 8.0, 1.0 / SP_HZ):
            k = int(np.searchsorted(t_sp, t, side="right")) - 1
            target = sp[min(k, sp.shape[0] - 1)] if k >= 0 else HERE
            if 0 <= k < sp.shape[0]:
                rec.setpoint(t, target, None, 0.0)
            pos = target + estimate_error(np.array([t]))[0]
            rec.state(t, pos, np.zeros(3), quat, np.zeros(3))
            if t0 <= t < marks[3]:
                rec.tracking_error(t, pos - target, 0.0)
        rec.flight_mode(marks[3] + 7.0, "LAND", armed=False, in_air=False)
        rec.scoring(t0 + 10.0, t0 + duration_s)
    return {"start": t0, "hold": marks[1], "window": (t0 + 10.0, t0 + duration_s)}


@pytest.mark.parametrize("name", ["waypoint", "helix"])
def test_app_recording_carries_its_mission_start_and_window(name, tmp_path, capsys):
    path = tmp_path / f"app-{name}.mcap"
    known = write_app_recording(path, builtin_mission_path(name), name)
    found = find_mission_start(read_flight_log(path))
    assert found.method == "recorded" and found.mission.name == name
    assert found.start_s == pytest.approx(known["start"], abs=1e-9)
    assert found.hold_start_s == pytest.approx(known["hold"], abs=1e-9)
    assert found.window == pytest.approx(known["window"])
    assert found.residual_m < 0.005 and found.offset_ned_m == pytest.approx(ORIGIN, abs=0.005)
    assert main(["validate", "--against", str(path), "--seeds", "1", "--json"]) == 0
    flight = json.loads(capsys.readouterr().out)["flights"][0]
    assert flight["mission"] == name and flight["window_s"] == pytest.approx(known["window"])
    assert flight["start"]["start_s"] == pytest.approx(known["start"], abs=1e-9)
    assert flight["predicted"]["horizontal"] > 0.0


def test_app_recording_of_a_short_flight_is_scored_over_its_own_window(tmp_path, capsys):
    """fly --duration 30 scores mission seconds 10-30: so does --against."""
    path = tmp_path / "short.mcap"
    known = write_app_recording(path, builtin_mission_path("waypoint"), "waypoint", 30.0)
    assert main(["validate", "--against", str(path), "--seeds", "1", "--json"]) == 0
    flight = json.loads(capsys.readouterr().out)["flights"][0]
    assert flight["window_s"] == pytest.approx(known["window"])
    assert flight["real"]["horizontal"] == pytest.approx(expected_horizontal(known["window"]),
                                                         rel=0.02)


def test_app_recording_mission_comes_from_its_attachment(tmp_path):
    """A mission file that no longer exists where it was flown from: the recording's copy."""
    custom = tmp_path / "step.toml"
    custom.write_text('name = "step"\nduration_s = 60.0\n[trajectory]\nkind = "waypoints"\n'
                      'points_m = [[2.0, 0.0, -0.5]]\n')
    path = tmp_path / "step.mcap"
    known = write_app_recording(path, custom, "step")
    custom.unlink()
    found = find_mission_start(read_flight_log(path))
    assert found.mission.name == "step" and found.start_s == pytest.approx(known["start"])
    assert found.mission.reference(1.0)[0][0] == pytest.approx([2.0, 0.0, -0.5])


def test_app_recording_of_another_mission_than_asked_is_one_error_line(tmp_path, capsys):
    path = tmp_path / "app-waypoint.mcap"
    write_app_recording(path, builtin_mission_path("waypoint"), "waypoint")
    assert main(["validate", "--against", str(path), "--mission", "helix"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "the recording flew the waypoint mission, not helix" in err[0]


# ---------------------------------------------------------------- the simulated vehicle
@pytest.fixture(scope="module")
def flown(tmp_path_factory) -> dict[str, dict]:
    """One short waypoint and one short helix flight of ``fly`` on the simulated vehicle
    (PX4 defaults, 25 s missions at 10x: a busy machine slows the simulated vehicle, which
    says so, rather than degrading the flight): each flight's --json summary."""
    from sim_helpers import api_url, running_vehicle

    folder = tmp_path_factory.mktemp("flown")
    env = dict(os.environ, RCAC_COMPANION_LOGS=str(folder / "logs"))
    out = {}
    for name in ("waypoint", "helix"):
        with running_vehicle(speed_factor=10.0, boot_s=0.5) as v:
            proc = subprocess.run([sys.executable, "-m", "rcac_companion.cli", "fly", name,
                                   "--params", "baseline", "--connect", api_url(v),
                                   "--speed-factor", "10", "--duration", "25", "--json"],
                                  capture_output=True, text=True, timeout=240, env=env)
        assert proc.returncode == 0, proc.stderr[-2000:]
        out[name] = json.loads(proc.stdout)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", ["waypoint", "helix"])
def test_validate_against_the_apps_own_flights(flown, name, capsys):
    """`fly NAME` on the simulated vehicle, then `validate --against` its recording: the
    mission and its start from the recording, scored over the window fly scored, predicted
    within 2x on the x500 (validate's default)."""
    summary = flown[name]
    path = summary["recording"]
    log = read_flight_log(Path(path))
    assert main(["validate", "--against", path, "--seeds", "2", "--json"]) == 0
    flight = json.loads(capsys.readouterr().out)["flights"][0]
    assert flight["mission"] == name and flight["start"]["method"] == "recorded"
    assert flight["window_s"] == pytest.approx(list(log.scoring_window))
    assert flight["window_s"][1] - flight["window_s"][0] == pytest.approx(15.0, abs=0.01)
    assert flight["start"]["residual_m"] < FIT_TOLERANCE_M
    assert 0.5 < flight["ratio"]["horizontal"] < 2.0, flight["ratio"]


NAV_STATES = {"offboard": 14, "hold": 4, "takeoff": 17, "land": 18}


def recording_as_ulog(src: Path, dst: Path) -> None:
    """The app's recording as PX4 would have logged it, without the mission, its start or
    the window: the estimate, the setpoints (held onto the estimate's times), the modes,
    in-air and the flown parameters."""
    log = read_flight_log(src)
    w = ULogWriter(TOPICS)
    for ti, p, sp in zip(log.t, log.position, log.position_setpoint):
        w.data("vehicle_local_position", _us(ti), {"x": p[0], "y": p[1], "z": p[2], "vx": 0.0,
                                                   "vy": 0.0, "vz": 0.0, "heading": 0.0,
                                                   "xy_valid": 1, "z_valid": 1})
        if np.all(np.isfinite(sp)):
            w.data("trajectory_setpoint", _us(ti), {"position": tuple(sp),
                                                    "velocity": (math.nan,) * 3, "yaw": 0.0})
    w.data("vehicle_land_detected", _us(0.0), {"landed": 1})
    for a, b in log.airborne_intervals:
        w.data("vehicle_land_detected", _us(max(a, 0.0)), {"landed": 0})
        if math.isfinite(b):
            w.data("vehicle_land_detected", _us(b), {"landed": 1})
    for seg in log.modes:
        w.data("vehicle_status", _us(max(seg.start_s, 0.0)),
               {"nav_state": NAV_STATES.get(seg.name.lower(), 4), "arming_state": 2})
    w.write(dst, dict(log.parameters))


def first_setpoint_off_the_start(recording: Path, start_s: float) -> float:
    """Time [s] of the first setpoint ``fly`` sent (the recording's own times) from
    ``start_s`` on that differs from the last one before it: the helix's second (its first,
    r(0), is where it held), a waypoint mission's first (the step)."""
    keys = tuple(k for k, _ in SETPOINT_COLUMNS)
    sp = sample_columns(scan_mcap(recording, {"/samples/setpoint"}), "/samples/setpoint", keys)
    t, xyz = sp["t_s"], np.column_stack((sp["x_m"], sp["y_m"], sp["z_m"]))
    i = int(np.searchsorted(t, start_s - 0.005))  # stamps are vehicle time, within ms
    moved = np.flatnonzero(np.linalg.norm(xyz[i:] - xyz[max(i - 1, 0)], axis=1) > 1e-4)
    assert i > 0 and moved.size, f"{recording}: no setpoint moved after {start_s:.3f} s"
    return float(t[i + moved[0]])


@pytest.mark.slow
def test_the_apps_own_flights_as_ulogs_are_fitted_where_fly_started_them(flown, tmp_path):
    """The same flights without what the recording carries: each starts where fly started
    it (within a setpoint period: fly holds a waypoint mission at its origin and flies the
    step, so the step marks the start), or where its setpoints show it started when the
    busy machine held back the mission's second setpoint (at 10x, 10 ms of wall time is a
    0.1-s hold in flight time, and the setpoints are all a fit sees)."""
    for name in ("waypoint", "helix"):
        src = Path(flown[name]["recording"])
        recorded = find_mission_start(read_flight_log(src))
        dst = tmp_path / f"{name}.ulg"
        recording_as_ulog(src, dst)
        fitted = find_mission_start(read_flight_log(dst))
        assert fitted.mission.name == name and fitted.method == "fitted"
        held_back = first_setpoint_off_the_start(src, recorded.start_s) - recorded.start_s
        late = max(0.0, held_back - 1.0 / 50.0)  # beyond fly's setpoint period (50 Hz)
        assert abs(fitted.start_s - recorded.start_s) < 0.05 + late, (fitted, recorded, late)
        if name == "helix":
            assert fitted.hold_start_s == pytest.approx(recorded.hold_start_s, abs=0.05)
        else:
            assert fitted.step_error_m < 0.5  # the least squares alone: a still reference
