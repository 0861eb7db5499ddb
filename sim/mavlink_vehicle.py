"""A simulated PX4 vehicle that speaks MAVLink for real, over UDP, as PX4 v1.15 SITL does.

Physics: :class:`sim.vehicle_model.VehicleModel` (the target plant of ``validate`` flown by
the PX4-like cascade with the parameters *currently set on the vehicle*, so an upload changes
how it flies). Around it: :class:`sim.px4_commander.Commander` (modes, arming, take-off,
landing, failsafes). On the wire (pymavlink, MAVLink 2, PX4's development dialect), as the
recorded real PX4 v1.15.2 SITL session shows (``../shared/data/px4-sitl/``):

- two UDP links (:mod:`sim.mavlink_link`): ground station (local 18570, sends to 14550) and
  API/offboard (local 14580, sends to 14540), shifted by the instance number; each answers
  whoever talked to it last;
- system 1, component 1, HEARTBEAT as PX4 (MAV_AUTOPILOT_PX4, PX4 custom modes, base mode
  flags, armed flag, system status), telemetry streams at PX4's rates per link
  (:mod:`sim.px4_telemetry`), STATUSTEXT as PX4 words it (only on links where a ground station
  or onboard computer has sent a heartbeat, as PX4 does);
- the parameter protocol (:mod:`sim.mavlink_parameters`); MAVFTP refused with a NAK
  (FileNotFound for opening and listing, UnknownCommand for the rest) so that clients use the
  plain parameter protocol, as with PX4 v1.15 which has no ``@PARAM/param.pck``;
- COMMAND_LONG and COMMAND_INT answered with COMMAND_ACK to the sender: arm/disarm (400),
  take-off (22), land (21), return (20), DO_SET_MODE (176, and the SET_MODE message),
  SET_MESSAGE_INTERVAL (511: -1 stops, 0 restores the default; unknown ids and HEARTBEAT
  FAILED; rates above the frame rate for the messages of
  :data:`sim.px4_telemetry.TICK_STREAMS`), REQUEST_MESSAGE (512: the message, then ACCEPTED;
  unknown ids, and ACTUATOR_OUTPUT_STATUS as PX4 v1.15.2 answered, DENIED), the legacy
  REQUEST_AUTOPILOT_CAPABILITIES (520); anything else UNSUPPORTED;
- SET_POSITION_TARGET_LOCAL_NED in MAV_FRAME_LOCAL_NED with the type masks MAVSDK sends
  (position 0x9F8, velocity 0x9C7, position + velocity 0x9C0; accelerations are ignored);
- SET_ATTITUDE_TARGET: attitude (MAVSDK's set_attitude, type mask 7: quaternion and
  normalized thrust) or body rates (set_attitude_rate, 128): the cascade then bypasses the
  position loops (and for rates the attitude loop); offboard entry and the offboard-loss
  failsafe treat this stream as the position one (as PX4 does; checked against the
  recorded session ``../shared/data/px4-sitl/offboard-attitude/``). Not modelled: the yaw
  rate feed-forward of an attitude setpoint (PX4's yaw_sp_move_rate);
- once a client has talked to it, the vehicle model's tick record runs
  (:attr:`sim.vehicle_model.VehicleModel.record_ticks`; the vehicle never turns it off): the
  source of HIGHRES_IMU and ATTITUDE, sent per IMU sample (:mod:`sim.px4_telemetry`);
- PING requests answered, TIMESYNC requests answered; mission, fence and rally lists reported
  empty (MISSION_COUNT 0).
- PX4's logger (:mod:`sim.flight_logger`: SDLOG_MODE, SDLOG_PROFILE, ULogs in
  ``SimVehicleConfig.log_dir``) and the log protocol (:mod:`sim.log_protocol`:
  LOG_REQUEST_LIST/DATA/END, LOG_ERASE); MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (246) restarts
  the logger only (param1 1, disarmed; DENIED when armed, as PX4).

Departures from PX4, for a simulator that runs faster than real time: the data-link-loss
timeout COM_DL_LOSS_T is counted in wall seconds (clients send heartbeats at 1 Hz of wall
time); the offboard-loss timeout COM_OF_LOSS_T is at least 0.3 wall seconds (so PX4's 1 s up
to a speed factor of 3.3, and 3 s of vehicle time at 10x); a link streams only HEARTBEAT
until a ground station or companion has sent it a message (every client does:
QGroundControl, MAVProxy and MAVSDK answer the first heartbeat), and STATUSTEXT starts there
then too (PX4 streams to its default partner from boot and waits for a heartbeat before
STATUSTEXT). The link rule saves the simulator most of its work when only one link is used.

Time: vehicle time runs at ``speed_factor`` times wall time (as PX4 SITL's lock-step speed
factor); everything the vehicle does (rates, timeouts, faults) is on vehicle time. The loop is
one thread: wait for packets until the next frame is due, then advance the physics one frame
(10 ms), the commander, and the streams. A frame that ends more than a few frames late
(:class:`sim.pacing.PacingPolicy`'s ``catch_up_s``, 0.05 s of vehicle time) re-bases the
clock: vehicle time stands still while the machine held the vehicle back, as under
lock-step, rather than racing the missed frames afterwards. :class:`sim.pacing.Pacing`
measures the achieved speed factor and the setpoint stream's gaps on the vehicle's clock,
and while armed lowers the speed factor (halved, not below 1) when the vehicle is behind,
saying so in a STATUSTEXT (``SIM speed x10 -> x5: ...``); the wall-time floors above follow
the factor set.
"""

