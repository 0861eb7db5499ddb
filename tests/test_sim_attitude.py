"""Offboard attitude and body-rate setpoints and the identification stream rates of the
simulated vehicle, against real PX4 v1.15.2 SITL (SIH quadx) answering the same client
(``../shared/data/px4-sitl/offboard-attitude/``: README, events, tlogs).

The flight here is that session's, sent the same way (a pymavlink client on the API link,
system 245, heartbeats at 1 Hz): the five SET_MESSAGE_INTERVAL requests, REQUEST_MESSAGE
375, arm, take-off, SET_ATTITUDE_TARGET (type mask 7) at 50 Hz for 2 s before the switch to
Offboard, doublets of +-5 deg in roll and pitch (1 s each, level 2 s between), thrust 0.56
and 0.44 for 1 s each, then the stream stopped for 1.5 s. The vehicle is the sih-quadx
profile in the px4-gps environment (PX4's own estimator and filter as measured on SITL),
with PX4's default gains: the attitude response is the model's, not fitted to the session.
"""

from __future__ import annotations

import math
import os
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from sim.environment import ENVIRONMENTS
from sim.px4_autopilot import MODE_ATTITUDE, MODE_POSITION, MODE_RATES
from sim.px4_commander import Mode
from sim.px4_parameters import px4_defaults
from sim.vehicle_model import Setpoint, VehicleModel
from sim.vehicles import get_vehicle
from sim_helpers import running_vehicle

SESSION = (Path(__file__).resolve().parents[2] / "shared" / "data" / "px4-sitl"
           / "offboard-attitude")
SIH = get_vehicle("sih-quadx")
SPEED = 3.0

# Real PX4's answers (session.px4_to_app.tlog; test_real_session_figures recomputes them):
# per doublet: peak of the + second, trough of the - second, the mean of the last half second
# of each, when the + step first reached 4.5 deg [s after the step's first setpoint, on the
# client's clock] (the time of the peak is left out: the top is flat, roll and pitch put it
# at 0.35 and 0.40 s) (ATTITUDE, the estimate; deg)
REAL_DOUBLETS = {
    "roll": dict(peak=5.411, trough=-6.043, hold_pos=4.877, hold_neg=-5.010, rise_s=0.255),
    "pitch": dict(peak=5.532, trough=-6.299, hold_pos=4.895, hold_neg=-4.985, rise_s=0.264),
}
# thrust 0.56 for 1 s: vertical velocity [m/s, NED] in its last quarter second minus before
REAL_THRUST_DV = -0.717
REAL_OFFBOARD_LOSS_S = 1.10  # last setpoint to "Failsafe activated"
REAL_RATES_HZ = {"SERVO_OUTPUT_RAW": 98.8, "ACTUATOR_OUTPUT_STATUS": 98.8,
                 "HIGHRES_IMU": 123.5, "ATTITUDE": 238.0, "ATTITUDE_TARGET": 43.7}
RATE_REQUESTS = ((36, 10000), (375, 10000), (105, 5000), (30, 4000), (83, 20000))


