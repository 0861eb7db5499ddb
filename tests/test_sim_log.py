"""The simulated vehicle's own flight log: the ULog writer (against pyulog), PX4's logger
(SDLOG_MODE, SDLOG_PROFILE rates, no ground truth, no SIH_*), the log protocol as PX4 v1.15
answers it (offline and on the wire, truncated and garbled requests included), and a real
MAVSDK client listing and downloading the log of a short flight
(:mod:`rcac_companion.flight.log_download`)."""

from __future__ import annotations

import asyncio
import math
import os
import socket
import struct
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import development as mavlink
from pyulog import ULog

from rcac_companion.flight.embedded_vehicle import free_instance
from rcac_companion.identification.data import read_ulog_data
from sim.flight_logger import FlightLogger, topic_intervals
from sim.log_protocol import DATA_LEN, LogServer
from sim.mavlink_link import LinkFaults
from sim.mavlink_vehicle import SimulatedVehicle, SimVehicleConfig
from sim.px4_commander import Mode
from sim.px4_telemetry import ORIGIN_ALT_M
from sim.ulog_writer import Field, Format, ULogWriter
from sim.vehicles import X500
from sim_helpers import api_url, first_test_instance, running_vehicle

# -- the ULog writer ---------------------------------------------------------------------------


def test_ulog_writer_round_trip_through_pyulog(tmp_path):
    fmt = ("uint64_t timestamp;float[3] xyz;double d;int8_t i8;uint16_t u16;int32_t i32;"
           "uint8_t[3] _padding0;bool flag;char[4] tag;int64_t big;uint8_t[5] _padding1;")
    path = tmp_path / "t.ulg"
    w = ULogWriter(path, 1_000_000, {"topic_a": fmt, "topic_b": [Field("uint64_t", "timestamp"),
                                                                 Field("float", "v")]},
                   info={"sys_name": "PX4", "ver_sw_release": 0x010F02FF,
                         "time_ref_utc": ("int32_t", -3600)},
                   parameters={"MPC_XY_P": 0.95, "CA_ROTOR_COUNT": 4})
    a0, a1 = w.add_logged("topic_a"), w.add_logged("topic_a", multi_id=1)
    b = w.add_logged("topic_b")
    assert w.add_logged("topic_a") == a0 and len({a0, a1, b}) == 3
    for k in range(50):
        t = 1_000_000 + 10_000 * k
        w.data(a0, (t, 0.5 * k, -1.0, 3.25, 1e-300 * k, -k, 60000, -70000 - k, k % 2 == 1,
                    b"ab\0\0", -(2 ** 40) - k))
        w.data(a1, (t + 1, 1.0, 2.0, 3.0, 0.0, 0, 0, 0, False, b"zzzz", 0))
        if k % 5 == 0:
            w.data(b, (t + 2, float(k)))
    w.parameter("MPC_XY_P", 0.5)
    w.logging(1_200_000, "hello", "warning")
    w.sync()
    w.dropout(12)
    w.close()
    u = ULog(str(path))
    assert not u.file_corruption
    assert u.start_timestamp == 1_000_000
    assert u.msg_info_dict["sys_name"] == "PX4" and u.msg_info_dict["time_ref_utc"] == -3600
    assert u.msg_info_dict["ver_sw_release"] == 0x010F02FF
    assert u.initial_parameters["CA_ROTOR_COUNT"] == 4
    assert isinstance(u.initial_parameters["CA_ROTOR_COUNT"], int)
    assert u.initial_parameters["MPC_XY_P"] == pytest.approx(0.95, rel=1e-7)
    assert [(t, n, v) for t, n, v in u.changed_parameters if n == "MPC_XY_P"][-1][2] == \
        pytest.approx(0.5)
    assert [(m.log_level, m.timestamp, m.message) for m in u.logged_messages] == \
        [(ord("4"), 1_200_000, "hello")]  # ASCII, as PX4 writes it
    assert [d.duration for d in u.dropouts] == [12]
    a = u.get_dataset("topic_a", 0).data
    assert a["timestamp"].tolist() == [1_000_000 + 10_000 * k for k in range(50)]
    assert a["xyz[0]"].dtype == np.float32 and a["d"].dtype == np.float64
    assert a["xyz[0]"].tolist() == [0.5 * k for k in range(50)]
    assert a["d"][7] == 7e-300 and a["i8"][7] == -7 and a["u16"][3] == 60000
    assert a["i32"][9] == -70009 and a["big"][9] == -(2 ** 40) - 9
    assert a["flag"].tolist() == [k % 2 for k in range(50)]
    assert not any(k.startswith("_padding1") for k in a)  # the trailing one is not written
    assert u.get_dataset("topic_a", 1).data["tag[0]"][0] == ord("z")
    bd = u.get_dataset("topic_b").data
    assert bd["timestamp"].tolist() == [1_000_002 + 50_000 * k for k in range(10)]