from __future__ import annotations

import json
import math
import os
import select
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import development as mavlink

from sim.environment import TargetEnvironment
from sim.flight_logger import LOGGER_PARAMETERS, FlightLogger
from sim.log_protocol import LOG_MESSAGES, LogServer
from sim.mavlink_link import (
    API_LOCAL_PORT,
    API_REMOTE_PORT,
    GCS_LOCAL_PORT,
    GCS_REMOTE_PORT,
    Link,
    LinkFaults,
)
from sim.mavlink_parameters import ParameterServer, ParameterTable
from sim.pacing import Pacing, PacingPolicy
from sim.px4_commander import (
    ACCEPTED,
    DENIED,
    FAILED,
    FORCE_MAGIC,
    UNSUPPORTED,
    Commander,
    Estimate,
    Mode,
    OffboardSetpoint,
)
from sim.px4_parameters import CONTROL_PARAMETERS, px4_defaults
from sim.px4_telemetry import (
    API_RATES_HZ,
    GCS_RATES_HZ,
    NOT_ON_REQUEST,
    ORIGIN_ALT_M,
    TICK_STREAMS,
    Px4Telemetry,
    message_id,
    quat_to_euler,
)
from sim.vehicle_model import VehicleModel
from sim.vehicle_profile import VehicleProfile

FRAME_S = 0.01
MAX_LAG_S = 1.0  # wall seconds behind schedule that always re-base the clock (a suspend)
# Offboard loss needs at least this many wall seconds without a setpoint: PX4's COM_OF_LOSS_T
# (1 s) up to a speed factor of 3.3; at 10x, 3 vehicle seconds instead of 1. A 2-core machine
# running the vehicle, mavsdk_server and the app at 10x holds the app back for 0.1 s now
# and then (measured: 0.84-1.04 s gaps of vehicle time in 5 of 7 README flights, one of
# which tripped PX4's 1 s), which at 1x would be a tenth of the timeout.
OFFBOARD_LOSS_MIN_WALL_S = 0.3
FTP_ACK, FTP_NAK = 128, 129
FTP_ERR_UNKNOWN_COMMAND, FTP_ERR_FILE_NOT_FOUND = 7, 10
FTP_OPEN_LIST_OPS = (3, 4, 6, 11, 14, 15)  # list, open (ro, wo), create, crc32, burst read
POSITION_IGNORE, VELOCITY_IGNORE, YAW_IGNORE = 0x7, 0x38, 0x400
# SET_ATTITUDE_TARGET type mask (ATTITUDE_TARGET_TYPEMASK_*)
ROLL_RATE_IGNORE, PITCH_RATE_IGNORE, YAW_RATE_IGNORE = 0x1, 0x2, 0x4
THRUST_BODY_SET, THROTTLE_IGNORE, ATTITUDE_IGNORE = 0x20, 0x40, 0x80


@dataclass(frozen=True)
class Glitch:
    """An estimate glitch: ``offset_ned_m`` added to the position estimate from ``at_s`` for
    ``duration_s`` (vehicle time)."""

    at_s: float
    duration_s: float = 2.0
    offset_ned_m: tuple[float, float, float] = (3.0, 0.0, 0.0)


@dataclass(frozen=True)
class Stall:
    """A test fault: the vehicle's loop does not run for ``for_s`` wall seconds once vehicle
    time reaches ``at_s`` (a machine that holds the process back)."""

    at_s: float
    for_s: float = 0.3

    def __post_init__(self) -> None:
        if not (self.at_s >= 0.0 and 0.0 < self.for_s <= 60.0):
            raise ValueError(f"stall must start at >= 0 s and last (0, 60] wall s: {self!r}")


