"""What the fit reads: :class:`IdentificationData`, from a PX4 ULog or one of the app's MCAP
recordings.

Time is seconds since the log's start (a ULog's first timestamp; a recording's ``t_s``).
Frames: body FRD, world NED, quaternions (w, x, y, z) body -> NED; SI units; commands are
PX4's normalized ones.

From a PX4 ULog (pyulog), instance 0 of each topic:

    sensor_combined           gyro_rad[i] (raw gyro), accelerometer_m_s2[i] (specific force)
    vehicle_angular_velocity  xyz[i]: the controller's filtered rates (the gyro when there is
                              no sensor_combined)
    vehicle_torque_setpoint   xyz[i], normalized [-1, 1] (else actuator_controls_0 0..2)
    vehicle_thrust_setpoint   -xyz[2], normalized [0, 1] (else actuator_controls_0 3)
    actuator_motors           control[i] in [0, 1], CA_ROTOR_COUNT of them; else
                              actuator_outputs output[i] mapped through PWM_MAIN_MINi/MAXi
                              (or PWM_MIN/PWM_MAX) for the outputs whose PWM_MAIN_FUNCi is a
                              motor (101 + i)
    vehicle_attitude          q[0..3]
    vehicle_local_position    x, y, z, vx, vy, vz; eph, epv, evh, evv (the EKF's own accuracy)
    vehicle_land_detected     landed (else vehicle_status arming_state: armed = airborne)
    vehicle_status            vehicle_type (1 rotary wing, 2 fixed wing, 3 rover), is_vtol,
                              is_rotary_wing (old logs)
    hover_thrust_estimate     hover_thrust (PX4's own estimate, for comparison only)
    parameters                CA_*, THR_MDL_FAC, MPC_THR_HOVER, PWM_*, IMU_GYRO_CUTOFF,
                              MAV_TYPE (values at the log's start)

Never read: ``*_groundtruth`` topics and SIH_* parameters (a simulator's truth; a real
airframe has neither).

From an MCAP recording (the app's ``fly``; read-only through
:func:`rcac_companion.records.mcap_scan.scan_mcap`): ``/samples/imu`` (t_s, gx_rad_s..,
ax_m_s2..), ``/samples/motors`` (t_s, u0..u{n-1}), ``/samples/attitude_setpoint`` (t_s, qw..qz,
roll/pitch/yaw_rate_rad_s, thrust), ``/samples/state`` (position, velocity, quaternion, body
rates), ``/flight_mode`` (in_air) and ``/parameters`` (any set: the CA_* and hover thrust if
the recording has them).
"""

from __future__ import annotations

import contextlib
import gzip
import io
import json
import math
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rcac_companion.errors import RcacError
from rcac_companion.records.flight_log import MCAP_MAGIC, ULOG_MAGIC, intervals_from_flags


class IdentificationError(RcacError, ValueError):
    """A log the fit cannot use, or a fit that cannot be written (one line)."""


ULOG_TOPICS = (
    "sensor_combined", "vehicle_angular_velocity", "vehicle_torque_setpoint",
    "vehicle_thrust_setpoint", "actuator_controls_0", "actuator_motors", "actuator_outputs",
    "vehicle_attitude", "vehicle_local_position", "vehicle_land_detected", "vehicle_status",
    "hover_thrust_estimate",
)

# the app's identification channels (columns as the recorder writes them)
IMU_TOPIC, MOTORS_TOPIC, ATTITUDE_SP_TOPIC = ("/samples/imu", "/samples/motors",
                                              "/samples/attitude_setpoint")
IMU_KEYS = ("t_s", "gx_rad_s", "gy_rad_s", "gz_rad_s", "ax_m_s2", "ay_m_s2", "az_m_s2")
ATTITUDE_SP_KEYS = ("t_s", "qw", "qx", "qy", "qz", "roll_rate_rad_s", "pitch_rate_rad_s",
                    "yaw_rate_rad_s", "thrust")
STATE_KEYS = ("t_s", "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s", "qw", "qx", "qy", "qz",
              "p_rad_s", "q_rad_s", "r_rad_s")
MAX_ROTORS = 12

# MAV_TYPE values (MAVLink common.xml) and PX4's CA_AIRFRAME values that are not multirotors
_MAV_TYPE_OTHER = {1: "fixed-wing", 10: "rover", 11: "boat", 12: "submarine",
                   19: "VTOL", 20: "VTOL", 21: "VTOL", 22: "VTOL", 23: "VTOL", 24: "VTOL",
                   25: "VTOL", 4: "helicopter"}