def test_ulog_writer_rejects_what_ulog_cannot_hold(tmp_path):
    with pytest.raises(ValueError, match="first field must be uint64_t timestamp"):
        Format("x", "float v;uint64_t timestamp;")
    with pytest.raises(ValueError, match="not a basic type"):
        Format("x", "uint64_t timestamp;vehicle_status nested;")
    w = ULogWriter(tmp_path / "x.ulg", 0, {"x": "uint64_t timestamp;"})
    with pytest.raises(KeyError, match="no format"):
        w.add_logged("y")
    with pytest.raises(TypeError, match="neither an int nor a float"):
        w.parameter("P", "1")
    w.close()


# -- the logger, flown frame by frame ----------------------------------------------------------


def _vehicle(tmp_path: Path, parameters: dict | None = None, vehicle=X500, **config):
    """A vehicle not started (its frames run by :func:`_fly`); its ports are bound all the
    same, so on a machine shared with other test runs a port taken meanwhile means another
    try."""
    first = first_test_instance()
    for attempt in range(5):
        try:
            v = SimulatedVehicle(SimVehicleConfig(
                vehicle, boot_s=0.3, log_dir=tmp_path / "logs",
                instance=free_instance(first, first + 4), **config))
            break
        except OSError:
            if attempt == 4:
                raise
            time.sleep(0.2)
    for name, value in (parameters or {}).items():
        v.table.set(name, value)
    return v


def _fly(v, until_s: float, arm_at=(0.5,), land_at=(6.0,), on_frame=None) -> None:
    """Frames without the wire: arm and take off at ``arm_at``, land at ``land_at``."""
    c = v.commander
    while v.time_s < until_s - 1e-9:
        t = v.time_s
        if any(abs(t - a) < 0.004 for a in arm_at):
            assert c.arm(t, v._estimate()) == 0
            assert c.takeoff(t, v._estimate(), None, ORIGIN_ALT_M) == 0
        if any(abs(t - a) < 0.004 for a in land_at):
            c.set_mode(t, v._estimate(), Mode.LAND)
        if on_frame is not None:
            on_frame(v)
        v._frame()


def _rates(path: Path) -> dict[str, float]:
    u = ULog(str(path))
    out = {}
    for d in u.data_list:
        t = d.data["timestamp"]
        out[d.name] = (t.size - 1) / ((t[-1] - t[0]) * 1e-6) if t.size > 1 else 0.0
    return out


def test_intervals_per_profile():
    default = topic_intervals(1)
    assert default["actuator_motors"] == 100 and default["sensor_combined"] == 0
    assert default["vehicle_torque_setpoint"] == 20 and default["vehicle_attitude"] == 50
    assert default["vehicle_local_position"] == 100
    assert topic_intervals(0) == default  # PX4: no profile -> the default set
    sysid = topic_intervals(1 | 8)
    assert sysid["vehicle_torque_setpoint"] == 0 and sysid["vehicle_angular_velocity"] == 0
    assert sysid["actuator_motors"] == 100  # v1.15's sysid set has no motors
    assert set(topic_intervals(8)) == {"sensor_combined", "vehicle_angular_velocity",
                                       "vehicle_torque_setpoint"}
    high = topic_intervals(1 | 8 | 16)
    assert all(high[n] == 0 for n in ("actuator_motors", "vehicle_thrust_setpoint",
                                      "vehicle_rates_setpoint", "vehicle_attitude_setpoint"))
    assert high["vehicle_local_position"] == 100