@dataclass(frozen=True)
class SimVehicleConfig:
    """Everything that makes one simulated vehicle.

    Attributes:
        vehicle: profile (with rotors); its ``px4_airframe`` values are the parameter table's.
        environment: rates, sensors and wind, as ``validate``'s.
        seed: noise, wind and packet-loss seed.
        speed_factor: vehicle seconds per wall second.
        instance: shifts every port by this number.
        bind_address: address the links bind to (loopback unless told otherwise).
        remote_address: where the links send until someone talks to them.
        boot_s: vehicle time until the estimator and GPS are healthy [s].
        start_ned_m: where the vehicle stands, local NED [m]; PX4's local origin is not where
            the vehicle stands (SITL reads z +1.3 to +1.7 m on the ground).
        faults: link faults (both links).
        refuse_parameters: PARAM_SET of these names is refused (old value echoed).
        glitch: an estimate glitch, or None.
        stats_path: write a JSON of the run's statistics here on exit (benchmarks, tests).
        pacing: when the vehicle counts itself behind and lowers its speed factor.
        stall: a test fault that holds the loop back once, or None.
        log_dir: where the logger writes its ULogs and the log protocol serves them from
            (:mod:`sim.flight_logger`, :mod:`sim.log_protocol`); None: a temporary folder,
            removed when the vehicle closes.
    """

    vehicle: VehicleProfile
    environment: TargetEnvironment = field(default_factory=TargetEnvironment)
    seed: int = 0
    speed_factor: float = 1.0
    instance: int = 0
    bind_address: str = "127.0.0.1"
    remote_address: str = "127.0.0.1"
    boot_s: float = 5.0
    start_ned_m: tuple[float, float, float] = (-0.5, -0.3, 1.5)
    faults: LinkFaults = field(default_factory=LinkFaults)
    refuse_parameters: tuple[str, ...] = ()
    glitch: Glitch | None = None
    stats_path: Path | None = None
    pacing: PacingPolicy = field(default_factory=PacingPolicy)
    stall: Stall | None = None
    log_dir: Path | None = None

    def __post_init__(self) -> None:
        if not (math.isfinite(self.speed_factor) and 0.01 <= self.speed_factor <= 100.0):
            raise ValueError(f"speed factor must be in [0.01, 100], got {self.speed_factor!r}")
        if not 0 <= self.instance <= 100:
            raise ValueError(f"instance must be in [0, 100], got {self.instance!r}")
        if self.vehicle.rotors is None:
            raise ValueError(f"vehicle {self.vehicle.name!r} has no rotors to fly with")
        if not self.boot_s >= 0.0:
            raise ValueError(f"boot time must be >= 0 s, got {self.boot_s!r}")

    @property
    def ports(self) -> dict[str, tuple[int, int]]:
        """Per link: (local port, remote port)."""
        n = self.instance
        return {"gcs": (GCS_LOCAL_PORT + n, GCS_REMOTE_PORT + n),
                "api": (API_LOCAL_PORT + n, API_REMOTE_PORT + n)}


class _Streams:
    """Message intervals of one link, on vehicle time. Messages of :data:`TICK_STREAMS` are
    scheduled per sample of their source (:meth:`tick_due`, PX4's rule), the others once per
    frame at most (:meth:`due`)."""

    def __init__(self, rates_hz: dict[str, float]) -> None:
        self.default = {message_id(n): 1.0 / hz for n, hz in rates_hz.items()}
        self.interval = dict(self.default)
        self.next_due = {m: 0.0 for m in self.interval}
        self.last_sent: dict[int, float] = {}

    def set_interval(self, msgid: int, interval_us: float, now: float) -> None:
        if interval_us < 0:
            self.interval.pop(msgid, None)
        elif interval_us == 0:
            if msgid in self.default:
                self.interval[msgid] = self.default[msgid]
            else:
                self.interval.pop(msgid, None)
        else:
            self.interval[msgid] = interval_us * 1e-6
        self.next_due[msgid] = now
        self.last_sent.pop(msgid, None)

    def tick_due(self, msgid: int, t: float) -> bool:
        """Whether a new sample of a tick stream at vehicle time ``t`` is sent: as PX4's
        MavlinkStream::update, when the time since the last send exceeds the interval less
        30 % of the main loop's delay (here a tenth of a frame), the last send then advanced
        by one interval (or set to ``t`` after a gap of 1.5 intervals): a stream faster than
        its source gets every other sample (HIGHRES_IMU at 200 Hz from a 250-Hz IMU: 125
        Hz, real PX4 123.5)."""
        dt_set = self.interval.get(msgid)
        if dt_set is None:
            return False
        last = self.last_sent.get(msgid)
        if last is None or t < last:
            self.last_sent[msgid] = t
            return True
        gap = t - last
        if gap + 1e-9 > dt_set - 0.3 * 0.1 * FRAME_S:
            self.last_sent[msgid] = last + dt_set if 1.5 * dt_set > gap else t
            return True
        return False

    def due(self, now: float) -> list[int]:
        out = []
        for msgid, dt in self.interval.items():
            if msgid in TICK_STREAMS:
                continue
            nxt = self.next_due.get(msgid, now)
            if now + 1e-9 >= nxt:
                out.append(msgid)
                nxt += dt
                self.next_due[msgid] = nxt if nxt > now else now + dt
        return out


