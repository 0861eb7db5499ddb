"""The MAVLink messages PX4 streams, composed from the simulated vehicle's state.

Which messages, at which rates, on which link: as real PX4 v1.15.2 SITL sent them
(``../shared/data/px4-sitl/message_rates_*.tsv``: the ``onboard`` stream set on the API link,
``normal`` on the ground-station link), rounded to PX4's configured rates. SET_MESSAGE_INTERVAL
changes them per link. Left out: OPEN_DRONE_ID_*, LINK_NODE_STATUS, DISTANCE_SENSOR (SIH's),
TIME_ESTIMATE_TO_TARGET and the events protocol (EVENT, CURRENT_EVENT_SEQUENCE).

Contents follow PX4's streams: LOCAL_POSITION_NED, ATTITUDE and the rest report the
*estimate* (what the controller sees: noisy and delayed, see :mod:`sim.sensors`), not the
truth. Geodetic positions come from local NED about a fixed origin (PX4 SITL's default home,
Zurich) on a flat earth. SYS_STATUS carries the sensor bits real PX4 sent once healthy (the
GPS and pre-arm bits only after the boot time). Versions and capabilities are PX4 v1.15.2's;
the hardware uid reads ``rcac-sim`` (as little-endian ASCII) so that a client can tell the
simulator from a real PX4.

Units on the wire are MAVLink's (mm, cm/s, cdeg, 1e-7 deg, mV, ...); conversions are here
and nowhere else.

**Stream rates for system identification** (SET_MESSAGE_INTERVAL, as a ``fly identify``
asks, checked against ``../shared/data/px4-sitl/offboard-attitude/``, where real PX4 v1.15.2
SITL achieved 98.8, 98.8, 123.5, 238.0 and 43.7 Hz for SERVO_OUTPUT_RAW 100, ACTUATOR_OUTPUT_STATUS
100, HIGHRES_IMU 200, ATTITUDE 250 and ATTITUDE_TARGET 50 Hz):

- The vehicle advances in 10-ms frames and sends after each, so most streams are capped at
  100 Hz (one message per frame). HIGHRES_IMU and ATTITUDE (:data:`TICK_STREAMS`) are not:
  they are composed per sample of their source from the vehicle model's tick record
  (:attr:`sim.vehicle_model.VehicleModel.tick_samples`), an IMU and estimator at
  :data:`IMU_RATE_HZ` (250 Hz, SIH's IMU_INTEG_RATE; every other rate-loop tick), scheduled
  by PX4's rule (a stream faster than its source gets every other sample): HIGHRES_IMU at
  200 Hz comes at 125 Hz (PX4: 123.5), ATTITUDE at 250 Hz at 250 Hz (PX4: 238, its loop
  jitter dropping a few), stamped with their sample times but sent in a burst after each
  frame (2-3 per frame, where PX4 spreads them).
- SERVO_OUTPUT_RAW and ACTUATOR_OUTPUT_STATUS at 100 Hz: 100 Hz (PX4: 98.8), ATTITUDE_TARGET
  at 50 Hz: 50 Hz (PX4: 43.7, as it sends only when the attitude setpoint is new, which from a
  50-Hz client is jittered). ACTUATOR_OUTPUT_STATUS is not streamed by default (as on PX4's
  onboard link), its REQUEST_MESSAGE is DENIED (as PX4 answered); its content as PX4 fills
  it: 16 active outputs, the motors' PWM 1000 + 1000 u [us] armed, 900 for the unused
  outputs and when disarmed, the remaining 16 zero.
- HIGHRES_IMU carries the raw gyro and the accelerometer's specific force (body FRD, with the
  modelled sensor noise), as the controller received them, not the filtered rates.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import development as mavlink

from sim.px4_autopilot import MODE_RATES
from sim.px4_commander import IN_AIR, LANDING, ON_GROUND, TAKING_OFF, Mode

ORIGIN_LAT_DEG, ORIGIN_LON_DEG, ORIGIN_ALT_M = 47.397742, 8.545594, 488.0
EARTH_RADIUS_M = 6378137.0

# PX4 v1.15.2 as it describes itself (AUTOPILOT_VERSION of the recorded session)
PX4_CAPABILITIES = 59647  # MISSION_FLOAT .. SET_POSITION_TARGET_LOCAL_NED, FTP, MAVLINK2, ...
PX4_FLIGHT_SW_VERSION = 0x010F02FF  # 1.15.2, release
PX4_OS_SW_VERSION = 101854463
SIM_UID = int.from_bytes(b"rcac-sim", "little")
PX4_SENSORS_PRESENT, PX4_SENSORS_ENABLED, PX4_SENSORS_HEALTH = 35651629, 35717165, 840990783
SENSOR_GPS, PREARM_CHECK = 0x20, 0x10000000
ATTITUDE_IGNORE = 0x80  # ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
IMU_RATE_HZ = 250.0  # the tick streams' source: SIH's IMU_INTEG_RATE
TICK_STREAMS = (mavlink.MAVLINK_MSG_ID_HIGHRES_IMU, mavlink.MAVLINK_MSG_ID_ATTITUDE)
"""Streamed per sample of the IMU and estimator (above the frame rate when asked)."""
NOT_ON_REQUEST = frozenset({mavlink.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS})
"""Streamable, but MAV_CMD_REQUEST_MESSAGE is DENIED (as real PX4 v1.15.2 answered)."""
PWM_DISARMED, PWM_MIN = 900, 1000

# messages per second per link, vehicle time (PX4 v1.15.2 SITL, measured)
API_RATES_HZ = {
    "ATTITUDE": 100.0, "ATTITUDE_QUATERNION": 50.0, "GLOBAL_POSITION_INT": 50.0,
    "HIGHRES_IMU": 50.0, "LOCAL_POSITION_NED": 30.0, "ODOMETRY": 30.0, "ALTITUDE": 10.0,
    "ATTITUDE_TARGET": 10.0, "POSITION_TARGET_LOCAL_NED": 10.0, "SERVO_OUTPUT_RAW": 10.0,
    "TIMESYNC": 10.0, "VFR_HUD": 10.0, "GPS_RAW_INT": 8.0, "EXTENDED_SYS_STATE": 5.0,
    "SYS_STATUS": 5.0, "ESTIMATOR_STATUS": 1.0, "HEARTBEAT": 1.0, "MISSION_CURRENT": 1.0,
    "PING": 1.0, "SCALED_PRESSURE": 1.0, "SYSTEM_TIME": 1.0, "BATTERY_STATUS": 0.5,
    "CURRENT_MODE": 0.5, "HOME_POSITION": 0.5, "VIBRATION": 0.5,
}
GCS_RATES_HZ = {
    "ATTITUDE": 50.0, "ATTITUDE_QUATERNION": 50.0, "ATTITUDE_TARGET": 50.0,
    "GLOBAL_POSITION_INT": 50.0, "LOCAL_POSITION_NED": 50.0, "POSITION_TARGET_LOCAL_NED": 50.0,
    "SERVO_OUTPUT_RAW": 50.0, "GPS_RAW_INT": 5.0, "VFR_HUD": 4.0, "ALTITUDE": 1.0,
    "EXTENDED_SYS_STATE": 1.0, "HEARTBEAT": 1.0, "MISSION_CURRENT": 1.0, "SCALED_PRESSURE": 1.0,
    "SYS_STATUS": 1.0, "BATTERY_STATUS": 0.5, "CURRENT_MODE": 0.5, "ESTIMATOR_STATUS": 0.5,
    "HOME_POSITION": 0.5, "PING": 0.1, "VIBRATION": 0.1,
}


def message_id(name: str) -> int:
    return getattr(mavlink, f"MAVLINK_MSG_ID_{name}")


def message_name(msgid: int) -> str | None:
    cls = mavlink.mavlink_map.get(msgid)
    return cls.msgname if cls is not None else None


def ned_to_geodetic(n_m: float, e_m: float, d_m: float) -> tuple[float, float, float]:
    """Latitude, longitude [deg] and altitude AMSL [m] of a local NED point (flat earth
    about the origin)."""
    lat = ORIGIN_LAT_DEG + math.degrees(n_m / EARTH_RADIUS_M)
    lon = ORIGIN_LON_DEG + math.degrees(e_m / (EARTH_RADIUS_M
                                               * math.cos(math.radians(ORIGIN_LAT_DEG))))
    return lat, lon, ORIGIN_ALT_M - d_m


def quat_to_euler(q) -> tuple[float, float, float]:
    """3-2-1 roll, pitch, yaw [rad] of (w, x, y, z)."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def base_mode(mode: Mode, armed: bool) -> int:
    """HEARTBEAT base_mode as PX4 fills it: custom mode and stabilize always; auto modes add
    auto and guided (29 on the ground in Hold), manual modes manual input (209 armed in
    Position), offboard nothing more (145 armed)."""
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    if mode.value[0] == 4:
        flags |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    elif mode in (Mode.POSITION, Mode.ALTITUDE, Mode.MANUAL, Mode.STABILIZED, Mode.ACRO):
        flags |= mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    if armed:
        flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    return flags