def test_default_profile_logs_at_px4_rates_from_arming_to_disarming(tmp_path):
    v = _vehicle(tmp_path)
    try:
        files = []
        _fly(v, 14.0, on_frame=lambda v: files.append(len(v.logger.files)))
        assert files[0] == 0 and not v.commander.s.armed  # nothing before arming (mode 0)
        assert len(v.logger.files) == 1 and not v.logger.logging
        path = v.logger.files[0]
        assert path.parent.parent == tmp_path / "logs" and path.suffix == ".ulg"
        r = _rates(path)
        for name, hz in (("sensor_combined", 500.0), ("vehicle_angular_velocity", 50.0),
                         ("vehicle_torque_setpoint", 50.0), ("vehicle_thrust_setpoint", 50.0),
                         ("vehicle_rates_setpoint", 50.0), ("actuator_motors", 10.0),
                         ("vehicle_attitude", 20.0), ("vehicle_local_position", 10.0),
                         ("trajectory_setpoint", 5.0)):
            assert r[name] == pytest.approx(hz, rel=0.03), name
        data = read_ulog_data(path)
        assert data.motors_source == "actuator_motors" and data.rotor_count == 4
        assert data.vehicle_type == "multirotor" and data.airborne
        assert data.gyro_source == "sensor_combined" and data.torque is not None
        assert data.thrust is not None and data.accuracy is not None
        # hover: specific force about -g along body z, thrust near the hover thrust
        air = (data.accel.t > data.airborne[0][0] + 2.0) & (data.accel.t < 5.5)
        assert np.median(data.accel.values[air, 2]) == pytest.approx(-9.81, abs=0.3)
        u = ULog(str(path))
        assert u.initial_parameters["CA_ROTOR_COUNT"] == 4
        assert u.initial_parameters["SDLOG_PROFILE"] == 1
        assert u.initial_parameters["CA_ROTOR0_PX"] == pytest.approx(v.table["CA_ROTOR0_PX"])
        assert u.msg_info_dict["sys_name"] == "PX4"
        texts = [m.message for m in u.logged_messages]
        assert "Armed by external command" in texts and "Disarmed by landing" in texts
    finally:
        v.close()


def test_identification_profile_logs_at_full_rate_after_a_reboot(tmp_path):
    v = _vehicle(tmp_path)
    try:
        v._frame()  # the boot: SDLOG_PROFILE 1 read
        v.table.set("SDLOG_PROFILE", 1 | 8 | 16)
        _fly(v, 12.0, arm_at=(0.5,), land_at=(4.0,))
        assert _rates(v.logger.files[0])["actuator_motors"] == pytest.approx(10.0, rel=0.05)
        assert v.logger.reboot(v, 1.0) == 0  # disarmed: ACCEPTED, the profile applies now
        _fly(v, 24.0, arm_at=(12.5,), land_at=(16.0,))
        assert len(v.logger.files) == 2
        r = _rates(v.logger.files[1])
        for name in ("sensor_combined", "vehicle_angular_velocity", "vehicle_torque_setpoint",
                     "vehicle_thrust_setpoint", "vehicle_rates_setpoint", "actuator_motors"):
            assert r[name] == pytest.approx(500.0, rel=0.01), name
        assert r["vehicle_attitude_setpoint"] == pytest.approx(100.0, rel=0.02)
        assert r["vehicle_local_position"] == pytest.approx(10.0, rel=0.05)
        data = read_ulog_data(v.logger.files[1])
        assert data.motors.rate_hz == pytest.approx(500.0, rel=0.01)
        # the filtered rates trail the raw gyro (filter and delay), as on PX4
        assert not np.allclose(data.rates.values, data.gyro.values)
    finally:
        v.close()


def test_reboot_is_refused_while_armed_and_param1_zero_does_nothing(tmp_path):
    v = _vehicle(tmp_path)
    try:
        _fly(v, 2.0)
        assert v.commander.s.armed and v.logger.logging
        assert v.logger.reboot(v, 1.0) == 2  # DENIED
        assert v.logger.reboot(v, 0.0) == 0 and v.logger.logging
    finally:
        v.close()


@pytest.mark.parametrize("mode,files_at_arming", [(1, 1), (2, 1), (-1, 0), (4, 0)])
def test_sdlog_mode(tmp_path, mode, files_at_arming):
    v = _vehicle(tmp_path, {"SDLOG_MODE": mode})
    try:
        seen = {}
        _fly(v, 20.0, arm_at=(0.5, 14.0), land_at=(4.0,),
             on_frame=lambda v: seen.setdefault(round(v.time_s, 2), len(v.logger.files)))
        assert seen[0.3] == files_at_arming  # before the first arming
        expected = {1: 2, 2: 1, -1: 0, 4: 1}[mode]
        assert len(v.logger.files) == expected
        if mode in (2, 4):
            assert v.logger.logging  # until shutdown: still writing
        if mode in (1, 2):  # from boot: the log starts before arming
            u = ULog(str(v.logger.files[0]))
            assert u.start_timestamp < 300_000
    finally:
        v.close()


