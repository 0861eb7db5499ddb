"""PX4 ULog replay: a ULog written here byte by byte (so the expected numbers are known), the
real logs of ../shared/data/ulog/, and damaged or foreign files (one line, exit 1)."""

from __future__ import annotations

import json
import math
import struct

import numpy as np
import pytest

from conftest import SHARED_ULOG
from rcac_companion.cli import main
from rcac_companion.records.metrics import flight_metrics
from rcac_companion.records.read_log import read_flight_log

# -- a ULog writer for fixtures (format: docs.px4.io dev_log/ulog_file_format) -----------------

START_US = 1_000_000
TYPES = {"uint64_t": "Q", "float": "f", "uint8_t": "B", "bool": "B"}


def _message(kind: bytes, body: bytes) -> bytes:
    return struct.pack("<HB", len(body), kind[0]) + body


def _key_value(key: str, value: bytes) -> bytes:
    return struct.pack("<B", len(key)) + key.encode() + value


class ULogWriter:
    """Topics as (name, [(type, field, count)]), then data rows in time order."""

    def __init__(self, topics: dict[str, list[tuple[str, str, int]]]):
        self.topics = topics
        self.ids = {name: i for i, name in enumerate(topics)}
        self.rows: list[tuple[int, bytes]] = []

    def data(self, topic: str, t_us: int, values: dict) -> None:
        fields = self.topics[topic]
        body = struct.pack("<H", self.ids[topic])
        for ftype, name, count in fields:
            value = t_us if name == "timestamp" else values[name]
            items = list(value) if count > 1 else [value]
            body += struct.pack("<" + TYPES[ftype] * count, *items)
        self.rows.append((t_us, _message(b"D", body)))

    def log(self, t_us: int, text: str) -> None:
        self.rows.append((t_us, _message(b"L", struct.pack("<BQ", ord("6"), t_us) +
                                         text.encode())))

    def parameter_change(self, t_us: int, name: str, value: float) -> None:
        self.rows.append((t_us, _message(b"P", _key_value(f"float {name}",
                                                          struct.pack("<f", value)))))

    def write(self, path, parameters: dict[str, float]) -> None:
        out = b"ULog\x01\x12\x35" + struct.pack("<BQ", 1, START_US)
        out += _message(b"B", bytes(16) + struct.pack("<3Q", 0, 0, 0))
        for name, fields in self.topics.items():
            spec = "".join(f"{t}[{c}] {n};" if c > 1 else f"{t} {n};" for t, n, c in fields)
            out += _message(b"F", f"{name}:{spec}".encode())
        out += _message(b"I", _key_value("char[7] sys_name", b"fixture"))
        out += _message(b"I", _key_value("uint32_t ver_sw_release",
                                         struct.pack("<I", 0x010F00FF)))
        for name, value in parameters.items():
            out += _message(b"P", _key_value(f"float {name}", struct.pack("<f", value)))
        for name, i in self.ids.items():
            out += _message(b"A", struct.pack("<BH", 0, i) + name.encode())
        for _, row in sorted(self.rows, key=lambda r: r[0]):
            out += row
        path.write_bytes(out)


TOPICS = {
    "vehicle_local_position": [("uint64_t", "timestamp", 1), ("float", "x", 1),
                               ("float", "y", 1), ("float", "z", 1), ("float", "vx", 1),
                               ("float", "vy", 1), ("float", "vz", 1), ("float", "heading", 1),
                               ("bool", "xy_valid", 1), ("bool", "z_valid", 1)],
    "trajectory_setpoint": [("uint64_t", "timestamp", 1), ("float", "position", 3),
                            ("float", "velocity", 3), ("float", "yaw", 1)],
    "vehicle_attitude": [("uint64_t", "timestamp", 1), ("float", "q", 4)],
    "vehicle_attitude_setpoint": [("uint64_t", "timestamp", 1), ("float", "q_d", 4)],
    "vehicle_thrust_setpoint": [("uint64_t", "timestamp", 1), ("float", "xyz", 3)],
    "vehicle_torque_setpoint": [("uint64_t", "timestamp", 1), ("float", "xyz", 3)],
    "vehicle_land_detected": [("uint64_t", "timestamp", 1), ("bool", "landed", 1)],
    "vehicle_status": [("uint64_t", "timestamp", 1), ("uint8_t", "nav_state", 1),
                       ("uint8_t", "arming_state", 1)],
}
# the fixture flight: take off at 5 s, position control 8-32 s, land at 35 s; a gain change
# at 20 s; estimate at 50 Hz, setpoint at 10 Hz (x/y NaN before 8 s), attitude at 100 Hz
LANDINGS = [(0.0, 1), (5.0, 0), (35.0, 1)]
MODES = [(0.0, 17), (8.0, 2), (32.0, 18)]
CHANGE_S = 20.0


