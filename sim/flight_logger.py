"""The simulated vehicle's logger: PX4 v1.15's ``logger`` module, writing ULogs of the flight.

What PX4's logger does (``src/modules/logger``, parameters ``logger/params.c``; topic sets
``logged_topics.cpp``; facts in ``../shared/reference/identification.md``) and this does too:

- **When** (``SDLOG_MODE``, read at boot): -1 never; 0 (PX4's default) from arming to
  disarming, one file per arming; 1 from boot until the first disarm, then per arming as 0;
  2 from boot until shutdown (here: until the vehicle stops); 3 (an RC AUX1 switch) never,
  the simulated vehicle has no RC; 4 from the first arming until shutdown.
- **What** (``SDLOG_PROFILE``, a bit mask read at boot; 0 is taken as 1, as PX4 does): bit 0
  (1) the default set, bit 3 (8) system identification (``sensor_combined``,
  ``vehicle_angular_velocity``, ``vehicle_torque_setpoint`` at full rate), bit 4 (16) high
  rate (``actuator_motors``, ``vehicle_thrust_setpoint``, ``vehicle_torque_setpoint``,
  ``vehicle_rates_setpoint``, ``vehicle_attitude_setpoint`` at full rate). A topic in two
  sets gets the shorter interval. The topics this vehicle has, with the default set's
  interval [ms] (0: every publication):

  ===========================  =======  ==========================================
  sensor_combined              0        raw gyro, accelerometer (rate-loop ticks)
  vehicle_angular_velocity     20       filtered rates (ticks)
  vehicle_rates_setpoint       20       rate setpoint, thrust (ticks)
  vehicle_torque_setpoint      20       normalized torque (ticks)
  vehicle_thrust_setpoint      20       normalized thrust (ticks)
  actuator_motors              100      motor commands [0, 1] (ticks)
  vehicle_attitude             50       attitude estimate (ticks)
  vehicle_attitude_setpoint    50       attitude setpoint (frames)
  vehicle_local_position       100      position and velocity estimate (frames)
  trajectory_setpoint          200      the commander's setpoint (frames)
  vehicle_land_detected        0        on change, and every 1 s
  vehicle_status               0        on change, and every 0.5 s
  ===========================  =======  ==========================================

  The interval is uORB's (``SubscriptionInterval``): a sample is taken when at least the
  interval has passed since the last one taken, that time moved on by one interval (so the
  average rate is the interval's). "Ticks" are the rate loop's (500 Hz by default,
  :attr:`sim.vehicle_model.VehicleModel.tick_samples`), "frames" the vehicle's 10-ms frames.
- **The file**: ``LOG_DIR/YYYY-MM-DD/HH_MM_SS.ulg`` (UTC of the vehicle's clock; a second
  file in the same second gets ``_1``, ``_2``: PX4 would overwrite it), formats exactly as
  PX4 v1.15.2 writes these topics (from the real SITL log), PX4's information messages
  (``sys_name`` PX4, ``ver_sw_release`` 1.15.2; ``ver_hw`` ``RCAC_SIM``: not a real board),
  every parameter of the vehicle at the start (CA_* included; INT32 as ``int32_t``) and
  each change while logging, the vehicle's STATUSTEXTs as logged strings, a sync message
  every second. Written through a buffer and flushed every second, so that a listing while
  armed shows the file growing, as PX4's does.

Never written: any ``*_groundtruth`` topic and any ``SIH_*`` parameter (a real airframe has
neither; PX4 SITL's SIH logs both).

Departures: PX4 v1.15 reads SDLOG_MODE and SDLOG_PROFILE at boot only (``@reboot_required``);
here too, and MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (param1 1, disarmed) restarts the logger
(:meth:`FlightLogger.reboot`) without restarting the rest of the vehicle (physics, estimator,
links keep going; PX4 would be gone for a few seconds). Full rate is the simulated vehicle's
(rate-loop ticks, 500 Hz by default; PX4 SITL logs sensor_combined at 250 Hz). Topics PX4
logs that the vehicle has no source for (estimator internals, battery, RC, ...) are absent.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.px4_telemetry import (
    ORIGIN_ALT_M,
    ORIGIN_LAT_DEG,
    ORIGIN_LON_DEG,
    PX4_FLIGHT_SW_VERSION,
)
from sim.ulog_writer import Format, ULogWriter

LOGGER_PARAMETERS: dict[str, tuple[int, str]] = {
    "SDLOG_MODE": (0, "INT32"),
    "SDLOG_PROFILE": (1, "INT32"),
}
"""PX4 v1.15's defaults of the logger's parameters (hardware: mode 0, profile 1)."""

PROFILE_DEFAULT, PROFILE_SYSID, PROFILE_HIGH_RATE = 1, 8, 16
MODE_DISABLED, MODE_ARMED, MODE_BOOT_UNTIL_DISARM, MODE_BOOT_UNTIL_SHUTDOWN = -1, 0, 1, 2
MODE_AUX1, MODE_FIRST_ARM_UNTIL_SHUTDOWN = 3, 4
SYNC_S, FLUSH_S, PARAM_CHECK_S = 1.0, 1.0, 0.5
ACCEPTED, DENIED = 0, 2

# PX4 v1.15.2's formats of the logged topics, as its logger writes them (real SITL log)
FORMATS = {
    "sensor_combined": "uint64_t timestamp;float[3] gyro_rad;uint32_t gyro_integral_dt;"
    "int32_t accelerometer_timestamp_relative;float[3] accelerometer_m_s2;"
    "uint32_t accelerometer_integral_dt;uint8_t accelerometer_clipping;uint8_t gyro_clipping;"
    "uint8_t accel_calibration_count;uint8_t gyro_calibration_count;",
    "vehicle_angular_velocity": "uint64_t timestamp;uint64_t timestamp_sample;float[3] xyz;"
    "float[3] xyz_derivative;",
    "vehicle_rates_setpoint": "uint64_t timestamp;float roll;float pitch;float yaw;"
    "float[3] thrust_body;bool reset_integral;uint8_t[7] _padding0;",
    "vehicle_torque_setpoint": "uint64_t timestamp;uint64_t timestamp_sample;float[3] xyz;"
    "uint8_t[4] _padding0;",
    "vehicle_thrust_setpoint": "uint64_t timestamp;uint64_t timestamp_sample;float[3] xyz;"
    "uint8_t[4] _padding0;",
    "actuator_motors": "uint64_t timestamp;uint64_t timestamp_sample;float[12] control;"
    "uint16_t reversible_flags;uint8_t[6] _padding0;",
    "vehicle_attitude": "uint64_t timestamp;uint64_t timestamp_sample;float[4] q;"
    "float[4] delta_q_reset;uint8_t quat_reset_counter;uint8_t[7] _padding0;",
    "vehicle_attitude_setpoint": "uint64_t timestamp;float roll_body;float pitch_body;"
    "float yaw_body;float yaw_sp_move_rate;float[4] q_d;float[3] thrust_body;"
    "bool reset_integral;bool fw_control_yaw_wheel;uint8_t[2] _padding0;",
    "vehicle_local_position": "uint64_t timestamp;uint64_t timestamp_sample;"
    "uint64_t ref_timestamp;double ref_lat;double ref_lon;float x;float y;float z;"
    "float[2] delta_xy;float delta_z;float vx;float vy;float vz;float z_deriv;"
    "float[2] delta_vxy;float delta_vz;float ax;float ay;float az;float heading;"
    "float heading_var;float unaided_heading;float delta_heading;float tilt_var;float ref_alt;"
    "float dist_bottom;float eph;float epv;float evh;float evv;float vxy_max;float vz_max;"
    "float hagl_min;float hagl_max;bool xy_valid;bool z_valid;bool v_xy_valid;bool v_z_valid;"
    "uint8_t xy_reset_counter;uint8_t z_reset_counter;uint8_t vxy_reset_counter;"
    "uint8_t vz_reset_counter;uint8_t heading_reset_counter;bool heading_good_for_control;"
    "bool xy_global;bool z_global;bool dist_bottom_valid;uint8_t dist_bottom_sensor_bitfield;"
    "bool dead_reckoning;uint8_t[5] _padding0;",
    "trajectory_setpoint": "uint64_t timestamp;float[3] position;float[3] velocity;"
    "float[3] acceleration;float[3] jerk;float yaw;float yawspeed;",
    "vehicle_land_detected": "uint64_t timestamp;bool freefall;bool ground_contact;"
    "bool maybe_landed;bool landed;bool in_ground_effect;bool in_descend;"
    "bool has_low_throttle;bool vertical_movement;bool horizontal_movement;"
    "bool rotational_movement;bool close_to_ground_or_skipped_check;bool at_rest;"
    "uint8_t[4] _padding0;",
    "vehicle_status": "uint64_t timestamp;uint64_t armed_time;uint64_t takeoff_time;"
    "uint64_t nav_state_timestamp;uint32_t valid_nav_states_mask;"
    "uint32_t can_set_nav_states_mask;uint16_t failure_detector_status;uint8_t arming_state;"
    "uint8_t latest_arming_reason;uint8_t latest_disarming_reason;"
    "uint8_t nav_state_user_intention;uint8_t nav_state;uint8_t executor_in_charge;"
    "uint8_t hil_state;uint8_t vehicle_type;bool failsafe;bool failsafe_and_user_took_over;"
    "uint8_t failsafe_defer_state;bool gcs_connection_lost;uint8_t gcs_connection_lost_counter;"
    "bool high_latency_data_link_lost;bool is_vtol;bool is_vtol_tailsitter;"
    "bool in_transition_mode;bool in_transition_to_fw;uint8_t system_type;uint8_t system_id;"
    "uint8_t component_id;bool safety_button_available;bool safety_off;"
    "bool power_input_valid;bool usb_connected;bool open_drone_id_system_present;"
    "bool open_drone_id_system_healthy;bool parachute_system_present;"
    "bool parachute_system_healthy;bool avoidance_system_required;"
    "bool avoidance_system_valid;bool rc_calibration_in_progress;bool calibration_enabled;"
    "bool pre_flight_checks_pass;uint8_t[4] _padding0;",
}

DEFAULT_INTERVALS_MS = {
    "sensor_combined": 0, "vehicle_angular_velocity": 20, "vehicle_rates_setpoint": 20,
    "vehicle_torque_setpoint": 20, "vehicle_thrust_setpoint": 20, "actuator_motors": 100,
    "vehicle_attitude": 50, "vehicle_attitude_setpoint": 50, "vehicle_local_position": 100,
    "trajectory_setpoint": 200, "vehicle_land_detected": 0, "vehicle_status": 0,
}
SYSID_TOPICS = ("sensor_combined", "vehicle_angular_velocity", "vehicle_torque_setpoint")
HIGH_RATE_TOPICS = ("actuator_motors", "vehicle_thrust_setpoint", "vehicle_torque_setpoint",
                    "vehicle_rates_setpoint", "vehicle_attitude_setpoint")
LAND_DETECTED_PERIOD_S, STATUS_PERIOD_S = 1.0, 0.5

# PX4 vehicle_status nav_state per mode of sim.px4_commander.Mode (by name)
NAV_STATE = {"MANUAL": 0, "ALTITUDE": 1, "POSITION": 2, "MISSION": 3, "HOLD": 4, "RETURN": 5,
             "ACRO": 10, "OFFBOARD": 14, "STABILIZED": 15, "TAKEOFF": 17, "LAND": 18}
ARMING_STATE_DISARMED, ARMING_STATE_ARMED = 1, 2
VEHICLE_TYPE_ROTARY_WING = 1


def topic_intervals(profile: int) -> dict[str, int]:
    """Topic -> logging interval [ms] (0: every publication) for an SDLOG_PROFILE mask."""
    if profile == 0:
        profile = PROFILE_DEFAULT  # PX4: "No logging profile selected. Using default set"
    out: dict[str, int] = {}

    def add(name: str, interval: int) -> None:
        out[name] = min(interval, out.get(name, interval))

    if profile & PROFILE_DEFAULT:
        for name, interval in DEFAULT_INTERVALS_MS.items():
            add(name, interval)
    if profile & PROFILE_SYSID:
        for name in SYSID_TOPICS:
            add(name, 0)
    if profile & PROFILE_HIGH_RATE:
        for name in HIGH_RATE_TOPICS:
            add(name, 0)
    return out


class _Interval:
    """uORB's SubscriptionInterval: take a sample when ``interval`` has passed."""

    def __init__(self, interval_us: int) -> None:
        self.interval = interval_us
        self.last = 0

    def take(self, t_us: int) -> bool:
        if self.interval <= 0:
            return True
        if t_us < self.last + self.interval:
            return False
        self.last = min(max(self.last + self.interval, t_us - self.interval), t_us)
        return True