def test_no_ground_truth_topic_and_no_simulator_parameter(tmp_path):
    v = _vehicle(tmp_path, {"SDLOG_PROFILE": 255})
    # a simulator parameter in the vehicle's table (as SIH's are in PX4 SITL's)
    v.table.names.append("SIH_T_MAX")
    v.table.index["SIH_T_MAX"] = len(v.table.names) - 1
    v.table.types["SIH_T_MAX"] = mavlink.MAV_PARAM_TYPE_REAL32
    v.table.values["SIH_T_MAX"] = 5.0

    def change(v):
        if abs(v.time_s - 3.0) < 0.004:
            v.table.set("MPC_XY_P", 0.5)
            v.table.set("SIH_T_MAX", 6.0)

    try:
        _fly(v, 9.0, land_at=(5.0,), on_frame=change)
        u = ULog(str(v.logger.files[0]))
        names = {d.name for d in u.data_list}
        assert names and not any("groundtruth" in n for n in names)
        assert not any(k.startswith("SIH_") for k in u.initial_parameters)
        changed = {n for _, n, _ in u.changed_parameters}
        assert "MPC_XY_P" in changed and not any(n.startswith("SIH_") for n in changed)
    finally:
        v.close()


# -- the log protocol, offline -----------------------------------------------------------------


class _Logs:
    """A stand-in for the logger: a folder of logs."""

    def __init__(self, root: Path) -> None:
        self.log_dir = root

    def listed(self):
        return FlightLogger(self.log_dir).listed()


def _write_logs(root: Path, sizes) -> list[Path]:
    paths = []
    for i, n in enumerate(sizes):
        p = root / "2026-12-24" / f"10_00_0{i}.ulg"
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(bytes((k * 7 + i) % 256 for k in range(n)))
        os.utime(p, (1_797_000_000 + i, 1_797_000_000 + i))
        paths.append(p)
    return paths


def _msg(kind: str, **fields):
    cls = {"LOG_REQUEST_LIST": mavlink.MAVLink_log_request_list_message,
           "LOG_REQUEST_DATA": mavlink.MAVLink_log_request_data_message,
           "LOG_REQUEST_END": mavlink.MAVLink_log_request_end_message,
           "LOG_ERASE": mavlink.MAVLink_log_erase_message}[kind]
    return cls(target_system=1, target_component=1, **fields)