def quat(roll, pitch, yaw):
    """(w, x, y, z) of 3-2-1 Euler angles [rad], as MAVSDK's set_attitude makes it."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy]


class Client:
    """The session's pymavlink client, paced on the vehicle's clock."""

    def __init__(self, vehicle):
        os.environ.setdefault("MAVLINK20", "1")
        self.v = vehicle
        self.conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{vehicle.config.ports['api'][1]}", source_system=245,
            source_component=190, dialect="development")
        self.msgs: list = []
        self.last_hb = -1.0
        self.sent: list[float] = []

    def pump(self):
        while (m := self.conn.recv_match(blocking=False)) is not None:
            self.msgs.append((self.v.time_s, m))

    def wait(self, dt, q=None, thrust=0.5, mask=7, rates=(0.0, 0.0, 0.0)):
        """For ``dt`` s of vehicle time: heartbeats at 1 Hz, setpoints at 50 Hz if given."""
        end = self.v.time_s + dt
        nxt = self.v.time_s
        while self.v.time_s < end:
            now = self.v.time_s
            if now - self.last_hb >= 1.0:
                self.conn.mav.heartbeat_send(6, 8, 0, 0, 0)  # a ground station
                self.last_hb = now
            if (q is not None or mask & 0x80) and now >= nxt:
                self.conn.mav.set_attitude_target_send(0, 1, 1, mask, q or [1, 0, 0, 0],
                                                       *rates, thrust)
                self.sent.append(now)
                nxt += 0.02
            self.pump()
            time.sleep(0.001)

    def command(self, cmd, *p):
        p = list(p) + [0.0] * (7 - len(p))
        self.conn.mav.command_long_send(1, 1, cmd, 0, *p)

    def of(self, kind):
        return [(t, m) for t, m in self.msgs if m.get_type() == kind]


# the session's tests on one worker: xdist's loadgroup would fly it once per worker
SESSION_GROUP = pytest.mark.xdist_group("sim_attitude_session")


@pytest.fixture(scope="module")
def session():
    with running_vehicle(vehicle=SIH, environment=ENVIRONMENTS["px4-gps"], speed_factor=SPEED,
                         boot_s=1.0, start_ned_m=(-0.55, -0.32, 0.50)) as v:
        c = Client(v)
        marks = {}
        c.wait(1.0)
        for msgid, us in RATE_REQUESTS:
            c.command(511, msgid, us)
        c.command(512, 375)
        c.wait(0.5)
        c.command(400, 1)
        c.wait(0.5)
        c.command(22, -1, 0, 0, math.nan, math.nan, math.nan, math.nan)
        c.wait(8.0)  # take-off to 2.5 m, hold
        yaw = v.telemetry._attitude()[2]
        level = quat(0.0, 0.0, yaw)
        marks["stream"] = v.time_s
        c.wait(2.0, level)
        marks["mode_before"] = v.commander.s.mode
        c.command(176, 1, 6)
        five = math.radians(5.0)
        steps = (("level", level, 0.5, 2), ("roll+", quat(five, 0, yaw), 0.5, 1),
                 ("roll-", quat(-five, 0, yaw), 0.5, 1), ("level2", level, 0.5, 2),
                 ("pitch+", quat(0, five, yaw), 0.5, 1), ("pitch-", quat(0, -five, yaw), 0.5, 1),
                 ("level3", level, 0.5, 2), ("thrust+", level, 0.56, 1),
                 ("thrust-", level, 0.44, 1), ("level4", level, 0.5, 2))
        for name, q, thrust, dur in steps:
            marks[name] = v.time_s
            c.wait(dur, q, thrust)
            if name == "level":
                marks["mode_offboard"] = v.commander.s.mode
        marks["stop"] = c.sent[-1]
        c.wait(1.5)
        marks["mode_after_loss"] = v.commander.s.mode
        # body rates (MAVSDK's set_attitude_rate: mask 128): back to Offboard, then a roll
        # rate of 0.5 rad/s for 0.2 s and zero again: without the attitude loop the vehicle
        # stays rolled
        c.wait(1.0, mask=0x80)
        c.command(176, 1, 6)
        c.wait(1.0, mask=0x80)
        marks["rates_mode"] = v.commander.s.mode
        marks["rate+"] = v.time_s
        c.wait(0.2, mask=0x80, rates=(0.5, 0.0, 0.0))
        marks["rate0"] = v.time_s
        c.wait(0.6, mask=0x80)
        marks["end"] = v.time_s
        marks["cascade_mode"] = v.model.setpoint_mode
        c.command(176, 1, 4, 3)
        c.wait(0.5)
        yield c, marks


def attitude(c):
    return np.array([(m.time_boot_ms * 1e-3, m.roll, m.pitch) for _, m in c.of("ATTITUDE")])


def doublet_figures(att, t0, col):
    """REAL_DOUBLETS' figures of a doublet whose + step starts at ``t0`` [s], on the angle
    averaged over 20 ms (so that a peak is the motion's, not the largest sample of the
    estimate's noise: the model's ATTITUDE is the truth plus white noise, PX4's the EKF's)."""
    tt = att[:, 0] - t0
    deg = np.degrees(att[:, col])
    width = max(1, int(round(0.02 / np.median(np.diff(att[:, 0])))))
    deg = np.convolve(deg, np.ones(width) / width, mode="same")
    pos, neg = (tt >= 0) & (tt < 1), (tt >= 1) & (tt < 2)
    x, ts = deg[pos], tt[pos]
    return dict(peak=x.max(), trough=deg[neg].min(), hold_pos=x[ts >= 0.5].mean(),
                hold_neg=deg[neg][tt[neg] >= 1.5].mean(), rise_s=ts[np.argmax(x > 4.5)])


@SESSION_GROUP
def test_identification_stream_rates_as_real_px4(session):
    """The requests are accepted, REQUEST_MESSAGE 375 denied, as PX4 answered. Rates over
    the attitude part of the flight: 100 Hz streams at 100 (PX4 98.8); HIGHRES_IMU from the
    250-Hz IMU at 125 for 200 asked (PX4 123.5, same rule); ATTITUDE at 250 (PX4 238: its
    loop jitter drops ~5 %, ours has none); ATTITUDE_TARGET at 50 (PX4 43.7: it sends only
    on a new attitude setpoint, the client's 50 Hz jittered). Tolerance 3 %, the count over
    the window's ends."""
    c, marks = session
    acks = [(m.command, m.result) for _, m in c.of("COMMAND_ACK") if m.command in (511, 512)]
    assert acks == [(511, 0)] * 5 + [(512, 2)]
    a, b = marks["level"], marks["stop"]
    counts = Counter(m.get_type() for t, m in c.msgs if a <= t < b)
    got = {k: counts[k] / (b - a) for k in REAL_RATES_HZ}
    expected = {"SERVO_OUTPUT_RAW": 100.0, "ACTUATOR_OUTPUT_STATUS": 100.0,
                "HIGHRES_IMU": 125.0, "ATTITUDE": 250.0, "ATTITUDE_TARGET": 50.0}
    for k, hz in expected.items():
        assert got[k] == pytest.approx(hz, rel=0.03), (k, got[k])
        assert got[k] >= 0.97 * REAL_RATES_HZ[k]  # never slower than real PX4
    assert got["HIGHRES_IMU"] == pytest.approx(REAL_RATES_HZ["HIGHRES_IMU"], rel=0.03)


@SESSION_GROUP
def test_imu_and_actuator_messages_carry_what_px4_fills_them_with(session):
    """HIGHRES_IMU: the raw gyro (noisy, unfiltered: it jitters from sample to sample more
    than ATTITUDE's filtered rates) and the specific force (about -g on z in a hover);
    ACTUATOR_OUTPUT_STATUS: 16 outputs, the motors' PWM, 900 on the others, 16 zeros."""
    c, marks = session
    a, b = marks["level"] + 0.5, marks["roll+"]
    imu = np.array([(m.time_usec, m.xgyro, m.ygyro, m.zgyro, m.xacc, m.yacc, m.zacc)
                    for t, m in c.of("HIGHRES_IMU") if a <= t < b])
    assert np.all(np.diff(imu[:, 0]) >= 4000)  # sample times of a 250-Hz IMU, every other
    assert imu[:, 6].mean() == pytest.approx(-9.81, abs=0.3)
    att = np.array([(m.rollspeed, m.pitchspeed) for t, m in c.of("ATTITUDE") if a <= t < b])
    assert np.diff(imu[:, 1]).std() > 1.5 * np.diff(att[:, 0]).std()
    out = [m for t, m in c.of("ACTUATOR_OUTPUT_STATUS") if a <= t < b]
    assert all(m.active == 16 for m in out)
    act = np.array([m.actuator for m in out])
    assert np.all((act[:, :4] > 1300) & (act[:, :4] < 1700))  # hovering near 0.49
    assert np.all(act[:, 4:16] == 900.0) and np.all(act[:, 16:] == 0.0)
    servo = [m for t, m in c.of("SERVO_OUTPUT_RAW") if a <= t < b]
    assert all(m.servo5_raw == 900 and m.servo16_raw == 900 for m in servo)


@SESSION_GROUP
def test_offboard_attitude_entry_and_the_doublets_answer_as_real_px4(session):
    """Offboard is entered with the stream running (Hold before), and the attitude follows
    the setpoints as real PX4's did. Tolerances: peaks, troughs and holds within 0.5 deg
    (10 % of the 5-deg step; the estimate's noise alone moves a peak by ~0.2 deg, and the
    model is not SIH: its rate loop runs at 500 Hz, SIH's at 250); the rise within 0.06 s
    (3 frames of the 50-Hz setpoint stream; real PX4 took 13 ms from
    the client to its attitude setpoint)."""
    c, marks = session
    assert marks["mode_before"] is Mode.HOLD and marks["mode_offboard"] is Mode.OFFBOARD
    att = attitude(c)
    for axis, col in (("roll", 1), ("pitch", 2)):
        got = doublet_figures(att, marks[f"{axis}+"], col)
        real = REAL_DOUBLETS[axis]
        print(axis, {k: round(float(v), 3) for k, v in got.items()})
        for k in ("peak", "trough", "hold_pos", "hold_neg"):
            assert got[k] == pytest.approx(real[k], abs=0.5), (axis, k, got[k])
        assert got["rise_s"] == pytest.approx(real["rise_s"], abs=0.06), (axis, got)
        # the other axis stays level meanwhile
        other = 2 if col == 1 else 1
        sel = (att[:, 0] >= marks[f"{axis}+"]) & (att[:, 0] < marks[f"{axis}+"] + 2.0)
        assert np.abs(np.degrees(att[sel, other])).max() < 1.5


@SESSION_GROUP
def test_offboard_thrust_is_the_collective_thrust(session):
    """Thrust 0.56 for 1 s (0.07 above hover, no altitude loop): the vertical speed grows as
    real PX4's did, -0.72 m/s after 1 s; within 0.15 m/s (the real vehicle hovered at 0.503
    by this measure, the profile at 0.490). ATTITUDE_TARGET reports the setpoint tracked:
    the quaternion sent, the thrust sent, the attitude loop's rate setpoint."""
    c, marks = session
    lp = np.array([(m.time_boot_ms * 1e-3, m.vz) for _, m in c.of("LOCAL_POSITION_NED")])
    t0 = marks["thrust+"]
    before = lp[(lp[:, 0] >= t0 - 0.5) & (lp[:, 0] < t0), 1].mean()
    after = lp[(lp[:, 0] >= t0 + 0.75) & (lp[:, 0] < t0 + 1.0), 1].mean()
    print("thrust dv", after - before)
    assert after - before == pytest.approx(REAL_THRUST_DV, abs=0.15)
    tgt = [m for t, m in c.of("ATTITUDE_TARGET") if marks["roll+"] + 0.1 <= t
           < marks["roll+"] + 0.3]
    q = quat(math.radians(5.0), 0.0, 0.0)
    for m in tgt:
        assert m.type_mask == 0 and m.thrust == pytest.approx(0.5)
        assert math.degrees(2.0 * math.atan2(m.q[1], m.q[0])) == pytest.approx(5.0, abs=0.01)
        assert abs(m.q[2]) < 1e-3 and q[0] == pytest.approx(m.q[0], abs=1e-3)
    assert max(m.body_roll_rate for m in tgt) > 0.3  # real PX4: 0.58 rad/s after the step
    thr = [m.thrust for t, m in c.of("ATTITUDE_TARGET") if t0 + 0.1 <= t < t0 + 0.9]
    assert thr and all(x == pytest.approx(0.56) for x in thr)


@SESSION_GROUP
def test_offboard_loss_applies_to_the_attitude_stream(session):
    """The stream stopped: PX4 said "Failsafe activated" 1.10 s after the last setpoint
    (COM_OF_LOSS_T 1 s) and held position. Here the loss timeout is at least 0.3 wall
    seconds (:mod:`sim.mavlink_vehicle`), 0.9 s of vehicle time at this speed: PX4's 1 s."""
    c, marks = session
    texts = [t for t, m in c.of("STATUSTEXT") if m.text.startswith("Failsafe activated")]
    assert texts, "no failsafe"
    print("loss", texts[0] - marks["stop"])
    assert texts[0] - marks["stop"] == pytest.approx(REAL_OFFBOARD_LOSS_S, abs=0.15)
    assert marks["mode_after_loss"] is Mode.POSITION


@SESSION_GROUP
def test_offboard_body_rates_bypass_the_attitude_loop(session):
    """SET_ATTITUDE_TARGET with mask 128 (MAVSDK's set_attitude_rate): 0.5 rad/s of roll
    rate for 0.2 s rolls the vehicle 0.1 rad, and at zero rate it stays rolled (an attitude
    loop would bring it back level within 0.5 s); ATTITUDE_TARGET says rates (attitude
    ignored) and the rate asked."""
    c, marks = session
    assert marks["rates_mode"] is Mode.OFFBOARD and marks["cascade_mode"] == MODE_RATES
    att = attitude(c)
    t1 = marks["rate0"]
    before = att[(att[:, 0] >= marks["rate+"] - 0.3) & (att[:, 0] < marks["rate+"]), 1].mean()
    rolled = att[(att[:, 0] >= t1 + 0.2) & (att[:, 0] < marks["end"]), 1]
    assert rolled.mean() - before == pytest.approx(0.1, abs=0.03)
    assert np.ptp(rolled) < 0.03
    tgt = [m for t, m in c.of("ATTITUDE_TARGET") if marks["rate+"] + 0.05 <= t < t1]
    assert tgt and all(m.type_mask == 0x80 and m.body_roll_rate == pytest.approx(0.5)
                       for m in tgt)


def test_real_session_figures():
    """The REAL_* constants above are what the recorded session says."""
    tlog = SESSION / "session.px4_to_app.tlog"
    if not tlog.is_file():
        pytest.skip(f"recorded PX4 session not present ({tlog}); the shared data is beside "
                    "the project checkout only on the developers' machines")
    log = mavutil.mavlink_connection(str(tlog), dialect="development")
    att, lp, counts = [], [], Counter()
    while (m := log.recv_match()) is not None:
        kind = m.get_type()
        counts[kind] += 1
        if kind == "ATTITUDE":
            att.append((m._timestamp, m.roll, m.pitch))
        elif kind == "LOCAL_POSITION_NED":
            lp.append((m._timestamp, m.vz))
    att, lp = np.array(att), np.array(lp)
    events = {}
    for line in (SESSION / "session.events.txt").read_text().splitlines():
        t, _, what = line.partition(" ")
        events.setdefault(what, float(t))
    for axis, col in (("roll", 1), ("pitch", 2)):
        got = doublet_figures(att, events[f"{axis} +5 deg 1 s"], col)
        for k, v in REAL_DOUBLETS[axis].items():
            assert got[k] == pytest.approx(v, abs=0.001), k
    t0 = events["thrust 0.56 1 s"]
    dv = (lp[(lp[:, 0] >= t0 + 0.75) & (lp[:, 0] < t0 + 1.0), 1].mean()
          - lp[(lp[:, 0] >= t0 - 0.5) & (lp[:, 0] < t0), 1].mean())
    assert dv == pytest.approx(REAL_THRUST_DV, abs=0.001)
    stop = events["stop streaming 1.5 s (offboard loss)"]
    failsafe = min(float(line.split()[0]) for line in
                   (SESSION / "session.events.txt").read_text().splitlines()
                   if "Failsafe activated" in line)
    assert failsafe - stop == pytest.approx(REAL_OFFBOARD_LOSS_S, abs=0.01)


# ---------------------------------------------------------------- the cascade's modes
def _hovering(seed=4):
    m = VehicleModel(SIH, seed=seed, start_ned_m=(0.0, 0.0, 0.0))
    m.set_parameters(px4_defaults(SIH.px4_airframe))
    m.set_active(True)
    m.set_setpoint(Setpoint((0.0, 0.0, -2.0)))
    for _ in range(400):
        m.advance_frame()
    return m


def _roll_deg(m):
    w, x, y, z = m.truth[6:10]
    return math.degrees(math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)))