def _us(t: float) -> int:
    return START_US + int(round(t * 1e6))


def _estimate(t: float) -> tuple:
    return (math.cos(0.2 * t) + 0.05 * math.sin(3.1 * t), math.sin(0.2 * t) - 0.03 * math.cos(
        2.3 * t), -2.0 + 0.02 * math.sin(1.7 * t), 0.1, 0.2, 0.0,
            (3.14 + 0.05 * math.sin(1.3 * t) + math.pi) % (2 * math.pi) - math.pi)


def _setpoint(t: float) -> tuple:
    xy = (math.cos(0.2 * t), math.sin(0.2 * t)) if t >= 8.0 else (math.nan, math.nan)
    return (*xy, -2.0, 3.14)


def _quat(roll: float, pitch: float, yaw: float) -> tuple:
    from rcac_companion.records.attitude import euler321_to_quaternion

    return tuple(euler321_to_quaternion(np.array([[roll, pitch, yaw]]))[0])


def write_fixture(path) -> None:
    w = ULogWriter(TOPICS)
    for k in range(0, 2000):  # 40 s at 50 Hz
        t = k * 0.02
        x, y, z, vx, vy, vz, heading = _estimate(t)
        w.data("vehicle_local_position", _us(t), {"x": x, "y": y, "z": z, "vx": vx, "vy": vy,
                                                  "vz": vz, "heading": heading, "xy_valid": 1,
                                                  "z_valid": 1})
    for k in range(0, 400):
        t = k * 0.1
        sx, sy, sz, syaw = _setpoint(t)
        w.data("trajectory_setpoint", _us(t), {"position": (sx, sy, sz),
                                               "velocity": (math.nan,) * 3, "yaw": syaw})
    for k in range(0, 4000):
        t = k * 0.01
        w.data("vehicle_attitude", _us(t), {"q": _quat(0.02 * math.sin(t), 0.01, 0.3)})
        w.data("vehicle_attitude_setpoint", _us(t), {"q_d": _quat(0.0, 0.0, 0.3)})
        w.data("vehicle_thrust_setpoint", _us(t), {"xyz": (0.0, 0.0, -0.5 - 0.1 * math.sin(t))})
        w.data("vehicle_torque_setpoint", _us(t), {"xyz": (0.01, -0.02, 0.003)})
    for t, landed in LANDINGS:
        w.data("vehicle_land_detected", _us(t), {"landed": landed})
    for t, nav in MODES:
        w.data("vehicle_status", _us(t), {"nav_state": nav, "arming_state": 2})
    w.parameter_change(_us(CHANGE_S), "MPC_XY_P", 0.5)
    w.log(_us(1.0), "fixture takeoff")
    w.write(path, {"MPC_XY_P": 0.95, "MC_ROLL_P": 6.5})


@pytest.fixture(scope="module")
def fixture_ulog(tmp_path_factory):
    path = tmp_path_factory.mktemp("ulog") / "fixture.ulg"
    write_fixture(path)
    return path


# -- independent expectations ---------------------------------------------------------------


def _f32(v):
    return np.float32(v).astype(float)