def _due(subs: dict[str, _Interval], name: str, t_us: int) -> bool:
    """Whether topic ``name`` (if logged) takes a sample at ``t_us``."""
    sub = subs.get(name)
    return sub is not None and sub.take(t_us)


@dataclass(frozen=True)
class LogFile:
    """A finished or open log: ``path``, ``open`` (being written)."""

    path: Path
    open: bool


def _euler(q) -> tuple[float, float, float]:
    w, x, y, z = (float(v) for v in q)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


class FlightLogger:
    """PX4's logger on a :class:`sim.mavlink_vehicle.SimulatedVehicle` (module docstring).

    Args:
        log_dir: where the ``YYYY-MM-DD/`` folders go (created when the first log starts).

    The vehicle calls :meth:`frame` after each physics frame (the first call is the boot:
    SDLOG_MODE and SDLOG_PROFILE are read then), and :meth:`reboot` for
    MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN; :meth:`close` ends an open log (the vehicle stops).
    """

    def __init__(self, log_dir: Path | str) -> None:
        self.log_dir = Path(log_dir)
        self.mode = MODE_ARMED
        self.profile = PROFILE_DEFAULT
        self.intervals: dict[str, int] = {}
        self.booted = False
        self.writer: ULogWriter | None = None
        self.path: Path | None = None
        self.files: list[Path] = []
        self._was_armed = False
        self._first_disarm_done = False
        self._armed_once = False
        self.cpu_s = 0.0  # process time spent logging [s]
        self.samples = 0

    # ------------------------------------------------------------------ lifecycle
    def boot(self, vehicle) -> None:
        """Read SDLOG_MODE / SDLOG_PROFILE (as PX4 does at boot) and start if the mode says."""
        t = vehicle.table
        self.mode = int(t["SDLOG_MODE"]) if "SDLOG_MODE" in t.index else MODE_ARMED
        self.profile = int(t["SDLOG_PROFILE"]) if "SDLOG_PROFILE" in t.index else 1
        self.intervals = topic_intervals(self.profile)
        self.booted = True
        self._first_disarm_done = False
        self._armed_once = False
        self._was_armed = bool(vehicle.commander.s.armed)
        if self.mode in (MODE_BOOT_UNTIL_DISARM, MODE_BOOT_UNTIL_SHUTDOWN):
            self.start(vehicle)

    def reboot(self, vehicle, param1: float) -> int:
        """MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: param1 0 does nothing (ACCEPTED), 1 while
        disarmed closes the log and boots the logger again (ACCEPTED); armed or any other
        request DENIED, as PX4 v1.15's commander answers."""
        if param1 == 0:
            return ACCEPTED
        if int(param1) != 1 or vehicle.commander.s.armed:
            return DENIED
        self.stop(vehicle)
        self.boot(vehicle)
        return ACCEPTED

    def start(self, vehicle) -> None:
        if self.writer is not None:
            return
        t_s = vehicle.time_s
        unix = vehicle.boot_unix_s + t_s
        tm = time.gmtime(unix)
        folder = self.log_dir / time.strftime("%Y-%m-%d", tm)
        folder.mkdir(parents=True, exist_ok=True)
        stem = time.strftime("%H_%M_%S", tm)
        path = folder / f"{stem}.ulg"
        k = 0
        while path.exists():
            k += 1
            path = folder / f"{stem}_{k}.ulg"
        t_us = int(round(t_s * 1e6))
        formats = [Format(n, FORMATS[n]) for n in self.intervals]
        self.writer = ULogWriter(open(path, "wb", buffering=1 << 16), t_us, formats,  # noqa: SIM115
                                 info=self._info(vehicle), parameters=self._parameters(vehicle))
        self.path = path
        self.files.append(path)
        self._subs = {n: _Interval(1000 * ms) for n, ms in self.intervals.items()}
        self._ids: dict[str, int] = {}
        self._params = vehicle.table.as_dict()
        self._next_sync = self._next_flush = t_s
        self._next_param_check = t_s + PARAM_CHECK_S
        self._prev_rates: np.ndarray | None = None
        self._prev_rates_t = 0.0
        self._prev_vel: tuple[float, np.ndarray] | None = None
        self._last_land: tuple | None = None
        self._land_next = 0.0
        self._last_status: tuple | None = None
        self._status_next = 0.0
        self._armed_at_us = t_us if vehicle.commander.s.armed else 0
        self._takeoff_us = 0
        self._nav_since_us = t_us
        self._nav = None
        vehicle.model.record_ticks = True
        self.writer.logging(t_us, f"[logger] {path.relative_to(self.log_dir)}")

    def stop(self, vehicle=None) -> None:
        """Close the open log (if any); ``vehicle`` is not needed (kept for symmetry)."""
        if self.writer is None:
            return
        self.writer.close()
        self.writer.file.close()
        self.writer = None  # the tick record stays on: the vehicle's tick streams use it too

    def close(self) -> None:
        self.stop()

    @property
    def logging(self) -> bool:
        return self.writer is not None

    # ------------------------------------------------------------------ per frame
    def frame(self, vehicle, texts: list[tuple[int, str]] = ()) -> None:
        """After a physics frame: start or stop on arming, write the frame's samples."""
        c0 = time.process_time()
        if not self.booted:
            self.boot(vehicle)
        armed = bool(vehicle.commander.s.armed)
        if armed != self._was_armed:
            self._was_armed = armed
            if self._arming_changed(vehicle, armed, texts):
                self.cpu_s += time.process_time() - c0
                return
        if self.writer is not None:
            self._write_frame(vehicle, texts)
        self.cpu_s += time.process_time() - c0

    def _arming_changed(self, vehicle, armed: bool, texts) -> bool:
        """Start or stop on an arming change; True when the frame was written (and the log
        closed)."""
        m = self.mode
        if armed:
            self._armed_once = True
            if m in (MODE_ARMED, MODE_BOOT_UNTIL_DISARM, MODE_FIRST_ARM_UNTIL_SHUTDOWN):
                self.start(vehicle)
            if self.writer is not None:
                self._armed_at_us = int(round(vehicle.time_s * 1e6))
        else:
            if m in (MODE_ARMED, MODE_BOOT_UNTIL_DISARM) and self.writer is not None:
                self._write_frame(vehicle, texts)  # the disarmed state, then close
                self.stop(vehicle)
                return True
        return False

    def _id(self, name: str) -> int:
        i = self._ids.get(name)
        if i is None:
            i = self._ids[name] = self.writer.add_logged(name)
        return i

    def _put_taken(self, name: str, values) -> None:
        """Write a sample whose interval check (:func:`_due`) passed."""
        self.writer.data(self._id(name), values)
        self.samples += 1

    def _put(self, name: str, t_us: int, values) -> None:
        sub = self._subs.get(name)
        if sub is None or not sub.take(t_us):
            return
        self.writer.data(self._id(name), values)
        self.samples += 1

    def _write_frame(self, vehicle, texts) -> None:
        m = vehicle.model
        t_s = vehicle.time_s
        t_us = int(round(t_s * 1e6))
        w = self.writer
        for severity, text in texts:
            w.logging(t_us, text, min(max(int(severity), 0), 7))
        ticks = m.tick_samples
        att = m.tick_attitude
        n = min(m.vehicle.rotors.count, 12)  # actuator_motors holds 12
        dt_us = int(round(1e6 / m.environment.rate_loop_hz))
        if ticks.shape[0] == 0:  # no tick record (the first frame): the frame's end
            ticks = self._frame_row(m)[None, :]
            att = m.estimate[6:10][None, :]
        subs = self._subs
        put = self._put_taken
        pad = [math.nan] * (12 - n)
        prev, prev_t = self._prev_rates, self._prev_rates_t
        for row, q in zip(ticks.tolist(), att.tolist()):  # Python floats: cheaper per use
            t = row[0]
            tu = int(round(t * 1e6))
            rate = row[7:10]
            thrust = row[16]
            if prev is None or t <= prev_t:
                deriv = [0.0, 0.0, 0.0]
            else:
                deriv = [(a - b) / (t - prev_t) for a, b in zip(rate, prev)]
            prev, prev_t = rate, t
            if _due(subs, "sensor_combined", tu):
                put("sensor_combined", (tu, *row[1:4], dt_us, 0, *row[4:7], dt_us, 0, 0, 1, 1))
            if _due(subs, "vehicle_angular_velocity", tu):
                put("vehicle_angular_velocity", (tu, tu, *rate, *deriv))
            if _due(subs, "vehicle_rates_setpoint", tu):
                put("vehicle_rates_setpoint", (tu, *row[10:13], 0.0, 0.0, -thrust, False))
            if _due(subs, "vehicle_torque_setpoint", tu):
                put("vehicle_torque_setpoint", (tu, tu, *row[13:16]))
            if _due(subs, "vehicle_thrust_setpoint", tu):
                put("vehicle_thrust_setpoint", (tu, tu, 0.0, 0.0, -thrust))
            if _due(subs, "actuator_motors", tu):
                put("actuator_motors", (tu, tu, *row[17:17 + n], *pad, 0))
            if _due(subs, "vehicle_attitude", tu):
                put("vehicle_attitude", (tu, tu, *q, 0.0, 0.0, 0.0, 0.0, 0))
        self._prev_rates, self._prev_rates_t = prev, prev_t
        self._frame_topics(vehicle, t_s, t_us)
        if t_s >= self._next_param_check:
            self._next_param_check = t_s + PARAM_CHECK_S
            now = vehicle.table.as_dict()
            for name, value in now.items():
                old = self._params.get(name)
                if old != value and not (old is not None and math.isnan(old)
                                         and math.isnan(value)) and not name.startswith("SIH_"):
                    v = vehicle.table[name]
                    w.parameter(name, int(v) if isinstance(v, int) else float(v))
            self._params = now
        if t_s >= self._next_sync:
            self._next_sync = t_s + SYNC_S
            w.sync()
        if t_s >= self._next_flush:
            self._next_flush = t_s + FLUSH_S
            w.flush()

    def _frame_row(self, m) -> np.ndarray:
        """A tick row from the model's accessors (used before the first recorded frame)."""
        n = m.vehicle.rotors.count
        row = np.zeros(17 + n)
        e = m.estimate
        row[0] = m.time_s
        row[1:4] = e[10:13]
        row[4:7] = m.specific_force_frd()
        row[7:10] = e[10:13]
        row[16] = m.thrust_setpoint
        row[17:] = m.motor_commands
        return row

    def _frame_topics(self, vehicle, t_s: float, t_us: int) -> None:
        m, c = vehicle.model, vehicle.commander
        s = c.s
        e = m.estimate
        thrust = m.thrust_setpoint
        if "vehicle_attitude_setpoint" in self._subs:
            q_d = m.attitude_setpoint if m.active else e[6:10]
            r, p, y = _euler(q_d)
            self._put("vehicle_attitude_setpoint", t_us,
                      (t_us, r, p, y, 0.0, *q_d, 0.0, 0.0, -thrust, False, False))
        if "vehicle_local_position" in self._subs:
            vel = e[3:6]
            acc = (0.0, 0.0, 0.0)
            if self._prev_vel is not None and t_s > self._prev_vel[0]:
                acc = tuple((vel - self._prev_vel[1]) / (t_s - self._prev_vel[0]))
            self._prev_vel = (t_s, vel.copy())
            heading = _euler(e[6:10])[2]
            eph, epv, evh, evv = self._accuracy(vehicle)
            dist = m.ground_z_m - e[2]
            self._put("vehicle_local_position", t_us,
                      (t_us, t_us, 0, ORIGIN_LAT_DEG, ORIGIN_LON_DEG, *e[0:3], 0.0, 0.0, 0.0,
                       *vel, vel[2], 0.0, 0.0, 0.0, *acc, heading, 0.0, heading, 0.0, 0.0,
                       ORIGIN_ALT_M, dist, eph, epv, evh, evv, math.inf, math.inf, math.inf,
                       math.inf, True, True, True, True, 0, 0, 0, 0, 0, True, True, True,
                       True, 0, False))
        if "trajectory_setpoint" in self._subs:
            sp = c.setpoint
            pos = [x if ok else math.nan for x, ok in zip(sp.position_ned_m, sp.position_valid)]
            nan3 = (math.nan,) * 3
            self._put("trajectory_setpoint", t_us,
                      (t_us, *pos, *sp.velocity_ned_m_s, *nan3, *nan3, sp.yaw_rad, math.nan))
        if "vehicle_land_detected" in self._subs:
            land = (bool(s.landed), bool(m.on_ground))
            if land != self._last_land or t_s >= self._land_next:
                self._last_land = land
                self._land_next = t_s + LAND_DETECTED_PERIOD_S
                landed, contact = land
                self._put("vehicle_land_detected", t_us,
                          (t_us, False, contact, landed, landed, False, False, landed, False,
                           False, False, True, landed))
        if "vehicle_status" in self._subs:
            nav = NAV_STATE.get(s.mode.name, 4)
            if nav != self._nav:
                self._nav, self._nav_since_us = nav, t_us
            if not s.landed and self._takeoff_us == 0:
                self._takeoff_us = t_us
            arming = ARMING_STATE_ARMED if s.armed else ARMING_STATE_DISARMED
            status = (arming, nav, bool(s.failsafe), bool(s.healthy))
            if status != self._last_status or t_s >= self._status_next:
                self._last_status = status
                self._status_next = t_s + STATUS_PERIOD_S
                self._put("vehicle_status", t_us,
                          (t_us, self._armed_at_us if s.armed else 0, self._takeoff_us,
                           self._nav_since_us, 0, 0, 0, arming, 0, 0, nav, nav, 0, 0,
                           VEHICLE_TYPE_ROTARY_WING, bool(s.failsafe), False, 0, False, 0,
                           False, False, False, False, False, 2, 1, 1, False, True, True,
                           False, False, False, False, False, False, False, False, False,
                           bool(s.healthy)))

    def _accuracy(self, vehicle) -> tuple[float, float, float, float]:
        """eph, epv [m], evh, evv [m/s]: the EKF's own 1-sigma accuracy as PX4 reports it,
        here from the environment: the estimate's white noise, or the estimator error model
        where it has one (velocity: its slow and fast parts; position: its residual and the
        part that follows the velocity error, ``g T sigma_v``), whichever is larger."""
        acc = getattr(self, "_acc", None)
        if acc is None:
            sensors = vehicle.config.environment.sensors

            def sigmas(axis) -> tuple[float, float]:
                sv = math.hypot(axis.velocity[0], axis.velocity_fast[0])
                sp = math.hypot(axis.position_residual[0],
                                axis.position_gain * axis.position_lag_s * sv)
                return sp, sv

            ax = [sigmas(a) for a in sensors.estimator.axes]
            eph = max(sensors.position_noise_m, math.hypot(ax[0][0], ax[1][0]))
            evh = max(sensors.velocity_noise_m_s, math.hypot(ax[0][1], ax[1][1]))
            epv = max(sensors.position_noise_m, ax[2][0])
            evv = max(sensors.velocity_noise_m_s, ax[2][1])
            acc = self._acc = (eph, epv, evh, evv)
        return acc

    # ------------------------------------------------------------------ contents
    def _info(self, vehicle) -> dict[str, object]:
        return {"ver_sw": "0" * 40, "ver_sw_release": PX4_FLIGHT_SW_VERSION,
                "ver_hw": "RCAC_SIM", "sys_name": "PX4", "sys_os_name": "Linux",
                "sys_toolchain": "rcac-companion sim-vehicle",
                "ver_data_format": 2, "time_ref_utc": ("int32_t", 0)}

    def _parameters(self, vehicle) -> dict[str, int | float]:
        t = vehicle.table
        out: dict[str, int | float] = {}
        for name in t.names:
            if name.startswith("SIH_"):
                continue
            v = t[name]
            out[name] = int(v) if isinstance(v, int) else float(v)
        return out

    # ------------------------------------------------------------------ listing
    def listed(self) -> list[LogFile]:
        """Every .ulg under the log folder (sorted by path: time order), the open one marked."""
        if not self.log_dir.is_dir():
            return []
        out = []
        for folder in sorted(p for p in self.log_dir.iterdir() if p.is_dir()):
            for f in sorted(folder.iterdir()):
                if f.is_file() and f.suffix == ".ulg":
                    out.append(LogFile(f, self.writer is not None and f == self.path))
        return out