_CA_AIRFRAME_OTHER = {1: "fixed-wing", 2: "VTOL", 3: "VTOL", 4: "VTOL", 5: "rover",
                      6: "rover", 9: "helicopter", 10: "helicopter", 11: "helicopter"}
_VEHICLE_TYPE = {1: "multirotor", 2: "fixed-wing", 3: "rover"}


@dataclass(frozen=True)
class Series:
    """Samples of one signal: ``t`` (m,) [s since the log's start], ``values`` (m, k)."""

    t: np.ndarray
    values: np.ndarray

    @property
    def rate_hz(self) -> float:
        """Median sample rate [Hz] (0 for fewer than two samples)."""
        if self.t.size < 2:
            return 0.0
        dt = float(np.median(np.diff(self.t)))
        return 1.0 / dt if dt > 0 else 0.0

    def finite(self) -> Series:
        """The samples whose values are all finite, in time order."""
        keep = np.all(np.isfinite(self.values), axis=1) & np.isfinite(self.t)
        order = np.argsort(self.t[keep], kind="stable")
        return Series(self.t[keep][order], self.values[keep][order])


@dataclass
class IdentificationData:
    """Everything the fit reads from one log (module docstring: where each comes from).

    Attributes:
        source: the log file; kind: ``ulog`` or ``mcap``.
        gyro: raw body rates [rad/s, FRD]; gyro_source names the topic.
        accel: specific force [m/s^2, FRD] (about (0, 0, -g) in hover).
        rates: the rates the controller used (filtered) [rad/s, FRD], or None.
        torque: normalized torque setpoint (roll, pitch, yaw), or None.
        thrust: normalized collective thrust setpoint [0, 1] (one column), or None.
        motors: normalized motor commands [0, 1], PX4 motor order, or None.
        attitude: quaternion (w, x, y, z) body -> NED.
        velocity: estimated velocity NED [m/s]; position: NED [m].
        accuracy: the EKF's eph, epv [m], evh, evv [m/s] (ULog), or None.
        hover_thrust_estimate: PX4's own hover thrust estimate (one column), or None.
        airborne: (start, end) intervals [s] in the air.
        parameters: PX4 parameters at the log's start (name -> value).
        vehicle_type: ``multirotor``, ``fixed-wing``, ``rover``, ``VTOL``, ... or ``unknown``.
        rotor_count: CA_ROTOR_COUNT, else the number of motor columns, else None.
        duration_s: the log's length [s].
        notes: what was missing or substituted, one line each.
    """

    source: Path
    kind: str
    gyro: Series | None = None
    gyro_source: str = ""
    accel: Series | None = None
    rates: Series | None = None
    torque: Series | None = None
    thrust: Series | None = None
    motors: Series | None = None
    motors_source: str = ""
    attitude: Series | None = None
    velocity: Series | None = None
    position: Series | None = None
    accuracy: Series | None = None
    hover_thrust_estimate: Series | None = None
    airborne: list[tuple[float, float]] = field(default_factory=list)
    parameters: dict[str, float] = field(default_factory=dict)
    vehicle_type: str = "unknown"
    rotor_count: int | None = None
    duration_s: float = 0.0
    notes: list[str] = field(default_factory=list)

    def airborne_s(self) -> float:
        """Time in the air within the log [s]."""
        total = 0.0
        for a, b in self.airborne:
            total += max(0.0, min(b, self.duration_s) - max(a, 0.0))
        return total


