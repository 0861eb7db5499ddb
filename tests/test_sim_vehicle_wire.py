"""The simulated vehicle on the wire: a plain pymavlink ground station, and the client side of
the recorded real PX4 v1.15.2 session replayed against it (../shared/data/px4-sitl/)."""

from __future__ import annotations

import math
import socket
import time
from collections import Counter
from pathlib import Path

import pytest
from pymavlink import mavutil

from sim.mavlink_parameters import decode_int32
from sim.pacing import PacingPolicy
from sim_helpers import running_vehicle

PX4_SITL = Path(__file__).resolve().parents[2] / "shared" / "data" / "px4-sitl"


def gcs(vehicle):
    port = vehicle.config.ports["gcs"][1]
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                      source_component=190, dialect="development")
    return conn


def wait_for(conn, kind, timeout=5.0, cond=lambda m: True):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        m = conn.recv_match(type=kind, blocking=True, timeout=0.2)
        if m is not None and cond(m):
            return m
    raise AssertionError(f"no {kind} within {timeout} s")


def test_pymavlink_ground_station_lists_sets_arms_disarms():
    with running_vehicle(speed_factor=2.0, boot_s=0.5) as v:
        conn = gcs(v)
        hb = wait_for(conn, "HEARTBEAT")
        assert hb.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4 and hb.get_srcSystem() == 1
        assert hb.base_mode & mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        conn.mav.heartbeat_send(mavutil.mavlink.MAV_TYPE_GCS, mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                                0, 0, 0)
        # the whole list, re-requesting by index what did not arrive
        conn.mav.param_request_list_send(1, 1)
        got, count, end = {}, None, time.monotonic() + 10.0
        while time.monotonic() < end and (count is None or len(got) < count):
            m = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.3)
            if m is None and count is not None:
                for i in set(range(count)) - {g[1] for g in got.values()}:
                    conn.mav.param_request_read_send(1, 1, b"", i)
                continue
            if m is not None and m.param_id != "_HASH_CHECK":
                count = m.param_count
                got[m.param_id] = (m.param_value, m.param_index, m.param_type)
        assert count == len(v.table) and len(got) == count
        assert got["MPC_XY_P"][0] == pytest.approx(0.95)
        assert decode_int32(got["SYS_AUTOSTART"][0]) == 4001  # INT32 byte-wise, as PX4
        # change one
        conn.mav.param_set_send(1, 1, b"MPC_XY_P", 0.85, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
        echo = wait_for(conn, "PARAM_VALUE", cond=lambda m: m.param_id == "MPC_XY_P")
        assert echo.param_value == pytest.approx(0.85) and v.table["MPC_XY_P"] == pytest.approx(
            0.85)
        # arm and disarm
        wait_for(conn, "SYS_STATUS", cond=lambda m: m.onboard_control_sensors_health
                 & 0x10000000, timeout=10)
        conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                   1, 0, 0, 0, 0, 0, 0)
        ack = wait_for(conn, "COMMAND_ACK", cond=lambda m: m.command == 400)
        assert ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
        wait_for(conn, "HEARTBEAT", cond=lambda m: m.base_mode & 128)
        conn.mav.command_long_send(1, 1, mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                   0, 0, 0, 0, 0, 0, 0)
        ack = wait_for(conn, "COMMAND_ACK", cond=lambda m: m.command == 400)
        assert ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
        wait_for(conn, "HEARTBEAT", cond=lambda m: not m.base_mode & 128)
        # COMMAND_INT as COMMAND_LONG: a mode change to Position, acknowledged
        conn.mav.command_int_send(1, 1, 0, mavutil.mavlink.MAV_CMD_DO_SET_MODE, 0, 0, 1, 3, 0,
                                  0, 0, 0, 0)
        ack = wait_for(conn, "COMMAND_ACK", cond=lambda m: m.command == 176)
        assert ack.result == mavutil.mavlink.MAV_RESULT_ACCEPTED
        wait_for(conn, "HEARTBEAT", cond=lambda m: m.custom_mode == 3 << 16)
        # an unknown command: UNSUPPORTED; MAVFTP: a NAK
        conn.mav.command_long_send(1, 1, 31000, 0, 0, 0, 0, 0, 0, 0, 0)
        assert wait_for(conn, "COMMAND_ACK", cond=lambda m: m.command == 31000).result == 3
        payload = [0] * 251
        payload[3] = 4  # OpenFileRO
        conn.mav.file_transfer_protocol_send(0, 1, 1, payload)
        nak = wait_for(conn, "FILE_TRANSFER_PROTOCOL")
        assert nak.payload[3] == 129 and nak.payload[5] == 4 and nak.payload[12] == 10
        conn.close()
        assert v.stats["handler_errors"] == 0


# ---------------------------------------------------------------- the recorded session
def read_tlog(name):
    path = PX4_SITL / name
    if not path.is_file():
        pytest.skip(f"recorded PX4 session not present ({path}); the shared data is beside "
                    "the project checkout only on the developers' machines")
    log = mavutil.mavlink_connection(str(path), dialect="development")
    out = []
    while (m := log.recv_match()) is not None:
        out.append(m)
    return out


# not sent by the simulator (documented in sim/px4_telemetry.py), or PX4's own gimbal requests
NOT_SIMULATED = {"OPEN_DRONE_ID_LOCATION", "OPEN_DRONE_ID_SYSTEM", "DISTANCE_SENSOR",
                 "POSITION_TARGET_GLOBAL_INT", "COMMAND_LONG", "BAD_DATA"}