def test_log_protocol_as_px4_v115_answers(tmp_path):
    server = LogServer(_Logs(tmp_path))
    # before anything is listed a data request is ignored
    server.handle(_msg("LOG_REQUEST_DATA", id=0, ofs=0, count=90))
    assert server.pending() == []
    server.handle(_msg("LOG_REQUEST_LIST", start=0, end=0xFFFF))
    (e,) = server.pending()
    assert (e.id, e.num_logs, e.last_log_num, e.size, e.time_utc) == (0, 0, 0, 0, 0)
    paths = _write_logs(tmp_path, [200, 1000])
    server.handle(_msg("LOG_REQUEST_LIST", start=0, end=0xFFFF))
    entries = server.pending()
    assert [(m.id, m.num_logs, m.last_log_num, m.size, m.time_utc) for m in entries] == \
        [(0, 2, 1, 200, 1_797_000_000), (1, 2, 1, 1000, 1_797_000_001)]
    assert server.pending() == []
    # one entry asked (end - start not above the count): the same snapshot, clamped
    paths[0].write_bytes(bytes(300))
    server.handle(_msg("LOG_REQUEST_LIST", start=1, end=5))
    assert [(m.id, m.last_log_num, m.size) for m in server.pending()] == [(1, 1, 1000)]
    server.handle(_msg("LOG_REQUEST_LIST", start=0, end=0xFFFF))  # a new listing: fresh
    assert [m.size for m in server.pending()] == [300, 1000]
    # data: 90-byte chunks, the last one short
    server.handle(_msg("LOG_REQUEST_DATA", id=1, ofs=90, count=250))
    data = server.pending()
    assert [(m.id, m.ofs, m.count) for m in data] == [(1, 90, 90), (1, 180, 90), (1, 270, 70)]
    body = paths[1].read_bytes()
    assert bytes(data[0].data) == body[90:180] and bytes(data[2].data[:70]) == body[270:340]
    assert bytes(data[2].data[70:]) == bytes(20)
    # to the end of the file; past the end and a count of 0: one LOG_DATA of count 0
    server.handle(_msg("LOG_REQUEST_DATA", id=1, ofs=900, count=1000))
    assert [(m.ofs, m.count) for m in server.pending()] == [(900, 90), (990, 10)]
    server.handle(_msg("LOG_REQUEST_DATA", id=1, ofs=5000, count=90))
    assert [(m.ofs, m.count) for m in server.pending()] == [(5000, 0)]
    server.handle(_msg("LOG_REQUEST_DATA", id=0, ofs=0, count=0))
    assert [(m.id, m.ofs, m.count) for m in server.pending()] == [(0, 0, 0)]
    # an id not listed: no answer
    server.handle(_msg("LOG_REQUEST_DATA", id=2, ofs=0, count=90))
    assert server.pending() == []
    # a large request goes out over several frames, within the budget of each
    small = LogServer(_Logs(tmp_path), bytes_per_frame=5 * DATA_LEN)
    small.handle(_msg("LOG_REQUEST_LIST", start=0, end=0xFFFF))
    small.pending()
    small.handle(_msg("LOG_REQUEST_DATA", id=1, ofs=0, count=0xFFFFFFFF))
    frames = [small.pending() for _ in range(4)]
    assert [len(f) for f in frames] == [5, 5, 2, 0]
    assert b"".join(bytes(m.data[:m.count]) for f in frames for m in f) == body
    # END: the snapshot is gone, data requests are ignored until the next list
    server.handle(_msg("LOG_REQUEST_END"))
    server.handle(_msg("LOG_REQUEST_DATA", id=0, ofs=0, count=90))
    assert server.pending() == []
    # ERASE: every log deleted
    server.handle(_msg("LOG_ERASE"))
    assert not any(p.exists() for p in paths)
    server.handle(_msg("LOG_REQUEST_LIST", start=0, end=0xFFFF))
    assert [m.num_logs for m in server.pending()] == [0]


# -- on the wire: truncated and garbled requests -----------------------------------------------


def _frame(msgid: int, payload: bytes, crc_extra: int, seq: int = 0) -> bytes:
    """A MAVLink 2 frame from system 245, component 190 with ``payload`` as given (a payload
    cut short is what MAVLink 2's trailing-zero truncation sends)."""
    from pymavlink.generator.mavcrc import x25crc

    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, 245, 190,
                         msgid & 0xFFFF, msgid >> 16)
    crc = x25crc(header[1:] + payload)
    crc.accumulate(bytes([crc_extra]))
    return header + payload + struct.pack("<H", crc.crc)


LIST_CRC = mavlink.MAVLink_log_request_list_message.crc_extra
DATA_CRC = mavlink.MAVLink_log_request_data_message.crc_extra