class SimulatedVehicle:
    """One simulated PX4 vehicle: physics, commander and the MAVLink endpoint.

    Create it, then :meth:`run` it (blocking) or :meth:`start` it on a thread; :meth:`stop`
    ends the loop and closes the sockets. Binding happens in the constructor, so a port in use
    fails at once (OSError naming the port).
    """

    def __init__(self, config: SimVehicleConfig) -> None:
        self.config = config
        v = config.vehicle
        self.table = ParameterTable(px4_defaults(v.px4_airframe),
                                    allocation_parameters(v) | LOGGER_PARAMETERS)
        self._log_tmp = (None if config.log_dir else
                         tempfile.TemporaryDirectory(prefix="rcac-sim-logs-"))
        self.logger = FlightLogger(config.log_dir or self._log_tmp.name)
        self.params = ParameterServer(self.table, config.refuse_parameters,
                                      on_change=self._parameter_changed)
        self.model = VehicleModel(v, config.environment, config.seed, config.start_ned_m,
                                  frame_s=FRAME_S)
        self._flown = {n: float(self.table[n]) for n in CONTROL_PARAMETERS}
        self.model.set_parameters(self._flown)
        self.commander = Commander(
            self.table, config.boot_s, self._statustext, heartbeat_time_scale=config.speed_factor,
            offboard_loss_min_s=OFFBOARD_LOSS_MIN_WALL_S * config.speed_factor)
        self.commander.ground_z_m = config.start_ned_m[2]
        if config.glitch is not None:
            g = config.glitch
            self.model.inject_glitch(g.at_s, g.duration_s, g.offset_ned_m)
        self.telemetry = Px4Telemetry(self)
        rng = np.random.default_rng([config.seed, 7])
        self.links: dict[str, Link] = {}
        self.streams: dict[str, _Streams] = {}
        self.log_servers: dict[str, LogServer] = {}
        try:
            for name, rates in (("gcs", GCS_RATES_HZ), ("api", API_RATES_HZ)):
                local, remote = config.ports[name]
                self.links[name] = Link(name, (config.bind_address, local),
                                        (config.remote_address, remote), config.faults, rng)
                self.streams[name] = _Streams(rates)
                self.log_servers[name] = LogServer(self.logger)
        except OSError:
            self.close()
            raise
        self.connected: set[str] = set()  # links where a GCS / onboard computer talked
        self.boot_unix_s = time.time()
        self.load_percent = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._airborne_s = 0.0
        self._run_started = (time.monotonic(), time.process_time())
        self._statustext_id = 0
        self._texts: list[tuple[int, str]] = []
        self.pacing = Pacing(config.speed_factor, config.pacing)
        self.stall = config.stall  # a test may set one while the vehicle runs
        self.stats = {"frames": 0, "overruns": 0, "setpoints_wall_s": [], "commands": [],
                      "statustexts": [], "param_sets": 0, "handler_errors": 0,
                      "positions_sent": [], "attitude_targets": []}

    # ------------------------------------------------------------------ time
    @property
    def time_s(self) -> float:
        """Vehicle time since boot [s]."""
        return self.model.time_s

    @property
    def speed_factor(self) -> float:
        """The speed factor set now [vehicle s / wall s]: the one asked, or lower after the
        vehicle fell behind in this flight (:mod:`sim.pacing`)."""
        return self.pacing.speed

    def _set_speed(self, speed: float) -> None:
        """The wall-time floors of the failsafes follow the speed factor, so that they keep
        their wall-time meaning (COM_DL_LOSS_T in wall seconds, offboard loss after at least
        OFFBOARD_LOSS_MIN_WALL_S)."""
        self.commander.heartbeat_time_scale = speed
        self.commander.offboard_loss_min_s = OFFBOARD_LOSS_MIN_WALL_S * speed

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> SimulatedVehicle:
        """Run the loop on a daemon thread."""
        self._thread = threading.Thread(target=self.run, name="sim-vehicle", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.close()

    def close(self) -> None:
        for link in self.links.values():
            link.close()
        self.logger.close()
        if self._log_tmp is not None:
            self._log_tmp.cleanup()

    def run(self, duration_s: float | None = None) -> None:
        """The main loop, until :meth:`stop` (or ``duration_s`` of vehicle time).

        Frame k is due ``k * FRAME_S / speed`` wall seconds after the clock's base; a frame
        that ends more than ``catch_up_s`` of vehicle time (or MAX_LAG_S of wall time) after
        its deadline re-bases the clock, so vehicle time stands still for the wall time
        lost. After every frame :class:`sim.pacing.Pacing` is told the pace; a lower speed
        factor re-bases the clock at the new rate.
        """
        socks = {link.sock: link for link in self.links.values()}
        wall0 = time.monotonic()
        self._run_started = (wall0, time.process_time())
        cpu0, cpu_wall0 = time.process_time(), wall0
        frames = 0
        speed = self.pacing.speed
        catch_up_s = self.config.pacing.catch_up_s
        armed = False
        try:
            while not self._stop.is_set():
                deadline = wall0 + (frames + 1) * FRAME_S / speed
                while True:
                    wait = deadline - time.monotonic()
                    if wait <= 0.0:
                        break
                    ready, _, _ = select.select(list(socks), [], [], wait)
                    for sock in ready:
                        self._receive(socks[sock])
                stall = self.stall
                if stall is not None and self.time_s >= stall.at_s:
                    self.stall = None
                    time.sleep(stall.for_s)  # the test fault: held back, nothing runs
                self._frame()
                frames += 1
                now = time.monotonic()
                late = now - deadline
                rebased = late > min(MAX_LAG_S, catch_up_s / speed)
                if rebased:  # fell behind (machine busy): vehicle time stands still
                    self.stats["overruns"] += 1
                    wall0 = now - frames * FRAME_S / speed
                s = self.commander.s
                new = self.pacing.arm(self.time_s) if s.armed and not armed else None
                armed = s.armed
                new = self.pacing.frame(self.time_s, now, late, rebased, s.armed,
                                        s.mode is Mode.OFFBOARD) or new
                if new is not None:
                    speed = new
                    self._set_speed(speed)
                    wall0 = now - frames * FRAME_S / speed
                for severity, text in self.pacing.pop_texts():
                    self._statustext(severity, text)
                if now - cpu_wall0 >= 1.0:
                    cpu = time.process_time()
                    self.load_percent = 100.0 * (cpu - cpu0) / (now - cpu_wall0)
                    cpu0, cpu_wall0 = cpu, now
                if duration_s is not None and self.time_s >= duration_s:
                    break
        finally:
            self.stats["frames"] = frames
            self._write_stats()
            if self._thread is None:
                self.close()

    def _write_stats(self) -> None:
        path = self.config.stats_path
        if path is None:
            return
        doc = dict(self.stats)
        doc["links"] = {n: {"sent": lk.sent, "dropped_out": lk.dropped_out,
                            "received": lk.received, "dropped_in": lk.dropped_in}
                        for n, lk in self.links.items()}
        doc["parameters"] = self.table.as_dict()
        doc["refused_sets"] = self.params.sets_refused
        doc["vehicle_time_s"] = self.time_s
        wall0, cpu0 = self._run_started
        doc["run_wall_s"] = time.monotonic() - wall0
        doc["run_cpu_s"] = time.process_time() - cpu0
        doc["pacing"] = self.pacing.summary()
        doc["logger"] = {"files": [str(f) for f in self.logger.files],
                         "cpu_s": self.logger.cpu_s, "samples": self.logger.samples}
        tmp = Path(str(path) + ".tmp")
        tmp.write_text(json.dumps(doc))
        os.replace(tmp, path)

    # ------------------------------------------------------------------ one frame
    def _estimate(self) -> Estimate:
        e = self.model.estimate
        return Estimate(e[0:3].copy(), e[3:6].copy(), quat_to_euler(e[6:10])[2])

    def _frame(self) -> None:
        m, c = self.model, self.commander
        t = self.time_s
        for link in self.links.values():
            link.now = t
            for msg in link.poll():
                self._handle(link, msg)
        est = self._estimate()
        airborne = not m.on_ground
        self._airborne_s = self._airborne_s + m.frame_s if airborne else 0.0
        sp = c.update(t, est, m.on_ground, m.ground_contact_s, self._airborne_s)
        m.set_setpoint(sp)
        m.set_active(c.s.controller_active)
        if self.connected and not m.record_ticks:
            m.record_ticks = True  # the tick streams' source (HIGHRES_IMU, ATTITUDE)
        m.advance_frame()
        t = self.time_s
        self.telemetry.new_frame()
        self.logger.frame(self, self._texts)
        samples = self.telemetry.source_samples()
        for name, link in self.links.items():
            link.now = t
            streams = self.streams[name]
            due = streams.due(t)
            if name not in self.connected:  # nobody there yet: heartbeats only
                due = [m for m in due if m == mavlink.MAVLINK_MSG_ID_HEARTBEAT]
            else:
                for i, ts in samples:
                    for msgid in TICK_STREAMS:
                        if streams.tick_due(msgid, ts):
                            link.send(self.telemetry.build_tick(msgid, i))
            for msgid in due:
                msg = self.telemetry.build(msgid)
                if msg is not None:
                    link.send(msg)
                    if msgid == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED:  # for the timing
                        self.stats["positions_sent"].append(  # bench: (wall s, x as sent)
                            (time.monotonic(), float(np.float32(msg.x))))
            for msg in self.params.pending(name):
                link.send(msg)
            for msg in self.log_servers[name].pending():
                link.send(msg)
            link.flush()
        self._send_statustexts()

    # ------------------------------------------------------------------ receiving
    def _receive(self, link: Link) -> None:
        link.now = self.time_s
        for msg in link.poll():
            self._handle(link, msg)

    def _handle(self, link: Link, msg) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return
        if msg.get_srcSystem() != 1 and link.name not in self.connected:
            # PX4 starts sending STATUSTEXT on a link with a ground station's first heartbeat;
            # here with its first message of any kind (MAVSDK's first heartbeat can come a
            # second after its first command, which at a speed factor is a whole take-off)
            self.connected.add(link.name)
        handler = self._handlers.get(kind)
        if handler is None:
            return
        try:
            handler(self, link, msg)
        except Exception:  # a malformed message must not bring the vehicle down
            import traceback

            self.stats["handler_errors"] += 1
            traceback.print_exc()

    def _for_us(self, msg) -> bool:
        return (getattr(msg, "target_system", 1) in (0, 1)
                and getattr(msg, "target_component", 1) in (0, 1))

    def _on_heartbeat(self, link: Link, msg) -> None:
        if msg.type == mavlink.MAV_TYPE_GCS and msg.get_srcSystem() != 1:
            self.commander.gcs_heartbeat(self.time_s)

    def _on_param_request_list(self, link: Link, msg) -> None:
        if self._for_us(msg):
            self.params.request_list(link.name)

    def _on_param_request_read(self, link: Link, msg) -> None:
        if self._for_us(msg):
            for reply in self.params.request_read(msg):
                link.send(reply)

    def _on_param_set(self, link: Link, msg) -> None:
        if not self._for_us(msg):
            return
        self.stats["param_sets"] += 1
        for reply in self.params.set(msg):
            for other in self.links.values():  # PX4 tells every link of a change
                other.send(reply)

    def _parameter_changed(self, name: str, value: float) -> None:
        if name in self._flown and math.isfinite(value):
            self._flown[name] = float(value)
            self.model.set_parameters(self._flown)

    def _on_position_target(self, link: Link, msg) -> None:
        if not self._for_us(msg) or msg.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED:
            return
        mask = msg.type_mask
        pos = None if mask & POSITION_IGNORE else (msg.x, msg.y, msg.z)
        vel = None if mask & VELOCITY_IGNORE else (msg.vx, msg.vy, msg.vz)
        yaw = None if mask & YAW_IGNORE else msg.yaw
        values = [*(pos or ()), *(vel or ()), *(() if yaw is None else (yaw,))]
        if (pos is None and vel is None) or not all(math.isfinite(x) for x in values):
            return
        self.stats["setpoints_wall_s"].append(time.monotonic())
        self.pacing.setpoint(self.time_s, self.commander.s.mode is Mode.OFFBOARD)
        self.commander.offboard_setpoint(OffboardSetpoint(pos, vel, yaw, self.time_s))

    def _on_attitude_target(self, link: Link, msg) -> None:
        """SET_ATTITUDE_TARGET as PX4 v1.15's receiver reads it: an attitude unless the mask
        ignores it (MAVSDK's set_attitude: 7), else body rates if roll and pitch rates are
        given (set_attitude_rate: 128; an ignored yaw rate holds the rate now); the thrust
        from ``thrust`` (or -thrust_body z with THRUST_BODY_SET; 0 if ignored)."""
        if not self._for_us(msg):
            return
        mask = msg.type_mask
        if mask & THRUST_BODY_SET:
            thrust = -float(msg.thrust_body[2])
        else:
            thrust = 0.0 if mask & THROTTLE_IGNORE else float(msg.thrust)
        q = rates = None
        if not mask & ATTITUDE_IGNORE:
            q = tuple(float(x) for x in msg.q)
            if not (all(math.isfinite(x) for x in q) and sum(x * x for x in q) > 0.5):
                return
        elif not mask & (ROLL_RATE_IGNORE | PITCH_RATE_IGNORE):
            w = self.model.estimate[10:13]
            yaw_rate = float(w[2]) if mask & YAW_RATE_IGNORE else msg.body_yaw_rate
            rates = (float(msg.body_roll_rate), float(msg.body_pitch_rate), float(yaw_rate))
            if not all(math.isfinite(x) for x in rates):
                return
        else:
            return
        if not math.isfinite(thrust):
            return
        self.stats["setpoints_wall_s"].append(time.monotonic())
        self.stats["attitude_targets"].append((self.stats["setpoints_wall_s"][-1], thrust))
        self.pacing.setpoint(self.time_s, self.commander.s.mode is Mode.OFFBOARD)
        self.commander.offboard_setpoint(OffboardSetpoint(None, None, None, self.time_s, q,
                                                          rates, thrust))

    def _on_command_long(self, link: Link, msg) -> None:
        if not self._for_us(msg):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
             msg.param7)
        self._command(link, msg, msg.command, p)

    def _on_command_int(self, link: Link, msg) -> None:
        if not self._for_us(msg):
            return
        p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7, msg.z)
        self._command(link, msg, msg.command, p)

    def _on_set_mode(self, link: Link, msg) -> None:
        if msg.target_system in (0, 1) and msg.base_mode & 1:
            self.commander.set_mode(self.time_s, self._estimate(),
                                    Mode.from_custom_mode(msg.custom_mode))

    def _on_ping(self, link: Link, msg) -> None:
        if msg.target_system == 0:  # a request: answer it to the sender
            link.send(mavlink.MAVLink_ping_message(msg.time_usec, msg.seq, msg.get_srcSystem(),
                                                   msg.get_srcComponent()))

    def _on_timesync(self, link: Link, msg) -> None:
        if msg.tc1 == 0:
            link.send(mavlink.MAVLink_timesync_message(int(self.time_s * 1e9), msg.ts1))

    def _on_mission_request_list(self, link: Link, msg) -> None:
        if self._for_us(msg):
            link.send(mavlink.MAVLink_mission_count_message(
                msg.get_srcSystem(), msg.get_srcComponent(), 0, msg.mission_type))

    def _on_log(self, link: Link, msg) -> None:
        server = self.log_servers[link.name]
        server.handle(msg)
        for reply in server.pending():  # at once, as PX4's MAVLink thread (~1 ms) would
            link.send(reply)

    def _on_file_transfer(self, link: Link, msg) -> None:
        if msg.target_system not in (0, 1):
            return
        req = bytes(msg.payload)
        seq = int.from_bytes(req[0:2], "little")
        session, opcode = req[2], req[3]
        reply = bytearray(251)
        reply[0:2] = ((seq + 1) & 0xFFFF).to_bytes(2, "little")
        reply[2] = session
        reply[5] = opcode
        if opcode in (1, 2):  # terminate session, reset sessions: nothing open, fine
            reply[3], reply[4] = FTP_ACK, 0
        else:
            reply[3], reply[4] = FTP_NAK, 1
            reply[12] = (FTP_ERR_FILE_NOT_FOUND if opcode in FTP_OPEN_LIST_OPS
                         else FTP_ERR_UNKNOWN_COMMAND)
        link.send(mavlink.MAVLink_file_transfer_protocol_message(
            0, msg.get_srcSystem(), msg.get_srcComponent(), list(reply)))

    _handlers = {
        "HEARTBEAT": _on_heartbeat,
        "PARAM_REQUEST_LIST": _on_param_request_list,
        "PARAM_REQUEST_READ": _on_param_request_read,
        "PARAM_SET": _on_param_set,
        "SET_POSITION_TARGET_LOCAL_NED": _on_position_target,
        "SET_ATTITUDE_TARGET": _on_attitude_target,
        "COMMAND_LONG": _on_command_long,
        "COMMAND_INT": _on_command_int,
        "SET_MODE": _on_set_mode,
        "PING": _on_ping,
        "TIMESYNC": _on_timesync,
        "MISSION_REQUEST_LIST": _on_mission_request_list,
        "FILE_TRANSFER_PROTOCOL": _on_file_transfer,
        **dict.fromkeys(LOG_MESSAGES, _on_log),
    }

    # ------------------------------------------------------------------ commands
    def _command(self, link: Link, msg, command: int, p: tuple) -> None:
        t, c = self.time_s, self.commander
        est = self._estimate()
        result = UNSUPPORTED
        after = None
        if command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
            force = abs(p[1] - FORCE_MAGIC) < 0.5
            if p[0] == 1.0:
                result = c.arm(t, est, force)
            elif p[0] == 0.0:
                result = c.disarm(t, force)
            else:
                return  # PX4 answers nothing to other values
        elif command == mavlink.MAV_CMD_NAV_TAKEOFF:
            result = c.takeoff(t, est, p[6] if math.isfinite(p[6]) else None,
                               ORIGIN_ALT_M)
        elif command == mavlink.MAV_CMD_NAV_LAND:
            result = c.set_mode(t, est, Mode.LAND)
        elif command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            result = c.set_mode(t, est, Mode.RETURN)
        elif command == mavlink.MAV_CMD_DO_SET_MODE:
            if int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                result = c.set_mode(t, est, Mode.from_main_sub(int(p[1]), int(p[2])))
            else:
                result = DENIED
        elif command == mavlink.MAV_CMD_SET_MESSAGE_INTERVAL:
            msgid = int(p[0])
            if not self.telemetry.supports(msgid) or msgid == mavlink.MAVLINK_MSG_ID_HEARTBEAT:
                result = FAILED
            else:
                self.streams[link.name].set_interval(msgid, p[1], t)
                result = ACCEPTED
        elif command == mavlink.MAV_CMD_REQUEST_MESSAGE:
            msgid = int(p[0]) if math.isfinite(p[0]) else -1
            if self.telemetry.supports(msgid) and msgid not in NOT_ON_REQUEST:
                result, after = ACCEPTED, msgid
            else:
                result = DENIED
        elif command == mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            result, after = ACCEPTED, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION
        elif command == mavlink.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN:
            result = self.logger.reboot(self, p[0])  # the logger restarts, nothing else
        self.stats["commands"].append([t, command, result])
        if after is not None:
            reply = self.telemetry.build(after)
            if reply is not None:
                link.send(reply)
        link.send(mavlink.MAVLink_command_ack_message(command, result, 0, 0,
                                                      msg.get_srcSystem(),
                                                      msg.get_srcComponent()))

    # ------------------------------------------------------------------ status texts
    def _statustext(self, severity: int, text: str) -> None:
        self._texts.append((severity, text))
        self.stats["statustexts"].append([self.time_s, severity, text])

    def _send_statustexts(self) -> None:
        for severity, text in self._texts:
            self._statustext_id = (self._statustext_id + 1) & 0xFFFF
            body = (text + "\t")[:50].encode("ascii", errors="replace")
            for name in self.connected:
                self.links[name].send(mavlink.MAVLink_statustext_message(
                    severity, body, self._statustext_id, 0))
        self._texts.clear()


