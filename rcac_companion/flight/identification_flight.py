"""The identification flight (``rcac-companion fly identify``): take off, hold, excite each
axis in turn with small inputs through offboard attitude setpoints, recentre between axes in
position offboard, land; everything the fit needs recorded at the rate it needs.

The excitation (pure functions, :func:`schedule` and :func:`command_at`): after a hold of
``hold_s`` in position offboard (where the hover thrust is measured from the motor outputs),
one window per axis, each followed by ``recentre_s`` of PX4's own position hold at the
hold point:

- **roll, pitch**: attitude setpoints, a 3-2-1-1 multi-step and its mirror image
  (+3 -2 +1 -1 -3 +2 -1 +1 widths: zero mean and zero net tilt, so the vehicle does not
  run off) for each of ``widths_s``, ``attitude_deg`` high, on top of a gentle position hold
  the companion closes itself (tilt from the position error, at most OUTER_TILT_MAX_DEG) and an
  altitude hold (thrust from the height error about the measured hover thrust); or a short
  chirp (``kind="chirp"``, CHIRP_HZ, the same amplitude);
- **yaw**: the same on the yaw angle, ``yaw_deg`` high;
- **thrust**: multi-steps of ``thrust_fraction`` of the hover thrust on the altitude hold
  (level attitude), widths ``thrust_widths_s``;
- **altitude**: PX4's own position control, a step of ``altitude_step_m`` up for
  ``altitude_step_s`` and back;
- **drag**: PX4's own position control, ``move_m`` north and back, then east and back, the
  setpoint moving smoothly (a half cosine) at up to ``move_speed_m_s`` with that velocity as
  feed-forward (the linear
  drag's speed; without it PX4's position loop lags a metre and more behind the ramp).

Every attitude command is kept within ``0.5 * tilt_limit_deg`` (excitation plus position
hold), and the flight aborts (Hold, land: the rules of
:class:`~rcac_companion.flight.offboard_flight.OffboardFlight`) when the measured tilt
passes ``tilt_limit_deg``, besides the link, geofence, tracking error (drift from the hold
point) and stop-request aborts the other missions have. The schedule and the take-off and
landing are kept within MAX_FLIGHT_TIME_S of flight (:meth:`ExcitationPlan.check`).

Stream rates (:class:`StreamRates`): MAV_CMD_SET_MESSAGE_INTERVAL for IDENTIFICATION_RATES_HZ
on the flight's link before take-off (real PX4 v1.15.2 SITL achieved HIGHRES_IMU 123.5 Hz,
ACTUATOR_OUTPUT_STATUS 98.8 Hz, ATTITUDE 238 Hz of those asks:
``../shared/data/px4-sitl/offboard-attitude/README.md``), put back to the autopilot's
defaults (interval 0) after landing or after an abort, whenever the link allows; each ACK is
reported. What arrives is recorded through the flight's observers (the recorder's
``imu``, ``motors``, ``attitude_setpoint``): HIGHRES_IMU (gyro, specific force, stamped with
its own ``time_usec``), ACTUATOR_OUTPUT_STATUS or else SERVO_OUTPUT_RAW (the motor outputs,
normalized to [0, 1] through PWM_MAIN_MINi/MAXi, or as they are when already in [0, 1];
stamped with their ``time_usec``), and every attitude setpoint sent. The airframe's
parameters the fit reads (CA_*, MPC_THR_HOVER, THR_MDL_FAC, IMU_GYRO_CUTOFF, PWM_MAIN_*)
are read before take-off and recorded as a ``flown`` parameter set.

Units: degrees where MAVSDK's setpoints take them (``attitude_deg``, ``yaw_deg``), metres,
seconds of flight time (the vehicle's clock), thrust normalized [0, 1] as PX4's.
"""

from __future__ import annotations

import asyncio
import json
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from rcac_companion.errors import RcacError
from rcac_companion.flight.connection import destroy_plugin
from rcac_companion.flight.offboard_flight import (
    FlightAbort,
    FlightOutcome,
    FlightPlan,
    OffboardFlight,
)

MAX_FLIGHT_TIME_S = 90.0
OUTER_TILT_MAX_DEG = 3.0
G = 9.80665
KINDS = ("multistep", "chirp")
CHIRP_HZ = (0.5, 6.0)
# take-off and landing, as PX4 v1.15 flies them (MPC_TKO_SPEED 1.5 m/s, MPC_LAND_SPEED 0.7 m/s
# below MPC_LAND_ALT2, landing detection about 2 s): flight time estimated before take-off
TAKEOFF_SPEED_M_S, LAND_SPEED_M_S, TAKEOFF_SETTLE_S, LAND_DETECT_S = 1.5, 0.7, 2.0, 3.0

# MAVLink message -> (id, rate asked [Hz]) for the flight
IDENTIFICATION_RATES_HZ = {
    "HIGHRES_IMU": (105, 250.0),
    "ACTUATOR_OUTPUT_STATUS": (375, 200.0),
    "ATTITUDE_QUATERNION": (31, 100.0),
    "ATTITUDE": (30, 50.0),
    "LOCAL_POSITION_NED": (32, 50.0),
    "SERVO_OUTPUT_RAW": (36, 100.0),
}
FALLBACKS = {"SERVO_OUTPUT_RAW": "ACTUATOR_OUTPUT_STATUS"}  # asked only if that one is not
AIRFRAME_PARAMETERS = ("CA_ROTOR_COUNT", "MPC_THR_HOVER", "THR_MDL_FAC", "IMU_GYRO_CUTOFF",
                       "MAV_TYPE", "CA_AIRFRAME")