class Px4Telemetry:
    """Composes PX4's messages from ``vehicle`` (a :class:`sim.mavlink_vehicle.SimulatedVehicle`:
    its ``model``, ``commander``, ``time_s`` and ``boot_unix_s``)."""

    def __init__(self, vehicle) -> None:
        self.v = vehicle
        self.ping_seq = 0
        self._euler = None
        self.builders = {message_id(name): getattr(self, name.lower())
                         for name in set(API_RATES_HZ) | set(GCS_RATES_HZ)
                         | {"AUTOPILOT_VERSION", "ACTUATOR_OUTPUT_STATUS"}}
        self.tick_builders = {mavlink.MAVLINK_MSG_ID_HIGHRES_IMU: self._highres_imu_tick,
                              mavlink.MAVLINK_MSG_ID_ATTITUDE: self._attitude_tick}
        self._ticks = None
        self._tick_q = None

    def supports(self, msgid: int) -> bool:
        return msgid in self.builders

    def build(self, msgid: int):
        """The message ``msgid`` now, or None if there is nothing to say (e.g. no home)."""
        return self.builders[msgid]()

    # -------------------------------------------------------------- helpers
    @property
    def _ms(self) -> int:
        return int(self.v.time_s * 1000.0) & 0xFFFFFFFF

    @property
    def _us(self) -> int:
        return int(self.v.time_s * 1e6)

    def new_frame(self) -> None:
        """Forget what was computed for the last frame."""
        self._euler = None
        self._ticks = None
        self._tick_q = None

    def _tick_record(self):
        if self._ticks is None:
            m = self.v.model
            self._ticks, self._tick_q = m.tick_samples, m.tick_attitude
        return self._ticks

    def source_samples(self) -> list[tuple[int, float]]:
        """(row, vehicle time [s]) of the last frame's IMU samples (every tick of the rate
        loop at :data:`IMU_RATE_HZ`) in the model's tick record."""
        ticks = self._tick_record()
        rate = self.v.model.environment.rate_loop_hz
        every = max(1, round(rate / IMU_RATE_HZ))
        return [(i, float(t)) for i, t in enumerate(ticks[:, 0])
                if round(t * rate) % every == 0]

    def build_tick(self, msgid: int, row: int):
        """The message ``msgid`` of the tick stream at row ``row`` of the last frame's tick
        record."""
        return self.tick_builders[msgid](row)

    def _attitude_tick(self, i: int):
        t, q = self._ticks[i], self._tick_q[i]
        r, p, y = quat_to_euler(q)
        return mavlink.MAVLink_attitude_message(int(t[0] * 1000.0) & 0xFFFFFFFF, r, p, y,
                                                t[7], t[8], t[9])

    def _highres_imu_tick(self, i: int):
        t = self._ticks[i]
        return self._highres(int(t[0] * 1e6), t[4:7], t[1:4])

    def _est(self):
        e = self.v.model.estimate
        return e[0:3], e[3:6], e[6:10], e[10:13]

    def _attitude(self) -> tuple[float, float, float]:
        """Roll, pitch, yaw of the estimate, once per frame."""
        if self._euler is None:
            self._euler = quat_to_euler(self.v.model.estimate[6:10])
        return self._euler

    # -------------------------------------------------------------- messages
    def heartbeat(self):
        s = self.v.commander.s
        if not s.healthy:
            status = mavlink.MAV_STATE_UNINIT
        elif s.armed:
            status = mavlink.MAV_STATE_CRITICAL if s.failsafe else mavlink.MAV_STATE_ACTIVE
        else:
            status = mavlink.MAV_STATE_STANDBY
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base_mode(s.mode, s.armed),
            s.mode.custom_mode, status, 3)

    def sys_status(self):
        healthy = self.v.commander.s.healthy
        health = PX4_SENSORS_HEALTH if healthy else PX4_SENSORS_HEALTH & ~(SENSOR_GPS
                                                                            | PREARM_CHECK)
        load = int(min(1000, 10 * self.v.load_percent))
        return mavlink.MAVLink_sys_status_message(
            PX4_SENSORS_PRESENT, PX4_SENSORS_ENABLED, health, load, 16200, -100, 100, 0, 0,
            0, 0, 0, 0, 0, 0, 1)

    def attitude(self):
        _, _, _, w = self._est()
        r, p, y = self._attitude()
        return mavlink.MAVLink_attitude_message(self._ms, r, p, y, w[0], w[1], w[2])

    def attitude_quaternion(self):
        _, _, q, w = self._est()
        return mavlink.MAVLink_attitude_quaternion_message(
            self._ms, q[0], q[1], q[2], q[3], w[0], w[1], w[2], [0.0, 0.0, 0.0, 0.0])

    def local_position_ned(self):
        p, v, _, _ = self._est()
        return mavlink.MAVLink_local_position_ned_message(self._ms, p[0], p[1], p[2], v[0], v[1],
                                                          v[2])

    def odometry(self):
        p, v, q, w = self._est()
        nan21 = [math.nan] * 21
        return mavlink.MAVLink_odometry_message(
            self._us, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, p[0], p[1], p[2],
            list(q), v[0], v[1], v[2], w[0], w[1], w[2], nan21, nan21, 0,
            mavlink.MAV_ESTIMATOR_TYPE_NAIVE, 100)

    def global_position_int(self):
        p, v, _, _ = self._est()
        lat, lon, alt = ned_to_geodetic(*p)
        home = self.v.commander.s.home_ned_m
        hdg = (math.degrees(self._attitude()[2]) % 360.0) * 100.0
        return mavlink.MAVLink_global_position_int_message(
            self._ms, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000.0)),
            int(round((home[2] - p[2]) * 1000.0)), int(round(v[0] * 100)),
            int(round(v[1] * 100)), int(round(v[2] * 100)), int(hdg) % 36000)

    def gps_raw_int(self):
        t = self.v.model.truth
        healthy = self.v.commander.s.healthy
        lat, lon, alt = ned_to_geodetic(*t[0:3])
        speed = math.hypot(t[3], t[4])
        cog = (math.degrees(math.atan2(t[4], t[3])) % 360.0) * 100.0
        return mavlink.MAVLink_gps_raw_int_message(
            self._us, 3 if healthy else 1, int(round(lat * 1e7)), int(round(lon * 1e7)),
            int(round(alt * 1000)), 70, 110, int(speed * 100), int(cog) % 36000,
            10 if healthy else 3, int(round(alt * 1000)), 900, 1780, 400, 0, 0)

    def altitude(self):
        p, _, _, _ = self._est()
        home = self.v.commander.s.home_ned_m
        amsl = ORIGIN_ALT_M - p[2]
        ground = self.v.model.ground_z_m
        return mavlink.MAVLink_altitude_message(self._us, amsl, amsl, -p[2], home[2] - p[2],
                                                ground - p[2], ground - p[2])

    def attitude_target(self):
        """What the cascade tracks, as PX4 fills it (vehicle_attitude_setpoint's q and
        thrust, vehicle_rates_setpoint's body rates, type mask 0); with offboard body rates
        the attitude is not a setpoint: the estimate, with ATTITUDE_IGNORE (PX4 v1.15 sends
        nothing new then: its attitude setpoint is not published)."""
        m = self.v.model
        rates = m.rate_setpoint
        if m.active and m.setpoint_mode != MODE_RATES:
            q, mask = m.attitude_setpoint, 0
        else:
            q, mask = m.estimate[6:10], ATTITUDE_IGNORE if m.active else 0
        return mavlink.MAVLink_attitude_target_message(self._ms, mask, list(q), rates[0],
                                                       rates[1], rates[2], m.thrust_setpoint)

    def position_target_local_ned(self):
        sp = self.v.commander.setpoint
        pos = [x if valid else math.nan for x, valid in zip(sp.position_ned_m,
                                                             sp.position_valid)]
        mask = 0x0DC0 if all(sp.position_valid) else 0x0DC7  # accelerations, yaw rate ignored
        return mavlink.MAVLink_position_target_local_ned_message(
            self._ms, mavlink.MAV_FRAME_LOCAL_NED, mask, *pos, *sp.velocity_ned_m_s, 0.0, 0.0,
            0.0, sp.yaw_rad, 0.0)

    def servo_output_raw(self):
        """16 outputs as PX4 SITL sends them: the motors' PWM, 900 on the unused ones."""
        return mavlink.MAVLink_servo_output_raw_message(self._us & 0xFFFFFFFF, 0,
                                                        *self._pwm(16))

    def timesync(self):
        return mavlink.MAVLink_timesync_message(0, self._us * 1000)

    def vfr_hud(self):
        p, v, _, _ = self._est()
        hdg = int(math.degrees(self._attitude()[2]) % 360.0)
        throttle = int(round(100 * self.v.model.thrust_setpoint))
        return mavlink.MAVLink_vfr_hud_message(0.0, math.hypot(v[0], v[1]), hdg, throttle,
                                               ORIGIN_ALT_M - p[2], -v[2])

    def extended_sys_state(self):
        return mavlink.MAVLink_extended_sys_state_message(0, self.landed_state())

    def landed_state(self) -> int:
        s = self.v.commander.s
        if s.landed:
            return ON_GROUND
        if s.mode is Mode.TAKEOFF:
            return TAKING_OFF
        if s.mode is Mode.LAND:
            return LANDING
        return IN_AIR

    def estimator_status(self):
        flags = 895 if self.v.commander.s.healthy else 3
        return mavlink.MAVLink_estimator_status_message(self._us, flags, 0.1, 0.01, 0.01, 0.1,
                                                        0.05, 0.0, 0.2, 0.2)

    def mission_current(self):
        return mavlink.MAVLink_mission_current_message(0, 0, 0, 0)

    def ping(self):
        self.ping_seq = (self.ping_seq + 1) & 0xFFFFFFFF
        return mavlink.MAVLink_ping_message(self._us, self.ping_seq, 0, 0)

    def scaled_pressure(self):
        p, _, _, _ = self._est()
        alt = ORIGIN_ALT_M - p[2]
        press_hpa = 1013.25 * (1.0 - 2.25577e-5 * alt) ** 5.25588
        return mavlink.MAVLink_scaled_pressure_message(self._ms, press_hpa, 0.0, 2500, 0)

    def system_time(self):
        unix_us = int((self.v.boot_unix_s + self.v.time_s) * 1e6)
        return mavlink.MAVLink_system_time_message(unix_us, self._ms)

    def battery_status(self):
        cells = [16200] + [65535] * 9
        return mavlink.MAVLink_battery_status_message(
            0, mavlink.MAV_BATTERY_FUNCTION_ALL, mavlink.MAV_BATTERY_TYPE_LIPO, 32767, cells,
            -100, 0, -1, 100, 0, mavlink.MAV_BATTERY_CHARGE_STATE_OK, [0, 0, 0, 0], 0, 0)

    def current_mode(self):
        m = self.v.commander.s.mode.custom_mode
        return mavlink.MAVLink_current_mode_message(0, m, m)

    def home_position(self):
        s = self.v.commander.s
        if not s.healthy:
            return None
        h = s.home_ned_m
        lat, lon, alt = ned_to_geodetic(*h)
        yaw = s.home_yaw_rad
        return mavlink.MAVLink_home_position_message(
            int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt * 1000)), h[0], h[1],
            h[2], [math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)], 0.0, 0.0, 0.0,
            self._us)

    def vibration(self):
        return mavlink.MAVLink_vibration_message(self._us, 0.01, 0.01, 0.01, 0, 0, 0)

    def highres_imu(self):
        """The last IMU sample of the frame (raw gyro and specific force, with noise); before
        the tick record runs, the filtered rates and the noise-free specific force."""
        ticks = self._tick_record()
        if ticks.shape[0]:
            return self._highres(int(ticks[-1, 0] * 1e6), ticks[-1, 4:7], ticks[-1, 1:4])
        return self._highres(self._us, self.v.model.specific_force_frd(), self._est()[3])

    def _highres(self, time_us: int, acc, gyro):
        p, _, _, _ = self._est()
        alt = ORIGIN_ALT_M - p[2]
        return mavlink.MAVLink_highres_imu_message(
            time_us, acc[0], acc[1], acc[2], gyro[0], gyro[1], gyro[2], 0.2, 0.0, 0.4, 960.0,
            0.0, alt, 25.0, 0x1FFF, 0)

    def actuator_output_status(self):
        """PX4's actuator outputs (16 active, PWM [us]; the last 16 zero)."""
        return mavlink.MAVLink_actuator_output_status_message(
            self._us, 16, [float(x) for x in self._pwm(16)] + [0.0] * 16)

    def _pwm(self, n: int) -> list[int]:
        """PWM [us] of ``n`` outputs: the motors 1000 + 1000 u armed, 900 unused or
        disarmed (PX4 SITL's PWM_MAIN_* defaults)."""
        armed = self.v.commander.s.armed
        u = self.v.model.motor_commands
        pwm = [int(PWM_MIN + 1000 * ui) if armed else PWM_DISARMED for ui in u][:n]
        return pwm + [PWM_DISARMED] * (n - len(pwm))

    def autopilot_version(self):
        return mavlink.MAVLink_autopilot_version_message(
            PX4_CAPABILITIES, PX4_FLIGHT_SW_VERSION, PX4_FLIGHT_SW_VERSION, PX4_OS_SW_VERSION, 1,
            [0] * 8, [0] * 8, [0] * 8, 0, 0, SIM_UID, [0] * 18)
