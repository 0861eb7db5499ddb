"""Read a PX4 flight log (ULog) into a :class:`FlightLog`, with pyulog (the PX4 project's
reader).

Format: ULog (https://docs.px4.io/main/en/dev_log/ulog_file_format.html); topics and fields of
PX4 v1.9 to v1.15 (timestamps [us] since boot; the log's first timestamp becomes t = 0):

    vehicle_local_position      x, y, z, vx, vy, vz, heading (yaw in v1.9); NED; xy_valid and
                                z_valid honoured
    trajectory_setpoint         position[i], velocity[i], yaw (>= v1.13); x, y, z, vx.. (v1.9)
    vehicle_local_position_setpoint   x, y, z, yaw (when trajectory_setpoint has no position)
    vehicle_attitude            q[0..3] (w, x, y, z), body FRD -> NED
    vehicle_attitude_setpoint   q_d[0..3], else roll_body, pitch_body, yaw_body
    vehicle_angular_velocity    xyz[i] (else vehicle_attitude rollspeed.. of old logs)
    vehicle_rates_setpoint      roll, pitch, yaw [rad/s]
    vehicle_thrust_setpoint     xyz[i], vehicle_torque_setpoint xyz[i] (normalized, [-1, 1]);
                                else actuator_controls_0 control[0..3] (old logs)
    vehicle_land_detected       landed (airborne = not landed; landed before its first sample)
    vehicle_status              nav_state (flight-mode segments, names of :data:`NAV_STATES`),
                                arming_state
    initial / changed parameters, logged messages, info (version, hardware)

Thrust is the magnitude of the normalized thrust vector. A topic missing from the log (pyulog
raises a bare IndexError) leaves its series None with the reason in ``unavailable``. A file
pyulog cannot parse gives one line (:class:`FlightLogError`); pyulog's own warnings, which it
prints on stdout, are captured into ``metadata["parser_warnings"]``.

Not covered: multi-instance topics beyond instance 0, fixed-wing and VTOL specifics, GPS
(global) positions, estimator innovations.
"""

from __future__ import annotations

import contextlib
import io
import math
from pathlib import Path

import numpy as np

from rcac_companion.records.attitude import quaternion_to_euler321
from rcac_companion.records.flight_log import (
    FlightLog,
    FlightLogError,
    Track,
    hold,
    intervals_from_flags,
    segments_from_steps,
)

TOPICS = (
    "vehicle_local_position", "trajectory_setpoint", "vehicle_local_position_setpoint",
    "vehicle_attitude", "vehicle_attitude_setpoint", "vehicle_angular_velocity",
    "vehicle_rates_setpoint", "vehicle_thrust_setpoint", "vehicle_torque_setpoint",
    "actuator_controls_0", "vehicle_land_detected", "vehicle_status",
)

# PX4 vehicle_status.nav_state -> name (msg/VehicleStatus.msg, v1.14/v1.15); numbers whose
# meaning changed in v1.14 are in NAV_STATES_BEFORE_1_14 (v1.9-v1.13).
NAV_STATES = {
    0: "Manual", 1: "Altitude", 2: "Position", 3: "Mission", 4: "Hold", 5: "Return",
    6: "Position slow", 10: "Acro", 12: "Descend", 13: "Termination", 14: "Offboard",
    15: "Stabilized", 17: "Takeoff", 18: "Land", 19: "Follow target", 20: "Precision land",
    21: "Orbit", 22: "VTOL takeoff",
    **{23 + i: f"External {i + 1}" for i in range(8)},
}
NAV_STATES_BEFORE_1_14 = {6: "RC recovery", 7: "Return to ground station",
                          8: "Land (engine fail)", 9: "Land (GPS fail)", 16: "Rattitude"}
ARMING_STATE_ARMED = 2


def px4_release(ver_sw_release: int | None) -> tuple[int, int, int] | None:
    """(major, minor, patch) of PX4's ``ver_sw_release`` info (0xAABBCCTT), or None."""
    if not isinstance(ver_sw_release, int) or ver_sw_release <= 0:
        return None
    return (ver_sw_release >> 24) & 0xFF, (ver_sw_release >> 16) & 0xFF, (
        ver_sw_release >> 8) & 0xFF