def load_identification_data(path: Path) -> IdentificationData:
    """Read a PX4 ULog (also ``.ulg.gz``) or an MCAP recording, told apart by their first
    bytes.

    Raises:
        IdentificationError: one line, for a missing, unreadable or unknown file.
    """
    path = Path(path)
    if path.is_dir():
        raise IdentificationError(f"{path}: is a folder, not a flight log")
    try:
        with path.open("rb") as f:
            head = f.read(8)
    except FileNotFoundError:
        raise IdentificationError(f"{path}: no such file") from None
    except OSError as exc:
        raise IdentificationError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if head.startswith(ULOG_MAGIC):
        return read_ulog_data(path)
    if head.startswith(MCAP_MAGIC):
        return read_mcap_data(path)
    if head.startswith(b"\x1f\x8b"):
        with tempfile.TemporaryDirectory() as tmp:
            inner = Path(tmp) / (path.name[:-3] if path.name.endswith(".gz") else "log")
            try:
                with gzip.open(path, "rb") as src, open(inner, "wb") as dst:
                    shutil.copyfileobj(src, dst)
            except (OSError, EOFError) as exc:
                raise IdentificationError(f"{path}: damaged gzip file ({exc})") from None
            data = load_identification_data(inner)
        data.source = path
        return data
    if not head:
        raise IdentificationError(f"{path}: empty file")
    raise IdentificationError(f"{path}: neither a PX4 ULog nor an MCAP recording")


# -- ULog -------------------------------------------------------------------------------------


def _columns(d: dict, names: list[str]) -> np.ndarray | None:
    if not all(n in d for n in names):
        return None
    return np.column_stack([np.asarray(d[n], dtype=float) for n in names])


def read_ulog_data(path: Path) -> IdentificationData:
    """:class:`IdentificationData` of a PX4 ULog (see the module docstring)."""
    from pyulog import ULog

    captured = io.StringIO()
    try:
        with contextlib.redirect_stdout(captured), contextlib.redirect_stderr(captured):
            ulog = ULog(str(path), message_name_filter_list=list(ULOG_TOPICS))
    except MemoryError:
        raise
    except Exception as exc:  # a damaged file can raise anything inside the parser
        reason = str(exc).strip() or type(exc).__name__
        raise IdentificationError(f"{path}: not a readable PX4 ULog ({reason})") from None
    t0 = ulog.start_timestamp
    topics: dict[str, dict] = {}
    for d in ulog.data_list:
        if d.multi_id == 0 and d.name not in topics and len(d.data.get("timestamp", ())):
            topics[d.name] = d.data
    params = {k: float(v) for k, v in ulog.initial_parameters.items()
              if not k.startswith("SIH_")}
    data = IdentificationData(source=path, kind="ulog", parameters=params,
                              duration_s=(ulog.last_timestamp - t0) / 1e6)

    def time(d: dict) -> np.ndarray:
        return (np.asarray(d["timestamp"], dtype=np.int64) - t0) / 1e6

    def series(name: str, fields: list[str], scale: float = 1.0) -> Series | None:
        d = topics.get(name)
        v = None if d is None else _columns(d, fields)
        return None if v is None else Series(time(d), scale * v).finite()

    sc = topics.get("sensor_combined")
    if sc is not None:
        data.gyro = series("sensor_combined", [f"gyro_rad[{i}]" for i in range(3)])
        data.gyro_source = "sensor_combined"
        data.accel = series("sensor_combined", [f"accelerometer_m_s2[{i}]" for i in range(3)])
    data.rates = series("vehicle_angular_velocity", [f"xyz[{i}]" for i in range(3)])
    if data.gyro is None and data.rates is not None:
        data.gyro, data.gyro_source = data.rates, "vehicle_angular_velocity"
        data.notes.append("no sensor_combined: the gyro is vehicle_angular_velocity (PX4's "
                          "filtered rates)")
    if data.accel is None:
        data.notes.append("no sensor_combined: no accelerometer, thrust and drag not fitted")
    data.torque = series("vehicle_torque_setpoint", [f"xyz[{i}]" for i in range(3)])
    thrust = series("vehicle_thrust_setpoint", ["xyz[2]"], scale=-1.0)
    data.thrust = thrust
    if data.torque is None or data.thrust is None:
        ac = topics.get("actuator_controls_0")
        if ac is not None:
            if data.torque is None:
                data.torque = series("actuator_controls_0", [f"control[{i}]" for i in range(3)])
            if data.thrust is None:
                data.thrust = series("actuator_controls_0", ["control[3]"])
    data.attitude = series("vehicle_attitude", [f"q[{i}]" for i in range(4)])
    data.position = series("vehicle_local_position", ["x", "y", "z"])
    data.velocity = series("vehicle_local_position", ["vx", "vy", "vz"])
    data.accuracy = series("vehicle_local_position", ["eph", "epv", "evh", "evv"])
    data.hover_thrust_estimate = series("hover_thrust_estimate", ["hover_thrust"])
    count = params.get("CA_ROTOR_COUNT")
    data.rotor_count = int(count) if count is not None and 0 < count <= MAX_ROTORS else None
    _ulog_motors(data, topics, time)
    _ulog_vehicle_type(data, topics)
    _ulog_airborne(data, topics, time)
    return data