def _expected_position_errors(t_lo: float = -1.0, t_hi: float = 1e9) -> np.ndarray:
    """(m, 4) errors of the scored estimate samples: airborne (latest land_detected sample
    says not landed) and finite setpoint (latest setpoint sample), in [t_lo, t_hi)."""
    rows = []
    for k in range(2000):
        t = k * 0.02
        if not (t_lo <= t < t_hi):
            continue
        landed = [f for (tl, f) in LANDINGS if tl <= t][-1]
        if landed:
            continue
        ts = max(j * 0.1 for j in range(400) if j * 0.1 <= t + 1e-9)
        est, sp = _estimate(t), _setpoint(ts)
        e = [_f32(est[i]) - _f32(sp[i]) for i in range(3)]
        yaw = _f32(est[6]) - _f32(sp[3])
        rows.append(e + [(yaw + math.pi) % (2 * math.pi) - math.pi])
    return np.array(rows)


def _rms(values: np.ndarray) -> float | None:
    values = values[np.isfinite(values)]
    return float(np.sqrt(np.mean(values ** 2))) if values.size else None


def test_fixture_rms_equals_an_independent_computation(fixture_ulog):
    m = flight_metrics(read_flight_log(fixture_ulog))
    e = _expected_position_errors()
    for i, axis in enumerate(("x", "y", "z", "yaw")):
        assert m["rms"][axis] == pytest.approx(_rms(e[:, i]), rel=1e-9), axis
    assert m["rms"]["horizontal"] == pytest.approx(_rms(np.hypot(e[:, 0], e[:, 1])), rel=1e-9)
    assert m["max"]["x"] == pytest.approx(np.nanmax(np.abs(e[:, 0])), rel=1e-12)
    assert m["p95"]["z"] == pytest.approx(
        np.percentile(np.abs(e[:, 2]), 95, method="inverted_cdf"), rel=1e-12)
    assert m["samples_per_axis"]["x"] == np.isfinite(e[:, 0]).sum()
    assert m["samples_per_axis"]["z"] == len(e)


def test_fixture_yaw_error_wraps_across_pi(fixture_ulog):
    """heading about 3.14 +- 0.05 rad, so often near -3.1, against a setpoint of 3.14: the
    error stays small, never near 2 pi."""
    log = read_flight_log(fixture_ulog)
    assert np.nanmin(log.yaw) < -3.0 and np.nanmax(log.yaw) > 3.0
    assert flight_metrics(log)["max"]["yaw"] < 0.06


def test_fixture_segments_modes_parameters_attitude_and_actuation(fixture_ulog):
    log = read_flight_log(fixture_ulog)
    m = flight_metrics(log)
    modes = {s["name"]: s for s in m["segments"] if s["kind"] == "mode"}
    assert list(modes) == ["Takeoff", "Position", "Land"]
    e = _expected_position_errors(8.0, 32.0)
    assert modes["Position"]["rms"]["x"] == pytest.approx(_rms(e[:, 0]), rel=1e-9)
    params = [s for s in m["segments"] if s["kind"] == "parameters"]
    assert [s["name"] for s in params] == ["initial parameters", "parameters #1"]
    assert params[1]["start_s"] == pytest.approx(CHANGE_S)
    assert params[1]["changed"] == {"MPC_XY_P": pytest.approx(0.5)}
    after = _expected_position_errors(CHANGE_S, 1e9)
    assert params[1]["rms"]["y"] == pytest.approx(_rms(after[:, 1]), rel=1e-9)
    assert log.parameters["MPC_XY_P"] == pytest.approx(0.95)
    assert log.events[0][2] == "fixture takeoff"
    # attitude: roll error 0.02 sin t over the airborne 100 Hz samples [5, 35)
    t = np.arange(4000) * 0.01
    air = (t >= 5.0) & (t < 35.0)
    assert m["attitude"]["rms"]["roll"] == pytest.approx(_rms(0.02 * np.sin(t[air])), rel=1e-5)
    assert m["attitude"]["rms"]["pitch"] == pytest.approx(0.01, rel=1e-5)
    thrust = np.abs(_f32(-0.5 - 0.1 * np.sin(t[air])))
    assert m["actuation"]["rms"]["thrust"] == pytest.approx(_rms(thrust), rel=1e-6)
    assert m["actuation"]["units"]["thrust"] == "normalized"
    assert m["actuation"]["rms"]["tau_y"] == pytest.approx(0.02, rel=1e-6)
    assert log.metadata["px4_release"] == "v1.15.0"