def nav_state_name(nav_state: int, release: tuple[int, int, int] | None) -> str:
    """A flight mode's name from ``vehicle_status.nav_state`` of a PX4 release."""
    if release is not None and release < (1, 14, 0) and nav_state in NAV_STATES_BEFORE_1_14:
        return NAV_STATES_BEFORE_1_14[nav_state]
    return NAV_STATES.get(int(nav_state), f"nav_state {int(nav_state)}")


def _parse(path: Path):
    """pyulog's ULog of the topics used here; pyulog's printed warnings are returned too."""
    from pyulog import ULog

    captured = io.StringIO()
    try:
        with contextlib.redirect_stdout(captured), contextlib.redirect_stderr(captured):
            ulog = ULog(str(path), message_name_filter_list=list(TOPICS))
    except MemoryError:
        raise
    except Exception as exc:  # a damaged file can raise anything inside the parser
        reason = str(exc).strip() or type(exc).__name__
        raise FlightLogError(f"{path}: not a readable PX4 ULog ({reason})") from None
    warnings = [line.strip() for line in captured.getvalue().splitlines() if line.strip()]
    return ulog, warnings


def _dataset(ulog, name: str) -> dict[str, np.ndarray] | None:
    try:
        data = ulog.get_dataset(name).data
    except (IndexError, KeyError, ValueError):
        return None
    return data if data.get("timestamp") is not None and len(data["timestamp"]) else None


def _fields(data: dict, names: list[str]) -> np.ndarray | None:
    """(m, k) float columns, or None if a field is missing."""
    if not all(n in data for n in names):
        return None
    return np.column_stack([np.asarray(data[n], dtype=float) for n in names])


def _vector(data: dict, base: str, n: int = 3) -> np.ndarray | None:
    return _fields(data, [f"{base}[{i}]" for i in range(n)])