def _ulog_motors(data: IdentificationData, topics: dict, time) -> None:
    am = topics.get("actuator_motors")
    n = data.rotor_count
    if am is not None:
        if n is None:  # columns that ever hold a number
            n = sum(1 for i in range(MAX_ROTORS) if f"control[{i}]" in am
                    and np.isfinite(np.asarray(am[f"control[{i}]"], dtype=float)).any())
        cols = _columns(am, [f"control[{i}]" for i in range(n)]) if n else None
        if cols is not None:
            data.motors = Series(time(am), cols).finite()
            data.motors_source = "actuator_motors"
            data.rotor_count = n
            return
    ao = topics.get("actuator_outputs")
    if ao is None:
        return
    p = data.parameters
    outputs = []
    for j in range(16):  # output j (PWM_MAIN_FUNC{j+1}) drives motor func - 101
        func = p.get(f"PWM_MAIN_FUNC{j + 1}")
        if func is not None and 101 <= func < 101 + MAX_ROTORS:
            outputs.append((int(func) - 101, j))
    if not outputs and n and "PWM_MIN" in p:  # old logs: the first n outputs are the motors
        outputs = [(i, i) for i in range(n)]
    outputs.sort()
    if not outputs or [m for m, _ in outputs] != list(range(len(outputs))):
        data.notes.append("actuator_outputs without a motor mapping (PWM_MAIN_FUNCi): not "
                          "used")
        return
    cols = []
    for _, j in outputs:
        lo = p.get(f"PWM_MAIN_MIN{j + 1}", p.get("PWM_MIN"))
        hi = p.get(f"PWM_MAIN_MAX{j + 1}", p.get("PWM_MAX"))
        key = f"output[{j}]"
        if lo is None or hi is None or not hi > lo or key not in ao:
            data.notes.append(f"actuator_outputs {key}: no PWM limits, not used")
            return
        cols.append((np.asarray(ao[key], dtype=float) - lo) / (hi - lo))
    data.motors = Series(time(ao), np.clip(np.column_stack(cols), 0.0, 1.0)).finite()
    data.motors_source = "actuator_outputs (PWM through PWM_MAIN_MIN/MAX)"
    data.rotor_count = data.rotor_count or len(cols)


def _ulog_vehicle_type(data: IdentificationData, topics: dict) -> None:
    p = data.parameters
    st = topics.get("vehicle_status")
    kind = None
    if st is not None:
        if "is_vtol" in st and np.any(np.asarray(st["is_vtol"]) != 0):
            kind = "VTOL"
        elif "vehicle_type" in st:
            kind = _VEHICLE_TYPE.get(int(np.asarray(st["vehicle_type"])[-1]))
        elif "is_rotary_wing" in st:
            kind = "multirotor" if np.any(np.asarray(st["is_rotary_wing"]) != 0) else None
    mav = p.get("MAV_TYPE")
    ca = p.get("CA_AIRFRAME")
    if mav is not None and int(mav) in _MAV_TYPE_OTHER:
        kind = _MAV_TYPE_OTHER[int(mav)]
    elif ca is not None and int(ca) in _CA_AIRFRAME_OTHER:
        kind = _CA_AIRFRAME_OTHER[int(ca)]
    data.vehicle_type = kind or ("multirotor" if mav is not None else "unknown")


def _ulog_airborne(data: IdentificationData, topics: dict, time) -> None:
    ld = topics.get("vehicle_land_detected")
    if ld is not None and "landed" in ld:
        data.airborne = intervals_from_flags(time(ld), np.asarray(ld["landed"]) == 0)
    else:
        st = topics.get("vehicle_status")
        if st is not None and "arming_state" in st:
            data.airborne = intervals_from_flags(time(st), np.asarray(st["arming_state"]) == 2)
            data.notes.append("no vehicle_land_detected: armed time counted as airborne")
    data.airborne = [(max(a, 0.0), min(b, data.duration_s)) for a, b in data.airborne
                     if min(b, data.duration_s) > max(a, 0.0)]


# -- MCAP -------------------------------------------------------------------------------------