def test_attitude_setpoint_bypasses_the_position_loops():
    """Hovering at a position, then a 5-deg roll attitude at hover thrust: the vehicle holds
    5 deg and drifts east (a position loop would level it and come back)."""
    m = _hovering()
    assert m.setpoint_mode == MODE_POSITION
    m.set_setpoint(Setpoint((0.0, 0.0, -2.0), attitude_q=tuple(quat(math.radians(5), 0, 0)),
                            thrust=0.49))
    assert m.setpoint_mode == MODE_ATTITUDE
    for _ in range(150):
        m.advance_frame()
    assert _roll_deg(m) == pytest.approx(5.0, abs=0.3)
    assert m.truth[4] > 0.4  # east velocity [m/s]: nobody holds the position
    np.testing.assert_allclose(m.attitude_setpoint, quat(math.radians(5), 0, 0), atol=1e-12)
    assert m.thrust_setpoint == 0.49
    # back to position control: levels and returns
    m.set_setpoint(Setpoint((0.0, 0.0, -2.0)))
    for _ in range(600):
        m.advance_frame()
    assert abs(_roll_deg(m)) < 1.0 and np.abs(m.truth[0:3] - (0, 0, -2)).max() < 0.15


def test_rate_setpoint_bypasses_the_attitude_loop():
    """0.5 rad/s of roll rate for 0.2 s, then zero: rolled by 0.1 rad, and it stays."""
    m = _hovering()
    start = _roll_deg(m)
    m.set_setpoint(Setpoint((0.0, 0.0, -2.0), body_rates_rad_s=(0.5, 0.0, 0.0), thrust=0.49))
    for _ in range(20):
        m.advance_frame()
    m.set_setpoint(Setpoint((0.0, 0.0, -2.0), body_rates_rad_s=(0.0, 0.0, 0.0), thrust=0.49))
    np.testing.assert_array_equal(m.rate_setpoint, (0.5, 0.0, 0.0))
    for _ in range(10):
        m.advance_frame()
    rolled = _roll_deg(m)
    assert rolled - start == pytest.approx(math.degrees(0.1), abs=1.0)
    for _ in range(50):
        m.advance_frame()
    assert _roll_deg(m) == pytest.approx(rolled, abs=0.5)  # no attitude loop to level it