class _Reader:
    """Turns one parsed ULog into a FlightLog; one method per part."""

    def __init__(self, path: Path, ulog, warnings: list[str]):
        self.path, self.ulog = path, ulog
        self.t0 = ulog.start_timestamp
        self.release = px4_release(ulog.msg_info_dict.get("ver_sw_release"))
        self.unavailable: dict[str, str] = {}
        self.warnings = warnings
        self.data = {name: _dataset(ulog, name) for name in TOPICS}

    def time(self, data: dict) -> np.ndarray:
        return (np.asarray(data["timestamp"], dtype=np.int64) - self.t0) / 1e6

    def estimate(self):
        lp = self.data["vehicle_local_position"]
        if lp is None:
            return None
        t = self.time(lp)
        pos = _fields(lp, ["x", "y", "z"])
        vel = _fields(lp, ["vx", "vy", "vz"])
        vel = np.full_like(pos, np.nan) if vel is None else vel
        for flag, cols in (("xy_valid", [0, 1]), ("z_valid", [2])):
            if flag in lp:
                invalid = np.asarray(lp[flag]) == 0
                pos[np.ix_(invalid, cols)] = np.nan
        key = "heading" if "heading" in lp else "yaw"  # v1.9 logs call it yaw
        heading = np.asarray(lp[key], dtype=float) if key in lp else np.full(t.size, np.nan)
        return t, pos, vel, heading

    def setpoint(self, t: np.ndarray):
        """(position (n,3), yaw (n,), source) held onto t."""
        for name in ("trajectory_setpoint", "vehicle_local_position_setpoint"):
            d = self.data[name]
            if d is None:
                continue
            pos = _vector(d, "position")
            if pos is None:
                pos = _fields(d, ["x", "y", "z"])
            if pos is None or not np.isfinite(pos).any():
                continue
            yaw = np.asarray(d["yaw"], dtype=float) if "yaw" in d else np.full(len(pos), np.nan)
            held = hold(self.time(d), np.column_stack((pos, yaw)), t)
            return held[:, :3], held[:, 3], name
        self.unavailable["setpoint"] = ("no position setpoint topic with finite values "
                                        "(trajectory_setpoint, vehicle_local_position_setpoint)")
        return np.full((t.size, 3), np.nan), np.full(t.size, np.nan), ""

    def attitude(self):
        att = self.data["vehicle_attitude"]
        if att is None:
            self.unavailable["attitude"] = "no vehicle_attitude topic"
            return None, None
        q = _vector(att, "q", 4)
        if q is None:
            self.unavailable["attitude"] = "vehicle_attitude has no q[0..3]"
            return None, None
        t = self.time(att)
        sp = None
        d = self.data["vehicle_attitude_setpoint"]
        if d is not None:
            qd = _vector(d, "q_d", 4)
            euler_sp = (quaternion_to_euler321(qd) if qd is not None and np.isfinite(qd).any()
                        else _fields(d, ["roll_body", "pitch_body", "yaw_body"]))
            if euler_sp is not None:
                sp = hold(self.time(d), euler_sp, t)
        if sp is None:
            self.unavailable["attitude_setpoint"] = "no vehicle_attitude_setpoint topic"
        track = Track(t, quaternion_to_euler321(q), sp, ("roll", "pitch", "yaw"), ("rad",) * 3,
                      angular=True)
        return track, q

    def rates(self) -> Track | None:
        d = self.data["vehicle_angular_velocity"]
        if d is not None and _vector(d, "xyz") is not None:
            t, value = self.time(d), _vector(d, "xyz")
        else:
            att = self.data["vehicle_attitude"]
            value = None if att is None else _fields(att, ["rollspeed", "pitchspeed",
                                                             "yawspeed"])
            if value is None:
                self.unavailable["rates"] = "no vehicle_angular_velocity topic"
                return None
            t = self.time(att)
        sp = None
        d = self.data["vehicle_rates_setpoint"]
        if d is not None and _fields(d, ["roll", "pitch", "yaw"]) is not None:
            sp = hold(self.time(d), _fields(d, ["roll", "pitch", "yaw"]), t)
        else:
            self.unavailable["rates_setpoint"] = "no vehicle_rates_setpoint topic"
        return Track(t, value, sp, ("p", "q", "r"), ("rad/s",) * 3)

    def actuation(self) -> tuple[Track | None, Track | None]:
        th, tq = self.data["vehicle_thrust_setpoint"], self.data["vehicle_torque_setpoint"]
        thrust = torque = None
        if th is not None and _vector(th, "xyz") is not None:
            thrust = Track(self.time(th), np.linalg.norm(_vector(th, "xyz"), axis=1)[:, None],
                           None, ("thrust",), ("normalized",))
        if tq is not None and _vector(tq, "xyz") is not None:
            torque = Track(self.time(tq), _vector(tq, "xyz"), None, ("tau_x", "tau_y", "tau_z"),
                           ("normalized",) * 3)
        ac = self.data["actuator_controls_0"]
        if (thrust is None or torque is None) and ac is not None:
            control = _vector(ac, "control", 4)
            if control is not None:
                t = self.time(ac)
                thrust = thrust or Track(t, np.abs(control[:, 3:4]), None, ("thrust",),
                                         ("normalized",))
                torque = torque or Track(t, control[:, :3], None, ("tau_x", "tau_y", "tau_z"),
                                         ("normalized",) * 3)
        if thrust is None:
            self.unavailable["thrust"] = "no vehicle_thrust_setpoint or actuator_controls_0"
        if torque is None:
            self.unavailable["torque"] = "no vehicle_torque_setpoint or actuator_controls_0"
        return thrust, torque

    def airborne(self) -> list[tuple[float, float]]:
        ld = self.data["vehicle_land_detected"]
        if ld is not None and "landed" in ld:
            return intervals_from_flags(self.time(ld), np.asarray(ld["landed"]) == 0)
        st = self.data["vehicle_status"]
        if st is not None and "arming_state" in st:
            self.unavailable["airborne"] = ("no vehicle_land_detected topic: armed time "
                                            "counted as airborne")
            armed = np.asarray(st["arming_state"]) == ARMING_STATE_ARMED
            return intervals_from_flags(self.time(st), armed)
        self.unavailable["airborne"] = ("no vehicle_land_detected or vehicle_status topic: "
                                        "every sample counted as airborne")
        return [(-math.inf, math.inf)]

    def modes(self, end_s: float):
        st = self.data["vehicle_status"]
        if st is None or "nav_state" not in st:
            self.unavailable["modes"] = "no vehicle_status topic"
            return []
        names = [nav_state_name(int(n), self.release) for n in st["nav_state"]]
        return segments_from_steps(self.time(st), names, end_s)

    def was_armed(self) -> bool | None:
        st = self.data["vehicle_status"]
        if st is None or "arming_state" not in st:
            return None
        return bool(np.any(np.asarray(st["arming_state"]) == ARMING_STATE_ARMED))

    def parameters(self):
        changes = [((t - self.t0) / 1e6, name, float(value))
                   for t, name, value in self.ulog.changed_parameters]
        return {k: float(v) for k, v in self.ulog.initial_parameters.items()}, changes

    def events(self) -> list[tuple[float, str, str]]:
        out = [((m.timestamp - self.t0) / 1e6, m.log_level_str().lower(), m.message.strip())
               for m in self.ulog.logged_messages]
        return sorted(out, key=lambda e: e[0])

    def metadata(self) -> dict[str, str]:
        info = self.ulog.msg_info_dict
        meta = {k: str(info[k]) for k in ("sys_name", "ver_hw", "ver_sw", "sys_uuid",
                                          "sys_os_name", "sys_toolchain") if k in info}
        if self.release:
            meta["px4_release"] = "v{}.{}.{}".format(*self.release)
        meta["appended_data"] = "yes" if self.ulog.has_data_appended else "no"
        meta["file_corruption"] = "yes" if self.ulog.file_corruption else "no"
        drop = self.ulog.dropouts
        if drop:
            meta["dropouts"] = f"{len(drop)} ({sum(d.duration for d in drop) / 1000:.3f} s)"
        if self.warnings:
            meta["parser_warnings"] = "; ".join(self.warnings[:5])
        armed = self.was_armed()
        if armed is not None:
            meta["armed"] = "yes" if armed else "never"
        return meta