def _replies(sock, kinds, timeout: float = 1.5, want: int | None = None) -> list:
    """The messages of ``kinds`` that arrive within ``timeout`` (or once ``want`` came, and
    a little longer, to see that no more come)."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    out, end = [], time.monotonic() + timeout
    while time.monotonic() < end:
        if want is not None and len(out) >= want:
            end = min(end, time.monotonic() + 0.2)
            want = None
        sock.settimeout(max(0.01, end - time.monotonic()))
        try:
            data = sock.recv(65536)
        except TimeoutError:
            break
        for m in parser.parse_buffer(data) or []:
            if m.get_type() in kinds:
                out.append(m)
    return out


def test_log_protocol_on_the_wire_truncated_and_garbled(tmp_path):
    # SDLOG_MODE 1: a log from boot, being written, listed with its size so far
    with running_vehicle(parameters={"SDLOG_MODE": 1}, boot_s=0.3, speed_factor=1.0,
                         log_dir=tmp_path / "logs") as v:
        remote = ("127.0.0.1", v.config.ports["gcs"][0])
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        sock.bind(("127.0.0.1", 0))
        try:
            time.sleep(0.5)
            kinds = ("LOG_ENTRY", "LOG_DATA")
            lst = mavlink.MAVLINK_MSG_ID_LOG_REQUEST_LIST
            full = struct.pack("<HHBB", 0, 0xFFFF, 1, 1)
            garbled = bytearray(_frame(lst, full, LIST_CRC))
            garbled[-3] ^= 0x55  # a payload byte: the CRC fails
            sock.sendto(bytes(garbled), remote)
            assert _replies(sock, kinds, 0.6) == []
            sock.sendto(_frame(lst, full, LIST_CRC, 1), remote)
            (e1,) = _replies(sock, kinds, want=1)
            assert (e1.id, e1.num_logs, e1.last_log_num) == (0, 1, 0) and e1.size > 0
            _replies(sock, (), 1.1)  # the log grows (flushed every second); the streams read
            sock.sendto(_frame(lst, full, LIST_CRC, 2), remote)
            (e2,) = _replies(sock, kinds, want=1)
            assert e2.size > e1.size
            # LOG_REQUEST_DATA cut after ofs: count and id read as 0 -> one LOG_DATA of 0
            data = mavlink.MAVLINK_MSG_ID_LOG_REQUEST_DATA
            sock.sendto(_frame(data, struct.pack("<I", 180), DATA_CRC, 3), remote)
            (d,) = _replies(sock, kinds, want=1)
            assert (d.id, d.ofs, d.count) == (0, 180, 0)
            # cut after count (id 0, targets 0 dropped as trailing zeros): served
            sock.sendto(_frame(data, struct.pack("<II", 0, 200), DATA_CRC, 4), remote)
            got = _replies(sock, kinds, want=3)
            assert [(m.ofs, m.count) for m in got] == [(0, 90), (90, 90), (180, 20)]
            head = b"".join(bytes(m.data[:m.count]) for m in got)
            assert head[:7] == b"ULog\x01\x12\x35"
            # a truncated LOG_REQUEST_LIST (end dropped: 0..0) on the old snapshot: one entry
            sock.sendto(_frame(lst, b"", LIST_CRC, 5), remote)
            assert [(m.id, m.num_logs) for m in _replies(sock, kinds, want=1)] == [(0, 1)]
        finally:
            sock.close()


# -- a real MAVSDK client after a short flight ---------------------------------------------------


async def _flight_and_download(v, out: Path) -> dict:
    from rcac_companion.flight import log_download as ld
    from rcac_companion.flight.connection import connect, parse_connection_url, wait_healthy

    ap = await connect(parse_connection_url(api_url(v)), 20.0)
    doc = {}
    try:
        await wait_healthy(ap, 30.0)
        with pytest.raises(ld.LogDownloadError, match="has no logs"):
            await ld.download_log(ap, out, show_progress=False)
        change = await ld.set_identification_logging(ap)
        doc["change"] = change
        doc["profile_before_reboot"] = v.logger.profile
        await ld.reboot(ap, timeout_s=20.0)
        doc["profile_after_reboot"] = v.logger.profile
        again = await ld.set_identification_logging(ap)
        assert not again.changed and not again.reboot_required
        await ap.action.set_takeoff_altitude(1.5)
        await ap.action.arm()
        await ap.action.takeoff()
        await asyncio.sleep(1.0)
        doc["armed_entries"] = await ld.list_logs(ap)
        await asyncio.sleep(0.5)
        doc["armed_entries_later"] = await ld.list_logs(ap)
        await ap.action.land()

        async def disarmed():
            async for armed in ap.telemetry.subscribe_armed():
                if not armed:
                    return

        await asyncio.wait_for(disarmed(), 60.0)
        doc["entries"] = await ld.list_logs(ap)
        t0 = time.monotonic()
        doc["path"] = await ld.download_log(ap, out, show_progress=False)
        doc["download_s"] = time.monotonic() - t0
        with pytest.raises(ld.LogDownloadError, match="lists no log 7"):
            await ld.download_log(ap, out, 7, show_progress=False)
        await ld.restore_logging(ap, change)
        doc["profile_restored"] = int(v.table["SDLOG_PROFILE"])
        # a stall: the vehicle sends slowly, then the link goes quiet mid-download
        for server in v.log_servers.values():
            server.bytes_per_frame = 10 * 90

        async def cut():  # after the listing and its settling (0.5 s), mid-download
            await asyncio.sleep(1.5)
            for link in v.links.values():
                link.faults = LinkFaults(cut_at_s=v.time_s)

        task = asyncio.create_task(cut())
        with pytest.raises(ld.LogDownloadError, match="stalled at"):
            await ld.download_log(ap, out, name="stalled.ulg", stall_s=1.5, settle_s=0.6,
                                  show_progress=False)
        await task
        assert not (out / "stalled.ulg").exists() and not (out / "stalled.ulg.part").exists()
    finally:
        ap.close()
    return doc


def test_mavsdk_downloads_the_flight_log(tmp_path):
    stats = tmp_path / "stats.json"
    with running_vehicle(speed_factor=4.0, boot_s=0.5, log_dir=tmp_path / "vehicle",
                         stats_path=stats) as v:
        doc = asyncio.run(_flight_and_download(v, tmp_path / "out"))
        on_vehicle = v.logger.files[0]
    import json

    logger_stats = json.loads(stats.read_text())["logger"]
    assert logger_stats["files"] == [str(on_vehicle)] and logger_stats["samples"] > 1000
    change = doc["change"]
    assert (change.before, change.after, change.changed, change.reboot_required) == \
        (1, 25, True, True)
    assert "reboot" in change.describe()
    assert doc["profile_before_reboot"] == 1 and doc["profile_after_reboot"] == 25
    assert doc["profile_restored"] == 1
    (armed,), (later,) = doc["armed_entries"], doc["armed_entries_later"]
    assert armed.id == 0 and 0 < armed.size_bytes < later.size_bytes  # being written
    (entry,) = doc["entries"]
    assert entry.size_bytes == on_vehicle.stat().st_size > later.size_bytes
    path = doc["path"]
    assert path.read_bytes() == on_vehicle.read_bytes()
    speed = entry.size_bytes / doc["download_s"]
    print(f"downloaded {entry.size_bytes} bytes in {doc['download_s']:.2f} s: "
          f"{speed / 1e6:.2f} MB/s")
    assert speed > 2e5
    u = ULog(str(path))
    assert not u.file_corruption and u.initial_parameters["SDLOG_PROFILE"] == 25
    assert not any("groundtruth" in d.name for d in u.data_list)
    data = read_ulog_data(path)
    assert data.motors_source == "actuator_motors" and data.rotor_count == 4
    assert data.torque is not None and data.thrust is not None and data.rates is not None
    assert data.motors.rate_hz == pytest.approx(500.0, rel=0.01)
    assert data.airborne and data.airborne_s() > 1.0
    assert math.isclose(data.duration_s, (u.last_timestamp - u.start_timestamp) / 1e6)


def test_sim_vehicle_log_dir_option(tmp_path, monkeypatch, capsys):
    from rcac_companion.cli import main

    seen = {}
    monkeypatch.setattr("sim.mavlink_vehicle.run_vehicle",
                        lambda config, **kw: seen.setdefault("log_dir", config.log_dir))
    assert main(["sim-vehicle", "--log-dir", str(tmp_path / "logs")]) == 0
    assert seen["log_dir"] == tmp_path / "logs" and (tmp_path / "logs").is_dir()
    (tmp_path / "file").write_text("x")
    assert main(["sim-vehicle", "--log-dir", str(tmp_path / "file" / "sub")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--log-dir" in err[0]


def test_newest_log_is_the_latest_date_then_the_highest_id():
    from rcac_companion.flight.log_download import LogDownloadError, LogEntry, newest

    entries = [LogEntry(0, "2026-12-24T10:00:05Z", 10), LogEntry(1, "2026-12-24T09:59:59Z", 20),
               LogEntry(2, "2026-12-24T10:00:05Z", 30), LogEntry(3, "2026-12-23T23:00:00Z", 5)]
    assert newest(entries).id == 2  # PX4's ids are its directory order, not time order
    assert newest(entries[:2]).id == 0
    with pytest.raises(LogDownloadError, match="no logs"):
        newest([])


PX4_SITL = Path(__file__).resolve().parents[2] / "shared" / "data" / "px4-sitl"


def _tlog(path: Path) -> list:
    from pymavlink import mavutil

    if not path.is_file():
        pytest.skip(f"recorded PX4 session not present ({path})")
    log = mavutil.mavlink_connection(str(path), dialect="development")
    out = []
    while (m := log.recv_match()) is not None:
        out.append(m)
    return out


def test_recorded_log_request_gets_the_answer_real_px4_gave(tmp_path):
    """The client's LOG_REQUEST_LIST of the real PX4 v1.15.2 SITL session, byte for byte, to a
    vehicle logging from boot as that SITL did (SDLOG_MODE 1): one LOG_ENTRY, id 0, num_logs 1,
    last_log_num 0, the log being written with its size so far, the file's time as time_utc."""
    rec = PX4_SITL / "offboard-attitude"
    request = [m for m in _tlog(rec / "session.app_to_px4.tlog")
               if m.get_type() == "LOG_REQUEST_LIST"][0]
    (real,) = [m for m in _tlog(rec / "session.px4_to_app.tlog")
               if m.get_type() == "LOG_ENTRY"][:1]
    with running_vehicle(parameters={"SDLOG_MODE": 1}, boot_s=0.3,
                         log_dir=tmp_path / "logs") as v:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        sock.bind(("127.0.0.1", 0))
        try:
            time.sleep(1.2)
            sock.sendto(request.get_msgbuf(), ("127.0.0.1", v.config.ports["api"][0]))
            (ours,) = _replies(sock, ("LOG_ENTRY",), want=1)
        finally:
            sock.close()
        size_now = v.logger.path.stat().st_size
    assert (request.start, request.end) == (0, 0xFFFF)
    assert (ours.id, ours.num_logs, ours.last_log_num) == \
        (real.id, real.num_logs, real.last_log_num) == (0, 1, 0)
    assert 0 < ours.size <= size_now
    assert abs(ours.time_utc - time.time()) < 5.0