def test_fixture_replay_cli_json_and_plots(fixture_ulog, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["replay", str(fixture_ulog), "--out", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc) >= {"rms", "max", "p95", "segments", "samples", "duration_s",
                        "unavailable", "attitude", "actuation"}
    assert (out / "replay.json").exists()
    names = {p.rsplit("/", 1)[1] for p in doc["plots"]}
    assert names == {"tracking.png", "xy_track.png", "error_distribution.png", "attitude.png"}
    assert all((out / n).stat().st_size > 10_000 for n in names)


def test_a_missing_topic_is_reported_not_raised(tmp_path):
    """No trajectory_setpoint and no land detector: pyulog's bare IndexError is handled."""
    topics = {k: TOPICS[k] for k in ("vehicle_local_position", "vehicle_attitude")}
    w = ULogWriter(topics)
    for k in range(100):
        x, y, z, vx, vy, vz, h = _estimate(k * 0.02)
        w.data("vehicle_local_position", _us(k * 0.02), {"x": x, "y": y, "z": z, "vx": vx,
                                                         "vy": vy, "vz": vz, "heading": h,
                                                         "xy_valid": 1, "z_valid": 1})
        w.data("vehicle_attitude", _us(k * 0.02), {"q": (1.0, 0.0, 0.0, 0.0)})
    path = tmp_path / "bare.ulg"
    w.write(path, {})
    m = flight_metrics(read_flight_log(path))
    assert m["rms"]["x"] is None and "setpoint" in m["unavailable"]["x"]
    assert "vehicle_land_detected" in m["unavailable"]["airborne"]
    assert m["attitude"] is None and m["actuation"] is None


# -- damaged and foreign files --------------------------------------------------------------


def _one_line_error(capsys, argv) -> str:
    assert main(argv) == 1
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("rcac-companion: error: ")
    assert captured.out == ""
    return lines[0]


@pytest.mark.parametrize("content, expect", [
    (b"", "empty file"),
    (b"hello, not a flight log\n", "neither an MCAP recording nor a PX4 ULog"),
    (b"ULog\x01\x12\x35\x01" + bytes(8) + bytes(range(256)) * 40, "not a readable PX4 ULog"),
    (b"\x89MCAP0\r\n" + bytes(5), "no state estimate"),
])
def test_damaged_or_foreign_files_give_one_line(tmp_path, capsys, content, expect):
    path = tmp_path / "bad.ulg"
    path.write_bytes(content)
    line = _one_line_error(capsys, ["replay", str(path), "--out", str(tmp_path / "o")])
    assert expect in line


def test_a_folder_or_missing_file_gives_one_line(tmp_path, capsys):
    assert "is a folder" in _one_line_error(capsys, ["replay", str(tmp_path)])
    assert "no such file" in _one_line_error(capsys, ["replay", str(tmp_path / "none.ulg")])


def test_an_unreadable_file_gives_one_line(tmp_path, capsys):
    import os

    path = tmp_path / "locked.ulg"
    path.write_bytes(b"ULog")
    path.chmod(0)
    try:
        if os.access(path, os.R_OK):
            pytest.skip("running as a user who can read any file (root)")
        assert "permission denied" in _one_line_error(capsys, ["replay", str(path)])
    finally:
        path.chmod(0o600)


def test_a_cut_ulog_reports_what_it_holds(fixture_ulog, tmp_path, capsys):
    data = fixture_ulog.read_bytes()
    cut = tmp_path / "cut.ulg"
    cut.write_bytes(data[: len(data) // 2])
    assert main(["replay", str(cut), "--no-plots", "--json", "--out", str(tmp_path / "o")]) == 0
    doc = json.loads(capsys.readouterr().out)  # pyulog's own messages stay off stdout
    assert doc["flight"]["duration_s"] < 40.0


# -- the real logs --------------------------------------------------------------------------

REAL = {
    "hardware": "fsyrh_log_61_2024-2-6-16-27-02.ulg",
    "events": "pyulog_sample_px4_events.ulg",
    "v1_9": "yuneec_position.ulg",
    "appended": "pyulog_sample_appended_multiple.ulg",
}


def _real(name: str):
    path = SHARED_ULOG / REAL[name]
    if not path.exists():
        pytest.skip(f"{path} not present (the shared PX4 logs live beside the checkout; the "
                    "fixture tests above cover the same code paths)")
    return path


def _replay_json(path, tmp_path, capsys) -> dict:
    assert main(["replay", str(path), "--json", "--no-plots", "--out", str(tmp_path)]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("name", list(REAL))
def test_every_real_log_gives_a_report(name, tmp_path, capsys):
    doc = _replay_json(_real(name), tmp_path, capsys)
    assert set(doc["rms"]) == {"x", "y", "z", "horizontal", "yaw"}
    for axis, value in doc["rms"].items():
        assert value is None and axis in doc["unavailable"] or (
            value is not None and math.isfinite(value))


def test_hardware_log_without_position_control(tmp_path, capsys):
    """Real CubeOrange flight in stabilized / altitude modes: attitude errors are reported,
    x and y are not, and the report says why."""
    doc = _replay_json(_real("hardware"), tmp_path, capsys)
    for axis in ("x", "y", "horizontal"):
        assert doc["rms"][axis] is None
        assert "no position control" in doc["unavailable"][axis]
    assert "Altitude" in doc["unavailable"]["x"] and "Stabilized" in doc["unavailable"]["x"]
    assert all(0.0 < doc["attitude"]["rms"][a] < 0.2 for a in ("roll", "pitch", "yaw"))
    assert doc["rates"]["rms"]["p"] > 0 and doc["actuation"]["rms"]["tau_x"] > 0
    assert doc["rms"]["z"] is not None  # altitude mode holds a z setpoint part of the time
    assert doc["flight"]["metadata"]["px4_release"] == "v1.14.0"


def test_appended_data_log_is_parsed_and_says_why_it_cannot_be_scored(tmp_path, capsys):
    doc = _replay_json(_real("appended"), tmp_path, capsys)
    assert doc["flight"]["metadata"]["appended_data"] == "yes"
    assert doc["samples"] == 0
    assert all("never airborne" in doc["unavailable"][a] for a in doc["rms"])
    assert "never armed" in doc["unavailable"]["x"]


def test_v1_9_field_names_are_read(tmp_path, capsys):
    doc = _replay_json(_real("v1_9"), tmp_path, capsys)
    assert all(doc["rms"][a] is not None for a in ("x", "y", "z", "yaw"))
    assert [m[2] for m in doc["flight"]["modes"]] == ["Manual", "Position"]


def test_real_log_rms_equals_an_independent_computation(tmp_path, capsys):
    """pyulog's arrays, held and selected here with plain numpy, against replay's numbers."""
    from pyulog import ULog

    path = _real("events")
    doc = _replay_json(path, tmp_path, capsys)
    u = ULog(str(path))
    lp = u.get_dataset("vehicle_local_position").data
    sp = u.get_dataset("trajectory_setpoint").data
    ld = u.get_dataset("vehicle_land_detected").data
    t = lp["timestamp"]
    i = np.searchsorted(sp["timestamp"], t, side="right") - 1
    j = np.searchsorted(ld["timestamp"], t, side="right") - 1
    ok = (i >= 0) & (j >= 0)
    airborne = ok & (ld["landed"][np.maximum(j, 0)] == 0)
    fresh = ok & (t - sp["timestamp"][np.maximum(i, 0)] <= 0.6e6)  # 3 x the 0.2 s median
    for k, axis in enumerate("xyz"):
        e = lp[axis].astype(float) - sp[f"position[{k}]"][np.maximum(i, 0)].astype(float)
        sel = airborne & fresh & np.isfinite(e) & (lp["xy_valid" if k < 2 else "z_valid"] == 1)
        assert doc["rms"][axis] == pytest.approx(np.sqrt(np.mean(e[sel] ** 2)), rel=1e-6), axis