def allocation_parameters(vehicle: VehicleProfile) -> dict[str, tuple[float, str]]:
    """The CA_* parameters of the vehicle's control allocation, as PX4 reports them (the
    profile's allocation, or its physical geometry and moment ratio if it gives none)."""
    from sim.vehicle_profile import Allocation

    r = vehicle.rotors
    alloc = r.allocation or Allocation(tuple(r.positions_m),
                                       tuple(d * r.moment_ratio_m for d in r.directions))
    return {n: (v, "INT32" if n == "CA_ROTOR_COUNT" else "REAL32")
            for n, v in alloc.px4_parameters().items()}


def run_vehicle(config: SimVehicleConfig, announce=print, prepare_delay_s: float = 0.0) -> None:
    """Run a vehicle until interrupted (Ctrl-C, SIGTERM or the parent process gone).

    ``announce`` gets one line saying where it listens, starting with ``ready``, once the
    physics is compiled and the vehicle answers; before it, when the physics must be
    compiled just in time (not precompiled at install: :mod:`sim.aot`), a line starting with
    ``compiling:``, and after it a line ``physics: HOW in S s``. ``prepare_delay_s`` makes
    that step take so much longer (as a compile on a slow machine: for tests)."""
    import signal

    from sim import aot
    from sim.vehicle_model import _advance, prepare_physics

    parent = os.getppid()  # before the compile: a parent that dies during it is seen too
    vehicle = SimulatedVehicle(config)  # binds the ports: one in use fails at once
    ports = config.ports
    status = aot.status("sim.vehicle_model")
    if prepare_delay_s > 0.0 or (not status.precompiled and not aot.jit_cache_warm(_advance)):
        announce(f"compiling: the simulated vehicle's physics (numba, first run only, cached "
                 f"afterwards; not precompiled: {status.reason or 'a delay for tests'})")
    t0 = time.monotonic()
    how = prepare_physics(config.vehicle, config.environment)
    time.sleep(prepare_delay_s)

    def _terminate(signum, frame):
        vehicle._stop.set()

    signal.signal(signal.SIGTERM, _terminate)

    def _watch_parent():
        while not vehicle._stop.wait(0.5):
            if os.getppid() != parent:  # our parent died: do not fly on alone
                vehicle._stop.set()

    threading.Thread(target=_watch_parent, daemon=True).start()
    announce(f"physics: {how} in {time.monotonic() - t0:.1f} s")
    announce(f"ready: simulated PX4 v1.15 vehicle ({config.vehicle.name}, seed {config.seed}, "
             f"speed x{config.speed_factor:g}), system 1; ground-station link "
             f"{config.bind_address}:{ports['gcs'][0]} -> {config.remote_address}:"
             f"{ports['gcs'][1]}, API link {config.bind_address}:{ports['api'][0]} -> "
             f"{config.remote_address}:{ports['api'][1]}")
    try:
        vehicle.run()
    except KeyboardInterrupt:
        pass
    finally:
        vehicle.close()