# ------------------------------------------------------------------------ the excitation
@dataclass(frozen=True)
class ExcitationPlan:
    """The identification's inputs (module docstring).

    Attributes:
        attitude_deg: roll and pitch step height [deg].
        yaw_deg: yaw step height [deg].
        thrust_fraction: thrust step height, a fraction of the hover thrust.
        widths_s: the multi-steps' step widths for roll, pitch and yaw [s].
        thrust_widths_s: the thrust multi-steps' widths [s].
        gap_s: level flight between two multi-steps [s].
        lead_s: level flight at the start and end of every window [s].
        hold_s: the first hold, where the hover thrust is measured [s].
        recentre_s: PX4's position hold after each axis [s].
        altitude_step_m, altitude_step_s: the altitude step (0: none) [m, s].
        move_m, move_speed_m_s, move_hold_s: the horizontal moves for the drag (0: none):
            north and back, then east and back, at that speed, holding between [m, m/s, s].
        tilt_limit_deg: abort above this measured tilt [deg]; commands stay within half.
        kind: ``multistep`` or ``chirp`` for roll, pitch and yaw.
        chirp_s: a chirp window's length [s].
        altitude_m: the height of the flight above home [m].
        axes: the axes excited, in order.
    """

    attitude_deg: float = 6.0
    yaw_deg: float = 12.0
    thrust_fraction: float = 0.12
    widths_s: tuple[float, ...] = (0.06, 0.12, 0.24)
    thrust_widths_s: tuple[float, ...] = (0.15, 0.3)
    gap_s: float = 0.4
    lead_s: float = 0.4
    hold_s: float = 2.5
    recentre_s: float = 2.5
    altitude_step_m: float = 0.5
    altitude_step_s: float = 2.5
    move_m: float = 4.0
    move_speed_m_s: float = 2.0
    move_hold_s: float = 0.5
    tilt_limit_deg: float = 20.0
    kind: str = "multistep"
    chirp_s: float = 6.0
    altitude_m: float = 3.0
    axes: tuple[str, ...] = ("roll", "pitch", "yaw", "thrust")

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise RcacError(f"excitation kind must be one of {', '.join(KINDS)}, got "
                            f"{self.kind!r}")
        if not 5.0 <= self.tilt_limit_deg <= 45.0:
            raise RcacError(f"tilt limit must be in [5, 45] deg, got {self.tilt_limit_deg:g}")
        if not 0.0 < self.attitude_deg + OUTER_TILT_MAX_DEG <= 0.5 * self.tilt_limit_deg:
            raise RcacError(f"roll/pitch excitation {self.attitude_deg:g} deg (plus "
                            f"{OUTER_TILT_MAX_DEG:g} deg of position hold) must be within half "
                            f"the tilt limit ({0.5 * self.tilt_limit_deg:g} deg)")
        if not 0.0 < self.yaw_deg <= 30.0:
            raise RcacError(f"yaw excitation must be in (0, 30] deg, got {self.yaw_deg:g}")
        if not 0.0 < self.thrust_fraction <= 0.3:
            raise RcacError(f"thrust excitation must be in (0, 0.3] of the hover thrust, got "
                            f"{self.thrust_fraction:g}")
        for name in ("widths_s", "thrust_widths_s"):
            widths = getattr(self, name)
            if not widths or not all(0.01 <= w <= 1.0 for w in widths):
                raise RcacError(f"{name}: widths in [0.01, 1] s, got {widths}")
        unknown = [a for a in self.axes if a not in ("roll", "pitch", "yaw", "thrust")]
        if unknown or len(set(self.axes)) != len(self.axes) or not self.axes:
            raise RcacError(f"axes: each of roll, pitch, yaw, thrust at most once, got "
                            f"{self.axes}")
        if not (0.0 <= self.altitude_step_m <= 2.0 and 1.0 <= self.altitude_m <= 20.0):
            raise RcacError(f"altitude {self.altitude_m:g} m must be in [1, 20] and its step "
                            f"{self.altitude_step_m:g} m in [0, 2]")
        if not (0.0 <= self.move_m <= 10.0 and 0.3 <= self.move_speed_m_s <= 3.0
                and 0.0 <= self.move_hold_s <= 5.0):
            raise RcacError(f"horizontal moves: {self.move_m:g} m in [0, 10], "
                            f"{self.move_speed_m_s:g} m/s in [0.3, 3], holds in [0, 5] s")
        if self.altitude_step_m >= self.altitude_m - 0.5 + 1e-9 and self.altitude_step_m:
            raise RcacError("the altitude step must leave 0.5 m above the ground")

    def estimated_flight_s(self) -> float:
        """Flight time from take-off to the landing detected [s]: climb, the schedule,
        descent, as PX4's defaults fly them."""
        climb = self.altitude_m / TAKEOFF_SPEED_M_S + TAKEOFF_SETTLE_S
        descend = self.altitude_m / LAND_SPEED_M_S + LAND_DETECT_S
        return climb + schedule(self)[-1].end_s + descend

    def check(self, max_flight_s: float = MAX_FLIGHT_TIME_S) -> None:
        """Refuse a plan whose flight would be longer than ``max_flight_s``."""
        est = self.estimated_flight_s()
        if est > max_flight_s:
            raise RcacError(f"the identification flight would take about {est:.0f} s, more "
                            f"than {max_flight_s:g} s: fewer or narrower steps")