# ---------------------------------------------------------------- through MAVSDK
def test_mavsdk_set_attitude_and_set_attitude_rate_fly_the_simulated_vehicle():
    """MAVSDK's own Offboard.set_attitude (mask 7) and set_attitude_rate (mask 128), as a
    ``fly identify`` sends them, over UDP: Offboard starts on the attitude stream, a 5-deg
    roll is held, a roll rate turns the vehicle, and Hold takes it back."""
    import asyncio

    from mavsdk.plugins.offboard import Attitude, AttitudeRate

    from rcac_companion.flight.connection import connect, parse_connection_url, wait_healthy
    from sim_helpers import api_url

    async def until(v, t):
        while v.time_s < t:
            await asyncio.sleep(0.005)

    async def flight(v):
        ap = await connect(parse_connection_url(api_url(v)), 20.0)
        out = {}
        try:
            await wait_healthy(ap, 30.0)
            await ap.action.arm()
            await ap.action.takeoff()
            await until(v, v.time_s + 8.0)
            yaw = math.degrees(v.telemetry._attitude()[2])
            ap.offboard.set_attitude(Attitude(0.0, 0.0, yaw, 0.5))
            await until(v, v.time_s + 0.5)
            await asyncio.to_thread(ap.offboard.start)
            out["mode"] = v.commander.s.mode
            ap.offboard.set_attitude(Attitude(5.0, 0.0, yaw, 0.49))
            await until(v, v.time_s + 1.5)
            out["roll_deg"] = math.degrees(v.telemetry._attitude()[0])
            out["attitude_mode"] = v.model.setpoint_mode
            ap.offboard.set_attitude_rate(AttitudeRate(0.0, 0.0, 20.0, 0.49))
            yaw0 = v.telemetry._attitude()[2]
            await until(v, v.time_s + 1.0)
            out["yaw_turn_deg"] = math.degrees(
                (v.telemetry._attitude()[2] - yaw0 + math.pi) % (2 * math.pi) - math.pi)
            out["yaw_rate_deg_s"] = math.degrees(v.model.estimate[12])
            out["rates_mode"] = v.model.setpoint_mode
            await ap.action.hold()
            await until(v, v.time_s + 1.0)
            out["after"] = v.commander.s.mode
        finally:
            ap.close()
        return out

    with running_vehicle(vehicle=SIH, speed_factor=2.0, boot_s=0.5) as v:
        out = asyncio.run(flight(v))
    print(out)
    assert out["mode"] is Mode.OFFBOARD
    assert out["attitude_mode"] == MODE_ATTITUDE and out["roll_deg"] == pytest.approx(5.0, abs=0.7)
    # 20 deg/s of yaw rate for 1 s: PX4's yaw-rate loop (MC_YAWRATE_P 0.2, I 0.1) on the
    # SIH's weak yaw torque rises slowly: 18 deg/s after 1 s, 12 deg turned, not 20
    assert out["rates_mode"] == MODE_RATES
    assert 14.0 < out["yaw_rate_deg_s"] < 21.0
    assert 9.0 < out["yaw_turn_deg"] < 20.5
    assert out["after"] is Mode.HOLD