@pytest.mark.parametrize("profile", [1 | 8 | 16, 1])
def test_identify_fits_the_vehicle_from_its_own_log(tmp_path, profile):
    """identify on the vehicle's own ULog of a take-off, hover and landing (the log only; the
    mass given): at full rate it finds the x500's thrust coefficient, roll/pitch inertia
    and motor lag; with the default profile (motors at 10 Hz, torque at 50 Hz) the fit is
    refused as poor, which is why ``fly identify`` sets SDLOG_PROFILE."""
    from rcac_companion.identification.data import IdentificationError
    from rcac_companion.identification.identify import identify

    v = _vehicle(tmp_path, {"SDLOG_PROFILE": profile})
    try:
        _fly(v, 20.0, land_at=(12.0,))
        path = v.logger.files[0]
    finally:
        v.close()
    if profile == 1:
        with pytest.raises(IdentificationError, match="the fit is poor"):
            identify([path], mass_kg=X500.mass_kg)
        return
    result = identify([path], mass_kg=X500.mass_kg)
    got, r = result.profile, X500.rotors
    assert got.rotors.thrust_coefficient == pytest.approx(r.thrust_coefficient, rel=0.03)
    for i in (0, 1):
        assert got.inertia_kg_m2[i] == pytest.approx(X500.inertia_kg_m2[i], rel=0.05)
    tau = got.rotors.time_constant_up_s
    assert r.time_constant_up_s <= tau <= r.time_constant_down_s  # one lag for both ways
    assert got.px4_airframe["MPC_THR_HOVER"] == pytest.approx(0.6, abs=0.03)


def test_a_destroyed_plugin_keeps_its_one_shot_callbacks_alive():
    """MAVSDK may call a cancelled download's callback after its plugin is destroyed. The
    binding frees it at destroy (the worker's segfault above, once in about 16 stalled
    downloads); destroy_plugin keeps it, through the asyncio wrapper too."""
    import gc
    import weakref

    from rcac_companion.flight.connection import destroy_plugin

    class Callback:  # stands for a ctypes CFUNCTYPE trampoline
        pass

    class Plugin:  # the binding's: destroy() releases the callbacks
        def __init__(self):
            self._callbacks = [Callback()]
            self.destroyed = False

        def destroy(self):
            self.destroyed = True
            self._callbacks.clear()

    class Wrapper:  # mavsdk.asyncio's: the plugin in _plugin
        def __init__(self):
            self._plugin = Plugin()

        def destroy(self):
            self._plugin.destroy()

    for plugin in (Plugin(), Wrapper()):
        inner = getattr(plugin, "_plugin", plugin)
        alive = weakref.ref(inner._callbacks[0])
        destroy_plugin(plugin)
        gc.collect()
        assert inner.destroyed and alive() is not None