@dataclass(frozen=True)
class Window:
    """One part of the schedule: ``name`` (hold, roll, pitch, yaw, thrust, altitude,
    recentre), ``mode`` ``position`` (PX4's position hold) or ``attitude`` (the companion's
    attitude setpoints), from ``start_s`` to ``end_s`` after the excitation starts [s]."""

    name: str
    mode: str
    start_s: float
    end_s: float

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


def multistep(tau: float, width: float) -> float:
    """A 3-2-1-1 multi-step followed by its mirror image (+1 for 3 widths, -1 for 2, +1, -1,
    then -1 for 3, +1 for 2, -1, +1): 14 widths, zero mean; 0 outside [0, 14 widths)."""
    k = tau / width
    if not 0.0 <= k < 14.0:
        return 0.0
    first = 1.0 if k % 7.0 < 3.0 else -1.0 if k % 7.0 < 5.0 else 1.0 if k % 7.0 < 6.0 else -1.0
    return first if k < 7.0 else -first


def chirp(tau: float, length_s: float, f0_hz: float = CHIRP_HZ[0],
          f1_hz: float = CHIRP_HZ[1]) -> float:
    """A linear chirp from ``f0_hz`` to ``f1_hz`` over ``length_s``, faded in and out over
    its first and last 10 % (a cosine taper); 0 outside [0, length_s)."""
    if not 0.0 <= tau < length_s:
        return 0.0
    phase = 2.0 * math.pi * (f0_hz * tau + 0.5 * (f1_hz - f0_hz) * tau * tau / length_s)
    edge = 0.1 * length_s
    taper = 1.0
    if tau < edge:
        taper = 0.5 - 0.5 * math.cos(math.pi * tau / edge)
    elif tau > length_s - edge:
        taper = 0.5 - 0.5 * math.cos(math.pi * (length_s - tau) / edge)
    return taper * math.sin(phase)


def _train_length(widths: tuple[float, ...], gap_s: float) -> float:
    return sum(14.0 * w for w in widths) + gap_s * (len(widths) - 1)


def train(tau: float, widths: tuple[float, ...], gap_s: float) -> float:
    """The multi-steps of ``widths`` one after the other, ``gap_s`` apart (unit height)."""
    start = 0.0
    for w in widths:
        if tau < start + 14.0 * w:
            return multistep(tau - start, w)
        start += 14.0 * w + gap_s
    return 0.0


def _axis_length(plan: ExcitationPlan, axis: str) -> float:
    if axis == "thrust":
        body = _train_length(plan.thrust_widths_s, plan.gap_s)
    elif plan.kind == "chirp":
        body = plan.chirp_s
    else:
        body = _train_length(plan.widths_s, plan.gap_s)
    return body + 2.0 * plan.lead_s


def schedule(plan: ExcitationPlan) -> tuple[Window, ...]:
    """The windows of the excitation, back to back from 0 (module docstring)."""
    out = [Window("hold", "position", 0.0, plan.hold_s)]

    def add(name: str, mode: str, length: float) -> None:
        t = out[-1].end_s
        out.append(Window(name, mode, t, t + length))

    for axis in plan.axes:
        add(axis, "attitude", _axis_length(plan, axis))
        add("recentre", "position", plan.recentre_s)
    if plan.altitude_step_m > 0.0:
        add("altitude", "position", 2.0 * plan.altitude_step_s)
    if plan.move_m > 0.0:
        add("drag", "position", 4.0 * _leg_s(plan))
    return tuple(out)


def _move_s(plan: ExcitationPlan) -> float:
    """One move's duration [s]: a half cosine of ``move_m`` peaking at ``move_speed_m_s``."""
    return math.pi * plan.move_m / (2.0 * plan.move_speed_m_s)


def _leg_s(plan: ExcitationPlan) -> float:
    return _move_s(plan) + plan.move_hold_s