def _sample_keys(scan, topic: str) -> tuple[str, ...] | None:
    """The column names of a sample channel, from its first batch."""
    msgs = scan.messages.get(topic) or []
    for _, payload in msgs[:3]:
        try:
            doc = json.loads(payload)
        except (ValueError, UnicodeDecodeError):
            continue
        if isinstance(doc, dict) and "t_s" in doc:
            return tuple(k for k in doc if k != "count")
    return None


def read_mcap_data(path: Path) -> IdentificationData:
    """:class:`IdentificationData` of one of the app's MCAP recordings."""
    from rcac_companion.records.flight_log import FlightLogError
    from rcac_companion.records.mcap_reader import _view_docs, sample_columns
    from rcac_companion.records.mcap_scan import scan_mcap

    topics = {IMU_TOPIC, MOTORS_TOPIC, ATTITUDE_SP_TOPIC, "/samples/state", "/flight_mode",
              "/parameters"}
    try:
        scan = scan_mcap(path, topics)
    except FlightLogError as exc:
        raise IdentificationError(str(exc)) from None
    data = IdentificationData(source=path, kind="mcap")
    if not scan.complete:
        data.notes.append("unfinished recording: the complete chunks are read")

    def cols(topic: str, keys: tuple[str, ...]) -> dict[str, np.ndarray] | None:
        c = sample_columns(scan, topic, keys)
        return c if c["t_s"].size else None

    def stack(c: dict, keys) -> Series:
        return Series(c["t_s"], np.column_stack([c[k] for k in keys])).finite()

    imu = cols(IMU_TOPIC, IMU_KEYS)
    if imu is not None:
        data.gyro, data.gyro_source = stack(imu, IMU_KEYS[1:4]), IMU_TOPIC
        data.accel = stack(imu, IMU_KEYS[4:7])
    state = cols("/samples/state", STATE_KEYS)
    if state is not None:
        data.position = stack(state, STATE_KEYS[1:4])
        data.velocity = stack(state, STATE_KEYS[4:7])
        data.attitude = stack(state, STATE_KEYS[7:11])
        rates = stack(state, STATE_KEYS[11:14])
        data.rates = rates if rates.t.size else None
    if data.gyro is None and data.rates is not None:
        data.gyro, data.gyro_source = data.rates, "/samples/state"
        data.notes.append(f"no {IMU_TOPIC}: the gyro is the body rates of /samples/state")
    keys = _sample_keys(scan, MOTORS_TOPIC)
    if keys is not None:
        motor_keys = [f"u{i}" for i in range(MAX_ROTORS) if f"u{i}" in keys]
        m = cols(MOTORS_TOPIC, ("t_s", *motor_keys))
        if m is not None and motor_keys:
            data.motors = stack(m, motor_keys)
            data.motors_source = MOTORS_TOPIC
            data.rotor_count = len(motor_keys)
    sp = cols(ATTITUDE_SP_TOPIC, ATTITUDE_SP_KEYS)
    if sp is not None:
        data.thrust = stack(sp, ("thrust",))
    for _, doc in _view_docs(scan, "/parameters"):
        values = doc.get("values") if isinstance(doc, dict) else None
        if isinstance(values, dict):
            for k, v in values.items():
                if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
                    data.parameters.setdefault(str(k), float(v))
    count = data.parameters.get("CA_ROTOR_COUNT")
    if count is not None and data.rotor_count is None and 0 < count <= MAX_ROTORS:
        data.rotor_count = int(count)
    data.vehicle_type = "multirotor"  # fly flies multirotors only
    ends = [s.t[-1] for s in (data.gyro, data.motors, data.position) if s is not None and
            s.t.size]
    data.duration_s = float(max(ends)) if ends else 0.0
    modes = [(d.get("t_s"), bool(d.get("in_air"))) for _, d in _view_docs(scan, "/flight_mode")
             if isinstance(d, dict) and isinstance(d.get("t_s"), int | float)]
    if modes:
        modes.sort()
        t = np.array([m[0] for m in modes], dtype=float)
        data.airborne = [(max(a, 0.0), min(b, data.duration_s)) for a, b in
                         intervals_from_flags(t, np.array([m[1] for m in modes]))
                         if min(b, data.duration_s) > max(a, 0.0)]
    else:
        data.airborne = [(0.0, data.duration_s)]
        data.notes.append("no /flight_mode channel: the whole recording counted as airborne")
    return data