# The answers are parsed after the replay: with the parsing inside the replay loop the sends
# fell up to 0.17 s of wall time behind their schedule at 10x on an idle machine (0.36 s at
# 5x in CI), so the vehicle saw the commands in another order relative to its heartbeats, or
# the offboard setpoints fall silent. Since then at most 0.08 s behind at 10x, once, at the
# start; 10x passed 3 of 3 with one CPU burner and 3 of 3 with two (issue 16: 35 -> 22 s).
SPEED = 10.0


def replay_client_bytes(client, speed: float) -> tuple[list, float]:
    """Send the recorded client's own bytes to a fresh simulated vehicle on the recorded
    schedule at ``speed`` x; returns the vehicle's answers as (vehicle-time s, message) and
    the worst lateness of a send behind its schedule [s of wall time]."""
    t0 = client[0]._timestamp
    # the recorded vehicle stood at local NED (-0.55, -0.32, 0.50): so does ours. The replay
    # is open-loop on wall time: the vehicle keeps its schedule (frames raced back after a
    # hiccup, up to MAX_LAG_S) and never lowers its speed factor, which a client on the
    # vehicle's clock would follow and this one cannot
    with running_vehicle(speed_factor=speed, boot_s=0.0, start_ned_m=(-0.55, -0.32, 0.50),
                         pacing=PacingPolicy(adapt=False, catch_up_s=math.inf)) as v:
        local_port, remote_port = v.config.ports["api"]
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", remote_port))  # where MAVSDK listened (udpin)
        sock.setblocking(False)
        received = []  # (vehicle time [s], datagram): parsed after the replay, so that
        worst_late_s = 0.0  # pymavlink's parser (Python) does not hold the schedule back
        start = time.monotonic()

        def drain():
            while True:
                try:
                    data, _ = sock.recvfrom(65536)
                except BlockingIOError:
                    return
                received.append(((time.monotonic() - start) * speed, data))

        for m in client:  # the recorded client's own bytes, on the recorded schedule
            due = start + (m._timestamp - t0) / speed
            while time.monotonic() < due:
                drain()
                time.sleep(0.0005)
            worst_late_s = max(worst_late_s, time.monotonic() - due)
            sock.sendto(m.get_msgbuf(), ("127.0.0.1", local_port))
        end = time.monotonic() + 3.0
        while time.monotonic() < end:
            drain()
            time.sleep(0.002)
        sock.close()
        assert v.stats["handler_errors"] == 0
    parser = mavutil.mavlink.MAVLink(None)
    parser.robust_parsing = True
    answers = [(t, m) for t, data in received for m in parser.parse_buffer(data) or []]
    return answers, worst_late_s


@pytest.mark.slow
def test_recorded_mavsdk_session_gets_the_answers_real_px4_gave():
    client = read_tlog("session_mavsdk_offboard.mavsdk_to_px4.tlog")
    px4 = read_tlog("session_mavsdk_offboard.px4_to_mavsdk.tlog")
    t0 = client[0]._timestamp
    answers, late_s = replay_client_bytes(client, SPEED)
    ours = [m for _, m in answers]
    # 1. the same message types (what the simulator leaves out is listed and documented)
    theirs = {m.get_type() for m in px4} - NOT_SIMULATED
    theirs = {t for t in theirs if not t.startswith("UNKNOWN")}
    assert theirs <= {m.get_type() for m in ours}
    # 2. every command acknowledged as PX4 acknowledged it
    def acks(msgs):
        return [(m.command, m.result) for m in msgs if m.get_type() == "COMMAND_ACK"]

    px4_acks, our_acks = acks(px4), acks(ours)
    assert Counter(px4_acks) == Counter(our_acks)
    # 3. parameter echoes: same names, values and types (indices are our table's)
    def echoes(msgs):
        return sorted({(m.param_id, round(m.param_value, 6), m.param_type) for m in msgs
                       if m.get_type() == "PARAM_VALUE"})

    assert echoes(px4) == echoes(ours)
    # 4. the modes the session went through, in order
    def modes(msgs):
        seq = []
        for m in msgs:
            if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1:
                key = (m.custom_mode, bool(m.base_mode & 128))
                if not seq or seq[-1] != key:
                    seq.append(key)
        return seq

    assert [k for k in modes(px4) if k[0] != 0] == modes(ours), (
        f"worst send {late_s:.3f} s behind the recorded schedule at {SPEED:g}x")
    # 5. rates within 2x on the ground after MAVSDK's requests, and in offboard
    def rates(msgs, times, a, b):
        c = Counter(m.get_type() for m, t in zip(msgs, times) if a <= t < b)
        return {k: n / (b - a) for k, n in c.items()}

    px4_t = [m._timestamp - t0 for m in px4]
    ours_t = [t for t, _ in answers]
    for a, b in ((2.0, 20.0), (60.0, 110.0)):
        r_px4, r_ours = rates(px4, px4_t, a, b), rates(ours, ours_t, a, b)
        for kind, rate in r_px4.items():
            if kind in NOT_SIMULATED or kind.startswith("UNKNOWN") or rate < 0.2:
                continue
            assert 0.5 <= r_ours.get(kind, 0.0) / rate <= 2.0, (kind, a, b, rate, r_ours.get(kind))