def position_offset(plan: ExcitationPlan, window: Window, tau: float) -> np.ndarray:
    """The position setpoint's offset from the hold point [m, NED] ``tau`` seconds into a
    position window: the altitude step (up is -z), the drag window's moves (half cosines
    peaking at ``move_speed_m_s``: out north, back, out east, back, each followed by a
    hold; smooth, so that the velocity fed forward asks no jump in acceleration)."""
    out = np.zeros(3)
    if window.name == "altitude":
        out[2] = -excitation(plan, window, tau)
    elif window.name == "drag" and plan.move_m > 0.0:
        leg = _leg_s(plan)
        k = min(int(tau // leg), 3)
        x = min((tau - k * leg) / _move_s(plan), 1.0)
        along = 0.5 * plan.move_m * (1.0 - math.cos(math.pi * x))
        dist = along if k % 2 == 0 else plan.move_m - along
        out[0 if k < 2 else 1] = dist
    return out


def excitation(plan: ExcitationPlan, window: Window, tau: float) -> float:
    """The excitation of ``window`` at ``tau`` seconds into it: degrees for roll, pitch and
    yaw, a fraction of the hover thrust for thrust, metres up for altitude; 0 elsewhere."""
    body = tau - plan.lead_s
    if window.name in ("roll", "pitch", "yaw"):
        amp = plan.yaw_deg if window.name == "yaw" else plan.attitude_deg
        if plan.kind == "chirp":
            return amp * chirp(body, plan.chirp_s)
        return amp * train(body, plan.widths_s, plan.gap_s)
    if window.name == "thrust":
        return plan.thrust_fraction * train(body, plan.thrust_widths_s, plan.gap_s)
    if window.name == "altitude":
        return plan.altitude_step_m if 0.0 <= tau < plan.altitude_step_s else 0.0
    return 0.0


@dataclass
class HoldLoop:
    """The companion's gentle position and altitude hold under attitude setpoints.

    Horizontal: the acceleration ``-kp e - kd v`` (e the position error from the hold point,
    NED [m]) as a tilt, at most OUTER_TILT_MAX_DEG; vertical: thrust ``hover (1 + a_up / g)
    / cos(tilt)`` with ``a_up = kp_z e_z + kd_z v_z`` (NED down: below the point and sinking
    ask for more) and an integral that refines the hover thrust (``ki_z`` [1/s] of the
    relative thrust per metre-second). Thrust within [0.5, 1.5] x hover and [0.05, 0.95].
    """

    hover: float
    kp: float = 0.5
    kd: float = 1.0
    kp_z: float = 1.5
    kd_z: float = 2.0
    ki_z: float = 0.02

    def command(self, dt: float, pos: np.ndarray, vel: np.ndarray, hold: np.ndarray,
                yaw_rad: float) -> tuple[float, float, float]:
        """(roll, pitch [rad], thrust) holding ``hold`` (NED [m]) with the body at
        ``yaw_rad``; ``dt`` the time since the last command [s] (for the integral)."""
        e = pos - hold
        a_n = -self.kp * e[0] - self.kd * vel[0]
        a_e = -self.kp * e[1] - self.kd * vel[1]
        fwd = math.cos(yaw_rad) * a_n + math.sin(yaw_rad) * a_e
        right = -math.sin(yaw_rad) * a_n + math.cos(yaw_rad) * a_e
        lim = math.radians(OUTER_TILT_MAX_DEG)
        pitch = min(max(-math.atan2(fwd, G), -lim), lim)
        roll = min(max(math.atan2(right, G), -lim), lim)
        self.hover = min(max(self.hover * (1.0 + self.ki_z * e[2] * dt), 0.05), 0.95)
        a_up = self.kp_z * e[2] + self.kd_z * vel[2]
        thrust = self.hover * (1.0 + a_up / G) / (math.cos(roll) * math.cos(pitch))
        thrust = min(max(thrust, 0.5 * self.hover), 1.5 * self.hover)
        return roll, pitch, min(max(thrust, 0.05), 0.95)


def euler_to_quaternion(roll: float, pitch: float, yaw: float) -> tuple[float, ...]:
    """(w, x, y, z) body FRD -> NED of 3-2-1 Euler angles [rad]."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)


def tilt_deg(q) -> float:
    """The angle between body down and NED down of a quaternion (w, x, y, z) [deg]."""
    w, x, y, z = q
    c = 1.0 - 2.0 * (x * x + y * y)
    n = w * w + x * x + y * y + z * z
    return math.degrees(math.acos(min(max(c / n if n > 0 else 1.0, -1.0), 1.0)))


# ------------------------------------------------------------------------ stream rates
def command_long(command: int, *params: float) -> dict:
    """The fields of a COMMAND_LONG to the autopilot (system 1, component 1)."""
    p = [float(v) for v in params] + [0.0] * (7 - len(params))
    return {"target_system": 1, "target_component": 1, "command": int(command),
            "confirmation": 0, **{f"param{i + 1}": p[i] for i in range(7)}}


class StreamRates:
    """MAV_CMD_SET_MESSAGE_INTERVAL through MAVSDK's MavlinkDirect: raise the identification's
    streams, then put them back to the autopilot's defaults (interval 0).

    ``results`` maps each message to the MAV_RESULT of the ask (0 accepted), ``restored``
    those of the put-back (None before it, or without a link)."""

    SET_MESSAGE_INTERVAL = 511

    def __init__(self, direct, rates: dict[str, tuple[int, float]] | None = None,
                 timeout_s: float = 5.0) -> None:
        self.direct = direct
        self.rates = dict(IDENTIFICATION_RATES_HZ if rates is None else rates)
        self.timeout_s = timeout_s
        self.results: dict[str, int | None] = {}
        self.restored: dict[str, int | None] | None = None

    async def _set(self, msgid: int, interval_us: float) -> int | None:
        from mavsdk.plugins.mavlink_direct import MavlinkMessage

        msg = MavlinkMessage("COMMAND_LONG", 0, 0, 1, 1, json.dumps(command_long(
            self.SET_MESSAGE_INTERVAL, msgid, interval_us)))
        loop = asyncio.get_running_loop()
        try:
            ack = await asyncio.wait_for(loop.run_in_executor(None, self.direct.send_command,
                                                              msg), self.timeout_s)
            return int(json.loads(ack.fields_json).get("result", -1))
        except Exception:  # noqa: BLE001 - no answer: said as None
            return None

    async def raise_rates(self) -> dict[str, int | None]:
        """Ask each rate; a message in FALLBACKS only when the one it stands in for was not
        accepted (SERVO_OUTPUT_RAW for ACTUATOR_OUTPUT_STATUS)."""
        for name, (msgid, hz) in self.rates.items():
            instead_of = FALLBACKS.get(name)
            if instead_of is not None and self.results.get(instead_of) == 0:
                continue
            self.results[name] = await self._set(msgid, 1e6 / hz)
        return self.results

    async def restore(self) -> dict[str, int | None]:
        """Interval 0 (the autopilot's default) for every message asked for."""
        self.restored = {}
        for name in self.results:
            self.restored[name] = await self._set(self.rates[name][0], 0.0)
        return self.restored

    def report(self) -> dict:
        return {name: {"msgid": self.rates[name][0], "asked_hz": self.rates[name][1],
                       "result": self.results.get(name),
                       "restored": None if self.restored is None else self.restored.get(name)}
                for name in self.results}


def motor_outputs(values, count: int, parameters: dict[str, float]) -> np.ndarray | None:
    """Motor commands [0, 1] in PX4's motor order from an output message's values (PWM [us]
    or already normalized): motor i is the output whose PWM_MAIN_FUNCj is 101 + i (else
    output i), PWM through PWM_MAIN_MINj/MAXj (default 1000/2000 us). None if too few."""
    v = [float(x) for x in values]
    channels = []
    for i in range(count):
        j = next((j for j in range(16) if parameters.get(f"PWM_MAIN_FUNC{j + 1}") == 101 + i),
                 i)
        channels.append(j)
    if max(channels, default=-1) >= len(v):
        return None
    raw = np.array([v[j] for j in channels])
    if not np.all(np.isfinite(raw)):
        return None
    if np.all(np.abs(raw) <= 1.5):
        return np.clip(raw, 0.0, 1.0)
    lo = np.array([parameters.get(f"PWM_MAIN_MIN{j + 1}", 1000.0) for j in channels])
    hi = np.array([parameters.get(f"PWM_MAIN_MAX{j + 1}", 2000.0) for j in channels])
    return np.clip((raw - lo) / np.maximum(hi - lo, 1.0), 0.0, 1.0)


class _Streams:
    """HIGHRES_IMU and the motor outputs, received on MAVSDK's threads (MavlinkDirect
    callbacks) into queues that the flight loop empties."""

    def __init__(self, direct, count: int, parameters: dict[str, float],
                 servo: bool = False) -> None:
        self.direct, self.count, self.parameters = direct, count, parameters
        self.imu: deque = deque()
        self.motors: deque = deque()
        self.handles: list = []
        self.aos_seen = False
        self.counts = {"HIGHRES_IMU": 0, "ACTUATOR_OUTPUT_STATUS": 0}
        if servo:  # SERVO_OUTPUT_RAW only where ACTUATOR_OUTPUT_STATUS was refused
            self.counts["SERVO_OUTPUT_RAW"] = 0

    def start(self) -> None:
        for name in self.counts:
            self.handles.append(self.direct.subscribe_message(name, self._on_message))

    def stop(self) -> None:
        for h in self.handles:
            try:
                self.direct.unsubscribe_message(h)
            except Exception:  # noqa: BLE001 - closing must not fail
                pass
        self.handles = []

    def _on_message(self, msg, _user) -> None:
        try:
            f = json.loads(msg.fields_json)
        except ValueError:
            return
        name = msg.message_name
        self.counts[name] = self.counts.get(name, 0) + 1
        if name == "HIGHRES_IMU":
            self.imu.append((int(f["time_usec"]), (f["xgyro"], f["ygyro"], f["zgyro"]),
                             (f["xacc"], f["yacc"], f["zacc"])))
            return
        if name == "ACTUATOR_OUTPUT_STATUS":
            self.aos_seen = True
            values = f.get("actuator") or []
        elif self.aos_seen:
            return  # the better source is there
        else:
            values = [f.get(f"servo{i + 1}_raw", 0) for i in range(16)]
        u = motor_outputs(values, self.count, self.parameters)
        if u is not None:
            self.motors.append((int(f["time_usec"]), u))


async def airframe_parameters(autopilot, timeout_s: float = 30.0) -> dict[str, float]:
    """The airframe's parameters the fit reads (AIRFRAME_PARAMETERS, CA_ROTORi_*,
    PWM_MAIN_*), from one PARAM_REQUEST_LIST (MAVSDK's get_all_params: asking for names one
    by one costs retries and seconds for each name a PX4 build does not have); empty when
    the vehicle does not answer in time."""
    try:
        every = await asyncio.wait_for(autopilot.param.get_all_params(), timeout_s)
    except Exception:  # noqa: BLE001 - the flight goes on, the fit uses its base profile
        return {}
    values = {p.name: float(p.value) for p in [*every.int_params, *every.float_params]}
    keep = set(AIRFRAME_PARAMETERS)
    return {k: v for k, v in values.items() if k in keep or k.startswith(("CA_ROTOR",
                                                                           "PWM_MAIN_"))}


# ------------------------------------------------------------------------ the flight
@dataclass
class IdentificationOutcome(FlightOutcome):
    """A flight's outcome with the identification's own report (``extra``)."""

    extra: dict = field(default_factory=dict)


class IdentificationFlight(OffboardFlight):
    """Fly the identification (module docstring) on a connected autopilot.

    Args: as :class:`OffboardFlight`, and ``excitation_plan`` the plan of the inputs;
    ``log_path`` where the autopilot's ULog of the flight is downloaded after landing (None:
    not fetched); ``reboot_for_log``: when SDLOG_PROFILE had to be changed (PX4 reads it at
    boot only), reboot the vehicle before take-off so that this flight is logged with it
    (disarmed on the ground; otherwise the log keeps its old rates and is said to).

    The logging profile (:mod:`rcac_companion.flight.log_download`): the system
    identification and high-rate bits are added to SDLOG_PROFILE before the flight and the
    old value written back after it; the report's ``ulog`` says which log was fetched and
    whether it was logged with the identification profile (``profile_in_effect``).
    """

    # nothing is scored: the drift from the hold point is watched (an abort), not scored
    SCORED = False

    def __init__(self, autopilot, plan: FlightPlan, excitation_plan: ExcitationPlan,
                 observers=(), stop: asyncio.Event | None = None,
                 display: Callable | None = None, log_path=None,
                 reboot_for_log: bool = True) -> None:
        super().__init__(autopilot, plan, observers, stop, display)
        self.excitation = excitation_plan
        self.windows = schedule(excitation_plan)
        self.log_path = log_path
        self.reboot_for_log = reboot_for_log
        self.logging = None  # log_download.LoggingChange
        self.log_report: dict = {}
        self.rates: StreamRates | None = None
        self.streams: _Streams | None = None
        self.direct = None
        self.airframe: dict[str, float] = {}
        self.hover_thrust: float | None = None
        self.hover_from = ""
        self.hold_loop: HoldLoop | None = None
        self.flown_windows: list[dict] = []
        self.max_tilt_deg = 0.0
        self.airborne_at: float | None = None
        self.landed_at: float | None = None
        self.attitude_setpoints = 0
        self.samples_in = {"imu": 0, "motors": 0}
        self.sample_span = {"imu": [math.inf, -math.inf], "motors": [math.inf, -math.inf]}
        self._last_att_t: float | None = None
        self._hover_samples: list[float] = []
        self._measuring_hover = False
        self._offboard_seen = False

    # -------------------------------------------------------------- what is watched
    def _on_mode(self, t, mode, armed, in_air) -> None:
        if in_air and self.airborne_at is None:
            self.airborne_at = t
        if not in_air and self.airborne_at is not None and self.landed_at is None:
            self.landed_at = t
        super()._on_mode(t, mode, armed, in_air)

    def _check(self) -> None:
        super()._check()
        if self.tel.mode == "OFFBOARD":
            self._offboard_seen = True
        elif self.phase == "mission" and self._offboard_seen:
            raise FlightAbort(f"the vehicle left offboard for {self.tel.mode} during the "
                              "excitation")
        tilt = tilt_deg(self.tel.quaternion)
        self.max_tilt_deg = max(self.max_tilt_deg, tilt)
        if tilt > self.excitation.tilt_limit_deg and self.tel.in_air:
            raise FlightAbort(f"tilt {tilt:.1f} deg above the limit "
                              f"{self.excitation.tilt_limit_deg:g} deg")

    def _drain(self) -> None:
        """Hand the queued IMU and motor samples to the observers, on flight time."""
        s, off = self.streams, self.clock.offset
        if s is None or off is None:
            return
        while s.imu:
            us, gyro, acc = s.imu.popleft()
            t = us * 1e-6 - off
            self._count("imu", t)
            self._notify("imu", t, gyro, acc)
        while s.motors:
            us, u = s.motors.popleft()
            t = us * 1e-6 - off
            self._count("motors", t)
            if self._measuring_hover:
                self._hover_samples.append(float(np.mean(u)))
            self._notify("motors", t, u)

    def _count(self, key: str, t: float) -> None:
        self.samples_in[key] += 1
        span = self.sample_span[key]
        span[0], span[1] = min(span[0], t), max(span[1], t)

    # -------------------------------------------------------------- the flight
    async def run(self) -> IdentificationOutcome:
        """Fly (as :meth:`OffboardFlight.run`), then put the stream rates back and fetch the
        log (when the link allows); the report is the outcome's ``extra``."""
        if self.log_path is not None:
            await self._logging_profile()
        try:
            base = await super().run()
        finally:
            if self.streams is not None:
                self.streams.stop()
                self._drain()
        extra: dict = {}
        if self.rates is not None:
            if base.link_lost:
                extra["stream_rates_note"] = ("link lost: stream rates not put back (they "
                                              "return to the defaults when PX4 reboots)")
            else:
                await self.rates.restore()
            extra["stream_rates"] = self.rates.report()
        ulog = None
        if self.log_path is not None:
            ulog = await self._fetch_log(base)
        if self.direct is not None:
            try:
                destroy_plugin(self.direct)
            except Exception:  # noqa: BLE001
                pass
        extra |= self._report(ulog)
        return IdentificationOutcome(**base.__dict__, extra={"identification": extra})

    async def _logging_profile(self) -> None:
        """SDLOG_PROFILE with the identification bits, the vehicle rebooted if it must be
        (before the flight clock has seen a timestamp: a real PX4's clock restarts)."""
        from rcac_companion.flight import log_download as ld

        rep = self.log_report
        try:
            change = await ld.set_identification_logging(self.ap)
        except Exception as exc:  # noqa: BLE001 - no logger: the recording is the data
            self.logging = None
            rep["note"] = f"logging profile not set: {exc}"
            self.event("warning", rep["note"])
            return
        self.logging = change
        rep["profile"] = {"before": change.before, "after": change.after,
                          "changed": change.changed}
        rep["profile_in_effect"] = not change.reboot_required
        self.event("info", change.describe())
        if change.reboot_required and self.reboot_for_log:
            try:
                await ld.reboot(self.ap)
                from rcac_companion.flight.connection import wait_healthy

                await wait_healthy(self.ap, 90.0)  # a real PX4 is ready some 40 s after boot
                rep["rebooted"] = True
                rep["profile_in_effect"] = True
                self.event("info", "rebooted the vehicle for the logging profile")
            except Exception as exc:  # noqa: BLE001 - fly on: the recording has the data
                rep["rebooted"] = False
                self.event("warning", f"reboot for the logging profile failed: {exc}")

    async def _fetch_log(self, base: FlightOutcome) -> dict:
        """Download the flight's ULog (after the disarm) and put SDLOG_PROFILE back."""
        from rcac_companion.flight import log_download as ld

        rep = dict(self.log_report)
        rep["path"] = None
        if base.link_lost or not base.disarmed:
            rep["note"] = "not fetched: " + ("link lost" if base.link_lost else
                                            "the vehicle did not disarm")
            return rep
        try:
            path = await ld.download_log(self.ap, self.log_path.parent,
                                         name=self.log_path.name, show_progress=False)
            rep["path"] = str(path)
            rep["size_bytes"] = path.stat().st_size
            self.event("info", f"fetched the autopilot's log: {path}")
        except Exception as exc:  # noqa: BLE001 - the recording still has the flight
            rep["note"] = f"log download failed: {exc}"
            self.event("warning", rep["note"])
        if isinstance(self.logging, ld.LoggingChange):
            try:
                await ld.restore_logging(self.ap, self.logging)
                rep["profile_restored"] = self.logging.changed
            except Exception as exc:  # noqa: BLE001
                rep["profile_restored"] = False
                rep["note"] = f"{rep.get('note', '')}; SDLOG_PROFILE not restored: {exc}"
        return rep

    def _report(self, ulog) -> dict:
        rates = {}
        for key, n in self.samples_in.items():
            a, b = self.sample_span[key]
            rates[key] = {"samples": n, "rate_hz": (n - 1) / (b - a) if n > 1 and b > a
                          else 0.0}
        flight_s = None
        if self.airborne_at is not None:
            end = self.landed_at if self.landed_at is not None else self.now()
            flight_s = end - self.airborne_at
        return {"windows": self.flown_windows, "samples": rates,
                "hover_thrust": self.hover_thrust, "hover_from": self.hover_from,
                "attitude_setpoints": self.attitude_setpoints,
                "max_tilt_deg": self.max_tilt_deg,
                "tilt_limit_deg": self.excitation.tilt_limit_deg,
                "flight_time_s": flight_s,
                "estimated_flight_time_s": self.excitation.estimated_flight_s(),
                "airframe": self.airframe, "ulog": ulog}

    async def _prepare(self) -> None:
        """Stream rates up, the streams subscribed, the airframe's parameters read and
        recorded."""
        from mavsdk.plugins.mavlink_direct import MavlinkDirect

        self.direct = MavlinkDirect(self.ap.system._system)
        self.rates = StreamRates(self.direct)
        results = await self.rates.raise_rates()
        refused = [n for n, r in results.items() if r != 0]
        self.event("info", "stream rates raised: " + ", ".join(
            f"{n} {self.rates.rates[n][1]:g} Hz" for n, r in results.items() if r == 0)
            + (f"; not accepted: {', '.join(refused)}" if refused else ""))
        values = await airframe_parameters(self.ap)
        count = int(values.get("CA_ROTOR_COUNT", 4))
        self.airframe = values
        self._notify("parameters", self.now(), "flown", values)
        self.streams = _Streams(self.direct, count, values,
                                servo=results.get("ACTUATOR_OUTPUT_STATUS") != 0)
        self.streams.start()

    async def _fly(self) -> None:
        plan = self.plan
        await self._wait(lambda: self.tel.position is not None, plan.link_timeout_s * 5,
                         "a first position estimate", check=False)
        await self._prepare()
        if self.stop_event.is_set():  # Ctrl-C while the log profile or the streams were set
            raise FlightAbort(self.stop_reason)
        here = await self._take_off_into_offboard("hold point", "the identification altitude")
        await self._line(here, self.origin)
        self.phase = "mission"  # the geofence and the drift from the hold point are watched
        self.mission_t0 = self.now()
        for w in self.windows:
            await self._window(w)
        self.event("info", "identification done")
        self.phase = "landing"
        await self._land()

    async def _window(self, w: Window) -> None:
        p0, yaw0 = self.origin, self.plan.mission.yaw_rad
        t0 = self.now()
        self.event("info", f"{w.name}: {w.mode} for {w.duration_s:.1f} s")
        self._measuring_hover = w.name == "hold"
        async for tau in self._ticks(w.duration_s):
            self._drain()
            if w.mode == "position":
                off = position_offset(self.excitation, w, tau)
                vel = (position_offset(self.excitation, w, tau + 0.01) - off) / 0.01
                self._send_position(p0 + off, vel, yaw0)
            else:
                self._send_attitude(w, tau, p0, yaw0)
            self.display("identify " + w.name, self.now() - self.mission_t0, self._error())
        if w.name == "hold":
            self._measuring_hover = False
            self._measure_hover()
        self.flown_windows.append({"name": w.name, "mode": w.mode, "start_s": t0,
                                   "end_s": self.now()})

    def _send_position(self, pos: np.ndarray, vel: np.ndarray, yaw: float) -> None:
        """A position setpoint; with the velocity as feed-forward while the setpoint moves
        (the drag window's ramps: PX4 then follows without the position loop's lag)."""
        if not np.any(vel):
            self._send(pos, vel, yaw)
            return
        from mavsdk.plugins.offboard import PositionNedYaw, VelocityNedYaw

        deg = math.degrees(yaw)
        self.ap.offboard.set_position_velocity_ned(
            PositionNedYaw(float(pos[0]), float(pos[1]), float(pos[2]), deg),
            VelocityNedYaw(float(vel[0]), float(vel[1]), float(vel[2]), deg))
        self.last_setpoint = np.asarray(pos, dtype=float)
        self.setpoints += 1
        t = self.now()
        self.samples.setpoint_t.append(t)
        self.timing.setpoint(t)
        self._notify("setpoint", t, pos, vel, yaw)

    def _measure_hover(self) -> None:
        """The hover thrust: the motors' mean over the last half of the hold (what PX4 flew),
        else MPC_THR_HOVER, else 0.5."""
        h = self._hover_samples
        if len(h) >= 10:
            self.hover_thrust = float(np.median(h[len(h) // 2:]))
            self.hover_from = f"the motor outputs' mean over the hold ({len(h)} samples)"
        elif "MPC_THR_HOVER" in self.airframe:
            self.hover_thrust = self.airframe["MPC_THR_HOVER"]
            self.hover_from = "MPC_THR_HOVER (no motor outputs received)"
        else:
            self.hover_thrust, self.hover_from = 0.5, "0.5 (neither motors nor MPC_THR_HOVER)"
        self.hover_thrust = min(max(self.hover_thrust, 0.1), 0.9)
        self.hold_loop = HoldLoop(self.hover_thrust)
        self.event("info", f"hover thrust {self.hover_thrust:.3f} from {self.hover_from}")

    def _send_attitude(self, w: Window, tau: float, p0: np.ndarray, yaw0: float) -> None:
        from mavsdk.plugins.offboard import Attitude

        loop = self.hold_loop
        t = self.now()
        dt = 0.0 if self._last_att_t is None else min(t - self._last_att_t, 0.1)
        self._last_att_t = t
        pos = self.tel.position if self.tel.position is not None else p0
        vel = self.tel.velocity if self.tel.velocity is not None else np.zeros(3)
        roll, pitch, thrust = loop.command(dt, pos, vel, p0, yaw0)
        yaw = yaw0
        e = excitation(self.excitation, w, tau)
        if w.name == "roll":
            roll += math.radians(e)
        elif w.name == "pitch":
            pitch += math.radians(e)
        elif w.name == "yaw":
            yaw += math.radians(e)
        elif w.name == "thrust":
            thrust = min(max(thrust + e * loop.hover, 0.05), 0.95)
        lim = math.radians(0.5 * self.excitation.tilt_limit_deg)
        roll, pitch = min(max(roll, -lim), lim), min(max(pitch, -lim), lim)
        self.ap.offboard.set_attitude(Attitude(math.degrees(roll), math.degrees(pitch),
                                               math.degrees(yaw), float(thrust)))
        self.last_setpoint = np.asarray(p0, dtype=float)  # the drift is watched from here
        self.setpoints += 1
        self.attitude_setpoints += 1
        self.samples.setpoint_t.append(t)
        self.timing.setpoint(t)
        self._notify("attitude_setpoint", t, euler_to_quaternion(roll, pitch, yaw),
                     None, float(thrust))



def identification_mission(plan: ExcitationPlan):
    """The :class:`~rcac_companion.missions.Mission` a :class:`FlightPlan` of the
    identification carries: a hover at the hold point, ``plan.altitude_m`` above home,
    yaw 0, as long as the flight is estimated (the geofence is checked on it)."""
    from rcac_companion.missions import Mission, TrajectoryKind

    return Mission(name="identify", source="", kind=TrajectoryKind.WAYPOINTS,
                   params=np.array([1.0, 0.0, 0.0, 0.0, 0.0]), yaw_rad=0.0,
                   start_altitude_m=plan.altitude_m, duration_s=plan.estimated_flight_s())