def read_ulog(path: Path) -> FlightLog:
    """Read a PX4 ULog (see the module docstring for topics and fields).

    Raises:
        FlightLogError: one line, for a file pyulog cannot parse or one with neither a
            position estimate nor an attitude.
    """
    path = Path(path)
    ulog, warnings = _parse(path)
    return flight_log_from(path, ulog, warnings)


def flight_log_from(path: Path, ulog, warnings: list[str], kind: str = "ulog") -> FlightLog:
    """A FlightLog from a parsed ULog, or anything with its reading interface (an ``.npz``
    extract: :mod:`rcac_companion.records.ulog_extract`)."""
    r = _Reader(path, ulog, warnings)
    attitude, quaternion = r.attitude()
    estimate = r.estimate()
    if estimate is None:
        if attitude is None:
            raise FlightLogError(f"{path}: no vehicle_local_position or vehicle_attitude in the "
                                 "log: nothing to score")
        n = attitude.t.size
        r.unavailable["position"] = "no vehicle_local_position topic (no position estimate)"
        estimate = (attitude.t, np.full((n, 3), np.nan), np.full((n, 3), np.nan),
                    attitude.value[:, 2])
    t, pos, vel, heading = estimate
    end_s = float(max(t[-1], attitude.t[-1] if attitude is not None else t[-1]))
    position_sp, yaw_sp, source = r.setpoint(t)
    thrust, torque = r.actuation()
    initial, changes = r.parameters()
    return FlightLog(
        source=path, kind=kind, t=t, position=pos, velocity=vel,
        position_setpoint=position_sp, yaw=heading, yaw_setpoint=yaw_sp,
        airborne_intervals=r.airborne(), attitude=attitude, quaternion=quaternion,
        rates=r.rates(), thrust=thrust, torque=torque, tracking=None, modes=r.modes(end_s),
        parameters=initial, parameter_changes=changes, events=r.events(),
        metadata=r.metadata(), setpoint_source=source, unavailable=r.unavailable)
