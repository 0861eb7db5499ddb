"""A mission flown in PX4 offboard mode, with the aborts that keep it safe.

Phases, on flight time: the vehicle's own clock (:class:`FlightClock`), so that a simulator
that falls behind its speed factor, or a link that delays, never shifts the reference
against the vehicle. The clock runs at most a few timestamp intervals ahead of the vehicle's
last timestamp, at the rate the timestamps show, and setpoints are sent when it reaches
their time: a vehicle that is held back, or that lowers its speed factor, holds the stream
back with it. How well the flight kept time (achieved speed factor, setpoint and telemetry
gaps, the simulated vehicle's reports, the scored seconds affected) is measured by
:class:`rcac_companion.flight.flight_timing.FlightTiming` and is the outcome's ``timing``.

1. **arm and take off** to the mission's ``start_altitude_m`` above where the vehicle stands
   (MIS_TAKEOFF_ALT, uploaded with the gains)
   (PX4's local z is not zero on the ground: the mission's origin is the ground position
   measured before arming, raised by the start altitude); PX4's Takeoff mode, then Hold;
2. **offboard**: a position setpoint at the hover point first (PX4 refuses offboard without
   a stream), ``OffboardAsync.start``, then a straight line at ``transfer_speed_m_s`` to the
   mission's start point (:meth:`FlightPlan.start_point`) and a hold of ``hold_s``;
3. **mission**: the reference r(t) + origin streamed at ``rate_hz`` for ``duration_s``,
   position only, or with the reference velocity as feed-forward (``feedforward``, as
   ``validate --feedforward``); the tracking error (estimate minus reference at the time of
   the estimate) is scored over mission time [settle_s, duration_s], as ``validate`` scores;
4. **Hold, land**, wait for PX4's landing detection and auto-disarm.

Aborts, checked at every setpoint and while waiting: the link (no position estimate for
``link_timeout_s`` of flight time, or MAVSDK reports it lost), the geofence (estimate farther
from home than the fence), the tracking error (above ``max_error_m``), ringing (the attitude
watched from offboard on: :mod:`rcac_companion.flight.ringing`), and a stop request (Ctrl-C,
SIGTERM). With a live link an abort leaves offboard for Hold at once, then lands and waits
for the disarm: the vehicle is never left in offboard without a stream; after ringing, the
backed-up gains are put back on the vehicle in Hold (verified) before the landing. Without a
link the stream stops and PX4's own failsafes take over (offboard loss, then data link loss);
the flight ends with that said.
"""

from __future__ import annotations

import asyncio
import gc
import math
import statistics
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from rcac_companion.errors import RcacError
from rcac_companion.flight.flight_timing import FlightTiming
from rcac_companion.flight.ringing import RingingLimits, RingingWatch, roll_pitch
from rcac_companion.missions import Mission, TrajectoryKind, reference_python

MIN_LINK_TIMEOUT_WALL_S = 0.5  # a faster-than-real-time simulator still gets this much
# The flight clock runs ahead of the vehicle's last timestamp by at most this [flight s], or
# four of the timestamps' intervals if longer (a slower stream): enough to run smoothly
# between timestamps, not enough to stream seconds of setpoints ahead of a vehicle that the
# machine holds back (at 10x, 0.1 wall s of a stalled vehicle was a second of reference).
MAX_LEAD_S = 0.1
# No new timestamp for STALE_WALL_S while position estimates keep coming (an autopilot that
# does not send them), or nothing at all for DEAD_WALL_S (a vehicle gone, while the flight
# waits for its landing without the link check): the clock runs on at its rate, so that
# every phase's timeout keeps counting. A machine that held this process and the vehicle
# back together for less than DEAD_WALL_S does not make the clock jump ahead of the vehicle.
STALE_WALL_S = 0.5
DEAD_WALL_S = 2.0
RATE_WINDOW_WALL_S = 0.5  # the timestamps' rate is measured over this much wall time
MIN_SLEEP_WALL_S = 0.0002
RESTORE_TIMEOUT_WALL_S = 60.0  # the gains put back after ringing, in Hold [wall s]
RESTORE_CALM_S = 5.0  # then at most this long in Hold for the attitude to calm [flight s]
DEFAULT_RINGING = RingingLimits()


class FlightAbort(RcacError):
    """A flight stopped before its end; ``reason`` says why."""

    def __init__(self, reason: str, link_lost: bool = False) -> None:
        super().__init__(reason)
        self.reason = reason
        self.link_lost = link_lost


@dataclass(frozen=True)
class Geofence:
    """A cylinder about home: ``radius_m`` horizontally, up to ``height_m`` above it."""

    radius_m: float
    height_m: float

    def __post_init__(self) -> None:
        if not (self.radius_m > 0.0 and self.height_m > 0.0):
            raise RcacError(f"geofence radius and height must be positive, got "
                            f"{self.radius_m:g}, {self.height_m:g}")

    def outside(self, offset_from_home_ned_m) -> str:
        """Why a point (NED from home [m]) is outside, or '' if it is inside."""
        n, e, d = offset_from_home_ned_m
        dist = math.hypot(n, e)
        if dist > self.radius_m:
            return f"{dist:.1f} m from home (geofence radius {self.radius_m:g} m)"
        if -d > self.height_m:
            return f"{-d:.1f} m above home (geofence height {self.height_m:g} m)"
        return ""


@dataclass(frozen=True)
class FlightPlan:
    """How to fly a mission.

    Attributes:
        mission: the reference trajectory (local NED from the mission origin).
        duration_s: mission length [s] (flight time).
        settle_s: the score starts this long into the mission [s].
        rate_hz: setpoint rate [Hz] (flight time).
        feedforward: send the reference velocity with the position.
        speed_factor: flight seconds per wall second (1 for a real vehicle).
        transfer_speed_m_s: speed to the start point [m/s].
        hold_s: hold at the start point before the mission [s].
        max_error_m: abort when the tracking error exceeds this [m].
        geofence: the fence about home.
        link_timeout_s: no position estimate for this long (flight time) is a lost link [s];
            at least half a second of wall time with a speed factor (a machine busy for a
            moment is not a lost link).
        takeoff_timeout_s, landing_timeout_s: flight-time limits of those phases [s].
    """

    mission: Mission
    duration_s: float = 60.0
    settle_s: float = 10.0
    rate_hz: float = 50.0
    feedforward: bool = False
    speed_factor: float = 1.0
    transfer_speed_m_s: float = 1.0
    hold_s: float = 3.0
    max_error_m: float = 2.0
    geofence: Geofence = field(default_factory=lambda: Geofence(30.0, 20.0))
    link_timeout_s: float = 2.0
    takeoff_timeout_s: float = 40.0
    landing_timeout_s: float = 90.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration_s) and 0.0 < self.duration_s <= 3600.0):
            raise RcacError(f"flight duration must be in (0, 3600] s, got {self.duration_s:g}")
        if not 0.0 <= self.settle_s < self.duration_s:
            raise RcacError(f"settle time {self.settle_s:g} s must be shorter than the flight "
                            f"({self.duration_s:g} s)")
        if not 1.0 <= self.rate_hz <= 200.0:
            raise RcacError(f"setpoint rate must be in [1, 200] Hz, got {self.rate_hz:g}")
        if not 0.01 <= self.speed_factor <= 100.0:
            raise RcacError(f"speed factor must be in [0.01, 100], got {self.speed_factor:g}")
        if not self.max_error_m > 0.0:
            raise RcacError(f"tracking error limit must be positive, got {self.max_error_m:g}")

    def start_point(self) -> np.ndarray:
        """Where the vehicle holds before the mission [m, NED from the mission origin]. A
        waypoint mission starts from the origin, where learn and validate start it, so the
        mission flies its first step (r(0) is that step's target: holding there made the
        mission a hover); a helix or a sampled path starts on its first point r(0)."""
        if self.mission.kind is TrajectoryKind.WAYPOINTS:
            return np.zeros(3)
        return self.reference(0.0)[0]

    def reference(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Mission reference at mission time ``t_s``: position and velocity, NED from the
        mission origin [m, m/s]."""
        r = reference_python(int(self.mission.kind), self.mission.params, float(t_s))
        return np.array(r[:3]), np.array(r[3:])

    def check_geofence(self) -> None:
        """Refuse, before take-off, a mission that would leave the fence: every reference
        point of the flight, raised to the start altitude, and the take-off point."""
        alt = self.mission.start_altitude_m
        ts = np.linspace(0.0, self.duration_s, int(self.duration_s * 10) + 2)
        for t in ts:
            pos, _ = self.reference(t)
            why = self.geofence.outside(pos + np.array([0.0, 0.0, -alt]))
            if why:
                raise RcacError(f"mission {self.mission.name!r} leaves the geofence at "
                                f"t = {t:.1f} s: {why}; refused before take-off")
        if alt > self.geofence.height_m:
            raise RcacError(f"start altitude {alt:g} m is above the geofence height "
                            f"{self.geofence.height_m:g} m")


@dataclass
class FlightSamples:
    """What the flight saw, on flight time [s] (NED, rad)."""

    t: list = field(default_factory=list)          # estimate times
    position: list = field(default_factory=list)   # estimate
    velocity: list = field(default_factory=list)
    mission_t: list = field(default_factory=list)  # mission time of the error samples
    error_t: list = field(default_factory=list)    # their flight time
    error: list = field(default_factory=list)      # estimate - reference (mission only)
    yaw: list = field(default_factory=list)
    yaw_error: list = field(default_factory=list)
    setpoint_t: list = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v, dtype=float) for k, v in self.__dict__.items()}


@dataclass
class FlightOutcome:
    """The end of a flight: ``result`` "completed" or "aborted", with the reason, the
    phases reached, the samples and the scored RMS (None if the mission did not get past
    the settle time)."""

    result: str
    reason: str | None
    phase: str
    samples: FlightSamples
    rms: dict | None
    events: list
    origin_ned_m: list
    link_lost: bool = False
    landed: bool = False
    disarmed: bool = False
    setpoints_sent: int = 0
    stats: dict | None = None
    timing: dict | None = None
    ringing: dict | None = None
    restored_in_air: list | None = None


class FlightClock:
    """Flight time [s] on the vehicle's clock.

    The latest vehicle timestamp (ATTITUDE_QUATERNION's time_boot_ms, which MAVSDK passes on
    as ``Quaternion.timestamp_us``) plus the wall time since it times ``rate``, the rate the
    timestamps advance at over wall time (measured over RATE_WINDOW_WALL_S; the speed factor
    until measured); at most ``max_lead_s`` (or four timestamp intervals, if longer) past the
    latest timestamp, so that the clock waits for a vehicle that is held back instead of
    running away from it. Past STALE_WALL_S without a timestamp while other telemetry is
    :meth:`heard`, or DEAD_WALL_S without anything, it runs on at ``rate`` from there. Never
    going back. Before the first timestamp, or for an autopilot that sends none, wall time
    times the speed factor. Zero is when the clock was made.

    Args:
        speed_factor: the speed factor asked [flight s / wall s].
        max_lead_s: see above [flight s].
        wall: the wall clock [s] (monotonic; a test passes its own).
        on_timestamp: called with ``(flight s, wall s)`` of every new timestamp.
    """

    def __init__(self, speed_factor: float, max_lead_s: float = MAX_LEAD_S,
                 wall: Callable[[], float] = time.monotonic,
                 on_timestamp: Callable[[float, float], None] | None = None) -> None:
        self.speed_factor = speed_factor
        self.rate = speed_factor
        self.max_lead_s = max_lead_s
        self._wall = wall
        self.on_timestamp = on_timestamp
        self.wall0 = wall()
        self.offset: float | None = None  # vehicle time at flight time 0
        self.anchor: tuple[float, float] | None = None  # (flight time, wall time)
        self.last = 0.0
        self._intervals: deque[float] = deque(maxlen=25)
        self._rate_ref: tuple[float, float] | None = None
        self._heard: tuple[float, float] | None = None  # (first, last) wall since a timestamp

    def heard(self) -> None:
        """Telemetry other than a timestamp arrived (a position estimate). A flow of it is
        telemetry without a pause of half STALE_WALL_S since the latest timestamp."""
        wall = self._wall()
        h = self._heard
        first = wall if h is None or wall - h[1] > 0.5 * STALE_WALL_S else h[0]
        self._heard = (first, wall)

    def observe(self, vehicle_us: int) -> None:
        """A vehicle timestamp [us] just received."""
        if vehicle_us <= 0:
            return
        wall = self._wall()
        v = vehicle_us * 1e-6
        if self.offset is None:
            self.offset = v - (wall - self.wall0) * self.speed_factor
        t = v - self.offset
        if self.anchor is not None:
            if t <= self.anchor[0]:
                return  # the same timestamp again (or an older one): nothing new
            self._intervals.append(t - self.anchor[0])
        if self._rate_ref is None:
            self._rate_ref = (t, wall)
        elif wall - self._rate_ref[1] >= RATE_WINDOW_WALL_S:
            rate = (t - self._rate_ref[0]) / (wall - self._rate_ref[1])
            self.rate = min(max(rate, 0.01), 100.0)
            self._rate_ref = (t, wall)
        self.anchor = (t, wall)
        self._heard = None
        if self.on_timestamp is not None:
            self.on_timestamp(t, wall)

    def lead_limit(self) -> float:
        """How far past the latest timestamp the clock may run [flight s]."""
        if not self._intervals:
            return self.max_lead_s
        return max(self.max_lead_s, 4.0 * statistics.median(self._intervals))

    def now(self) -> float:
        wall = self._wall()
        if self.anchor is None:
            t = (wall - self.wall0) * self.speed_factor
        else:
            since = wall - self.anchor[1]
            # telemetry kept coming, not a backlog read at once after this process was held
            flowing = self._heard is not None and self._heard[1] - self._heard[0] > STALE_WALL_S
            quiet = STALE_WALL_S if flowing else DEAD_WALL_S
            ahead = min(since * self.rate,
                        self.lead_limit() + max(0.0, since - quiet) * self.rate)
            t = self.anchor[0] + ahead
        self.last = max(self.last, t)
        return self.last

    def wall_seconds(self, flight_s: float) -> float:
        """Wall time [s] that ``flight_s`` of flight time takes at the clock's rate."""
        return max(0.0, flight_s / self.rate)


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def quat_yaw(w: float, x: float, y: float, z: float) -> float:
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


class _Telemetry:
    """The latest telemetry, kept by subscription tasks; every estimate goes to ``on_state``."""

    def __init__(self, autopilot, clock: FlightClock, on_state, on_mode, on_text) -> None:
        self.ap, self.flight_clock = autopilot, clock
        self.clock = clock.now
        self.on_state, self.on_mode, self.on_text = on_state, on_mode, on_text
        self.position = self.velocity = None
        self.quaternion = (1.0, 0.0, 0.0, 0.0)
        self.rates = (0.0, 0.0, 0.0)
        self.last_position_t = -math.inf
        self.last_position_wall = -math.inf
        self.mode = None
        self.armed = False
        self.in_air = False
        self.landed_state = None
        self.tasks: list[asyncio.Task] = []

    def start(self) -> None:
        tel = self.ap.telemetry
        self.tasks = [asyncio.create_task(c) for c in (
            self._position(tel), self._attitude(tel), self._rates(tel), self._mode(tel),
            self._armed(tel), self._in_air(tel), self._text(tel))]

    async def stop(self) -> None:
        for task in self.tasks:
            task.cancel()
        await asyncio.gather(*self.tasks, return_exceptions=True)

    async def _position(self, tel) -> None:
        async for pv in tel.subscribe_position_velocity_ned():
            p, v = pv.position, pv.velocity
            self.position = np.array([p.north_m, p.east_m, p.down_m])
            self.velocity = np.array([v.north_m_s, v.east_m_s, v.down_m_s])
            self.flight_clock.heard()
            self.last_position_t = self.clock()
            self.last_position_wall = time.monotonic()
            self.on_state(self.last_position_t, self.position, self.velocity)

    async def _attitude(self, tel) -> None:
        async for q in tel.subscribe_attitude_quaternion():
            self.quaternion = (q.w, q.x, q.y, q.z)
            self.flight_clock.observe(int(q.timestamp_us))

    async def _rates(self, tel) -> None:
        async for w in tel.subscribe_attitude_angular_velocity_body():
            self.rates = (w.roll_rad_s, w.pitch_rad_s, w.yaw_rad_s)

    async def _mode(self, tel) -> None:
        async for mode in tel.subscribe_flight_mode():
            name = getattr(mode, "name", str(mode))
            if name != self.mode:
                self.mode = name
                self.on_mode(self.clock(), name, self.armed, self.in_air)

    async def _armed(self, tel) -> None:
        async for armed in tel.subscribe_armed():
            if armed != self.armed:
                self.armed = bool(armed)
                self.on_mode(self.clock(), self.mode, self.armed, self.in_air)

    async def _in_air(self, tel) -> None:
        async for in_air in tel.subscribe_in_air():
            if in_air != self.in_air:
                self.in_air = bool(in_air)
                self.on_mode(self.clock(), self.mode, self.armed, self.in_air)

    async def _text(self, tel) -> None:
        async for st in tel.subscribe_status_text():
            self.on_text(self.clock(), getattr(st.type, "name", "INFO").lower(), st.text)


class OffboardFlight:
    """Fly ``plan`` on a connected autopilot.

    Args:
        autopilot: :class:`rcac_companion.flight.connection.Autopilot`.
        plan: the flight plan.
        observers: objects with the recorder's methods (``setpoint``, ``state``,
            ``tracking_error``, ``flight_mode``, ``event``), each optional.
        stop: set to abort (Ctrl-C, SIGTERM).
        display: called with ``(phase, t_s, error_m or None)`` now and then.

    The attitude is watched with the default :class:`RingingLimits` unless
    :meth:`watch_attitude` says otherwise.
    """

    SCORED = True  # the mission's tracking error is scored (RMS, timing's scored seconds)

    def __init__(self, autopilot, plan: FlightPlan, observers=(), stop: asyncio.Event | None
                 = None, display: Callable | None = None) -> None:
        self.ap, self.plan = autopilot, plan
        self.observers = list(observers)
        self.stop_event = stop or asyncio.Event()
        self.stop_reason = "interrupted"
        self.display = display or (lambda *a: None)
        self.samples = FlightSamples()
        self.events: list = []
        self.phase = "takeoff"
        self.origin = np.zeros(3)
        self.home = np.zeros(3)
        self.mission_t0: float | None = None  # flight time at mission time 0
        self.last_setpoint = None
        self.setpoints = 0
        self.timing = FlightTiming(plan.speed_factor, 1.0 / plan.rate_hz)
        self.clock = FlightClock(plan.speed_factor, on_timestamp=self.timing.vehicle_time)
        self.tel = _Telemetry(autopilot, self.clock, self._on_state, self._on_mode,
                              self._on_text)
        self.watch_attitude(DEFAULT_RINGING)
        self.rang = None  # the watch's verdict, once said
        self.restored_in_air: list | None = None

    def watch_attitude(self, limits: RingingLimits | None, restore_gains=None) -> None:
        """The ringing watch's limits (None: no watch) and, for after a ringing abort, in
        Hold: ``restore_gains``, an async function that puts the backed-up gains back on the
        vehicle (each read back) and returns ``(values, names left changed)``."""
        self.watch = RingingWatch(limits) if limits is not None else None
        self.restore_gains = restore_gains

    # -------------------------------------------------------------- time and notes
    def now(self) -> float:
        """Flight time [s] (the vehicle's clock)."""
        return self.clock.now()

    async def sleep(self, flight_s: float) -> None:
        """Sleep ``flight_s`` of flight time, at the rate the vehicle's clock runs."""
        await asyncio.sleep(self.clock.wall_seconds(flight_s))

    def _notify(self, method: str, *args) -> None:
        for obs in self.observers:
            fn = getattr(obs, method, None)
            if fn is not None:
                try:
                    fn(*args)
                except Exception as exc:  # noqa: BLE001 - an observer must not stop a flight
                    self.events.append((self.now(), "warning", f"{method} observer: {exc}"))

    def event(self, level: str, text: str) -> None:
        t = self.now()
        self.events.append((t, level, text))
        self._notify("event", t, level, text)

    def _on_state(self, t: float, pos: np.ndarray, vel: np.ndarray) -> None:
        q = self.tel.quaternion
        yaw = quat_yaw(*q)
        s = self.samples
        s.t.append(t)
        s.position.append(pos.tolist())
        s.velocity.append(vel.tolist())
        s.yaw.append(yaw)
        self._notify("state", t, pos, vel, q, self.tel.rates)
        if self.watch is not None and self.phase in ("transfer", "mission"):
            self.watch.start(t)
            self.watch.feed(t, *roll_pitch(*q), *self.tel.rates[:2])
        if self.mission_t0 is not None and self.phase == "mission":
            tm = t - self.mission_t0
            ref, _ = self.plan.reference(tm)
            err = pos - (ref + self.origin)
            yaw_err = wrap_pi(yaw - self.plan.mission.yaw_rad)
            s.mission_t.append(tm)
            s.error_t.append(t)
            s.error.append(err.tolist())
            s.yaw_error.append(yaw_err)
            self._notify("tracking_error", t, err, yaw_err)
            self._notify("sample", t, pos, q, ref + self.origin, err, yaw_err)

    def _on_mode(self, t, mode, armed, in_air) -> None:
        self._notify("flight_mode", t, str(mode), armed, in_air)

    def _on_text(self, t, level, text) -> None:
        report = self.timing.vehicle_text(t, text)
        if report is not None and report[0] == "step":  # the simulated vehicle's new factor
            self.clock.rate = report[2]
        level = {"emergency": "error", "alert": "error", "critical": "error", "error": "error",
                 "warning": "warning"}.get(level, "info")
        self.event(level, f"vehicle: {text.strip()}")

    # -------------------------------------------------------------- checks
    def _check(self) -> None:
        """Raise FlightAbort when the flight must stop."""
        if self.stop_event.is_set():
            raise FlightAbort(self.stop_reason)
        silent_wall = time.monotonic() - self.tel.last_position_wall
        if silent_wall > max(self.plan.link_timeout_s / self.plan.speed_factor,
                             MIN_LINK_TIMEOUT_WALL_S):
            raise FlightAbort(f"link lost: no position estimate for "
                              f"{silent_wall * self.plan.speed_factor:.1f} s", link_lost=True)
        pos = self.tel.position
        if pos is None:
            return
        why = self.plan.geofence.outside(pos - self.home)
        if why and self.phase in ("transfer", "mission"):
            raise FlightAbort(f"geofence breach: {why}")
        if self.last_setpoint is not None and self.phase in ("transfer", "mission"):
            err = float(np.linalg.norm(pos - self.last_setpoint))
            if err > self.plan.max_error_m:
                raise FlightAbort(f"tracking error {err:.2f} m above the limit "
                                  f"{self.plan.max_error_m:g} m")
        if self.watch is not None and self.watch.verdict is not None and self.rang is None:
            self.rang = self.watch.verdict
            if self.watch.limits.abort:
                raise FlightAbort(f"ringing: {self.rang.describe()}")
            self.event("warning", f"ringing (not aborted: --no-ringing-abort): "
                       f"{self.rang.describe()}")

    async def _wait(self, condition: Callable[[], bool], timeout_s: float, what: str,
                    check: bool = True) -> None:
        t_end = self.now() + timeout_s
        while not condition():
            if check:
                self._check()
            if self.now() > t_end:
                raise FlightAbort(f"{what} did not happen within {timeout_s:g} s")
            self.display(self.phase, self.now(), None)
            await self.sleep(0.05)

    # -------------------------------------------------------------- the flight
    async def run(self) -> FlightOutcome:
        """Fly; never raises for an abort (the outcome says), only for programming errors.

        Everything allocated so far (the imported modules: numpy, MAVSDK, the recorder) is
        moved out of the garbage collector's reach for the flight (``gc.freeze``): a full
        collection over it took 38-55 ms in the middle of a flight, half a second of vehicle
        time without a setpoint at 10x."""
        gc.collect()
        gc.freeze()
        self.tel.start()
        try:
            reason, link_lost = None, False
            try:
                await self._fly()
            except FlightAbort as exc:
                reason, link_lost = exc.reason, exc.link_lost
                self.event("error", f"abort: {exc.reason}")
                await self._safe_end(link_lost)
            except Exception as exc:  # MAVSDK errors: command denied, timeouts
                reason = f"{type(exc).__name__}: {exc}"
                self.event("error", f"abort: {reason}")
                await self._safe_end(False)
            return self._outcome(reason, link_lost)
        finally:
            await self.tel.stop()
            gc.unfreeze()

    async def _fly(self) -> None:
        plan, ap = self.plan, self.ap
        await self._wait(lambda: self.tel.position is not None, plan.link_timeout_s * 5,
                         "a first position estimate", check=False)
        await ap.telemetry.set_rate_position_velocity_ned(plan.rate_hz)
        await ap.telemetry.set_rate_attitude_euler(plan.rate_hz)
        here = await self._take_off_into_offboard("mission origin", "the start altitude")
        start = plan.start_point() + self.origin
        await self._line(here, start)
        await self._hold_at(start, plan.hold_s)
        # the mission
        self.phase = "mission"
        await self._stream_mission()
        self.event("info", "mission done")
        # hold and land
        self.phase = "landing"
        await self._land()

    async def _take_off_into_offboard(self, origin_name: str, altitude_name: str
                                      ) -> np.ndarray:
        """Home and origin from the first estimate (the origin ``start_altitude_m`` above
        home), arm, PX4's take-off to the origin's height (MIS_TAKEOFF_ALT, set with the
        gains) until Hold, then offboard: a setpoint where the vehicle is first (PX4 refuses
        offboard without a stream), then the mode. Returns that position (local NED [m])."""
        plan, ap = self.plan, self.ap
        self.home = self.tel.position.copy()
        self.origin = self.home + np.array([0.0, 0.0, -plan.mission.start_altitude_m])
        self.event("info", f"home (local NED) {np.round(self.home, 2).tolist()}, {origin_name} "
                   f"{np.round(self.origin, 2).tolist()}")
        self._notify("origin", self.origin.copy())
        self.phase = "takeoff"
        await ap.action.arm()
        self.event("info", "armed")
        await ap.action.takeoff()
        target_z = self.origin[2]
        await self._wait(lambda: self.tel.in_air and self.tel.mode == "HOLD"
                         and abs(self.tel.position[2] - target_z) < 0.3,
                         plan.takeoff_timeout_s, f"take-off to {altitude_name}")
        await self._in_hold_before_offboard()
        self.phase = "transfer"
        here = self.tel.position.copy()
        self._send(here, np.zeros(3), plan.mission.yaw_rad)
        await self._offboard_call("start")
        self.event("info", "offboard started")
        self.timing.stream_started(self.now())
        return here

    async def _in_hold_before_offboard(self) -> None:
        """In PX4's Hold after the take-off, before offboard starts: nothing here (a
        subclass may measure what PX4 flies, as the learning flight does its hover thrust)."""

    def _send(self, pos: np.ndarray, vel: np.ndarray, yaw: float) -> None:
        from mavsdk.plugins.offboard import PositionNedYaw, VelocityNedYaw

        deg = math.degrees(yaw)
        p = PositionNedYaw(float(pos[0]), float(pos[1]), float(pos[2]), deg)
        if self.plan.feedforward and self.phase == "mission":
            self.ap.offboard.set_position_velocity_ned(
                p, VelocityNedYaw(float(vel[0]), float(vel[1]), float(vel[2]), deg))
        else:
            self.ap.offboard.set_position_ned(p)
        self.last_setpoint = np.asarray(pos, dtype=float)
        self.setpoints += 1
        t = self.now()
        self.samples.setpoint_t.append(t)
        self.timing.setpoint(t)
        self._notify("setpoint", t, pos, vel if self.plan.feedforward else None, yaw)

    async def _offboard_call(self, name: str) -> None:
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(None, getattr(self.ap.offboard, name))

    async def _ticks(self, duration_s: float):
        """Yield flight times at ``rate_hz`` for ``duration_s``, on an absolute schedule of
        flight time: each when the vehicle's clock reaches it. Ticks already overdue when a
        later one is due too (the vehicle, or this process, was held back) are not sent: the
        latest one is (counted in the timing as skipped); the last tick always is."""
        period = 1.0 / self.plan.rate_hz
        t0 = self.now()
        n = int(round(duration_s * self.plan.rate_hz))
        k = 0
        while k <= n:
            due = t0 + k * period
            while (wait := due - self.now()) > 0:
                await asyncio.sleep(max(self.clock.wall_seconds(wait), MIN_SLEEP_WALL_S))
                self._check()
            self._check()
            overdue = min(n - k, int((self.now() - due) / period))
            if overdue > 0:
                self.timing.skip(overdue)
                k += overdue
            yield k * period
            k += 1

    async def _line(self, a: np.ndarray, b: np.ndarray) -> None:
        dist = float(np.linalg.norm(b - a))
        duration = dist / self.plan.transfer_speed_m_s
        yaw = self.plan.mission.yaw_rad
        async for tau in self._ticks(duration):
            s = min(1.0, tau / duration) if duration > 0 else 1.0
            self._send(a + s * (b - a), np.zeros(3), yaw)
            self.display(self.phase, self.now(), self._error())

    async def _hold_at(self, p: np.ndarray, seconds: float) -> None:
        if self.watch is not None:
            self.watch.baseline_from(self.now())
        async for _ in self._ticks(seconds):
            self._send(p, np.zeros(3), self.plan.mission.yaw_rad)
            self.display(self.phase, self.now(), self._error())

    async def _stream_mission(self) -> None:
        plan = self.plan
        self.mission_t0 = self.now()
        self.event("info", f"mission {plan.mission.name} starts ({plan.duration_s:g} s, "
                   f"{'position + velocity' if plan.feedforward else 'position-only'} "
                   f"setpoints at {plan.rate_hz:g} Hz)")
        async for tm in self._ticks(plan.duration_s):
            ref, vel = plan.reference(tm)
            self._send(ref + self.origin, vel, plan.mission.yaw_rad)
            self.display(self.phase, tm, self._error())

    @property
    def scoring_window(self) -> tuple[float, float]:
        """Flight time scored [s]: mission time from the settle time to the end, as
        validate's (the recording carries the same window, so replay scores the same)."""
        t0 = self.mission_t0 if self.mission_t0 is not None else 0.0
        return (t0 + self.plan.settle_s, t0 + self.plan.duration_s)

    def _error(self) -> float | None:
        if self.tel.position is None or self.last_setpoint is None:
            return None
        return float(np.linalg.norm(self.tel.position - self.last_setpoint))

    async def _land(self) -> None:
        ap = self.ap
        await ap.action.hold()  # leave offboard for PX4's Hold before the stream stops
        await self._offboard_stop()
        await ap.action.land()
        self.event("info", "landing")
        await self._wait(lambda: not self.tel.in_air, self.plan.landing_timeout_s, "landing",
                         check=False)
        await self._wait(lambda: not self.tel.armed, 15.0, "the disarm after landing",
                         check=False)
        self.phase = "done"

    async def _offboard_stop(self) -> None:
        try:
            await asyncio.wait_for(self._offboard_call("stop"), 3.0)
        except Exception:  # noqa: BLE001 - already out of offboard (Hold), nothing to stop
            pass

    async def _safe_end(self, link_lost: bool) -> None:
        """After an abort: Hold at once (out of offboard), then land and wait for the disarm.
        Without a link: stop streaming and leave it to PX4's failsafes."""
        ap = self.ap
        self.phase_at_abort = self.phase
        if link_lost or not await ap.is_connected():
            # no offboard.stop(): it waits for an answer that cannot come; the stream of new
            # setpoints has stopped, and PX4 leaves offboard after COM_OF_LOSS_T
            self.event("error", "link lost: setpoints stopped; PX4's failsafes take over "
                       "(offboard loss after COM_OF_LOSS_T, data link loss after COM_DL_LOSS_T)")
            return
        if not self.tel.armed and not self.tel.in_air:
            return
        try:
            await asyncio.wait_for(ap.action.hold(), 5.0)
            await self._offboard_stop()
            if self.rang is not None and self.watch.limits.abort and self.tel.in_air:
                await self._restore_in_air()
            if self.tel.in_air:
                await asyncio.wait_for(ap.action.land(), 5.0)
                self.event("info", "abort: landing")
                await self._wait(lambda: not self.tel.in_air, self.plan.landing_timeout_s,
                                 "landing after the abort", check=False)
            await self._wait(lambda: not self.tel.armed, 15.0, "the disarm", check=False)
        except FlightAbort as exc:
            self.event("error", f"after the abort: {exc.reason}")
        except Exception as exc:  # noqa: BLE001 - say it, the vehicle is in Hold or Land
            self.event("error", f"after the abort: {type(exc).__name__}: {exc}")

    async def _restore_in_air(self) -> None:
        """After a ringing abort, in Hold: the backed-up gains back on the vehicle (each
        read back), then up to RESTORE_CALM_S for the attitude to calm before the landing."""
        if self.restore_gains is None:
            self.event("error", "ringing: no backup to put back; landing with the flown gains")
            return
        self.event("info", "ringing: putting the backed-up gains back in the air")
        try:
            values, left = await asyncio.wait_for(self.restore_gains(), RESTORE_TIMEOUT_WALL_S)
        except Exception as exc:  # noqa: BLE001 - say it and land: the vehicle is in Hold
            self.event("error", f"ringing: the gains could not be put back "
                       f"({type(exc).__name__}: {exc}); landing with the flown gains")
            return
        self.restored_in_air = [n for n in values if n not in left]
        self._notify("parameters", self.now(), "restored",
                     {n: values[n] for n in self.restored_in_air})
        if left:
            self.event("error", f"ringing: could not put back {', '.join(left)} in the air")
        else:
            self.event("info", f"ringing: {len(values)} backed-up gains restored in the air "
                       "(verified)")
        await self._wait_calm()

    async def _wait_calm(self) -> None:
        t_end = self.now() + RESTORE_CALM_S
        while self.now() < t_end and self.tel.in_air and not self.watch.calm():
            await self.sleep(0.05)
        self.event("info", f"ringing: {'calm' if self.watch.calm() else 'not calm'} in Hold "
                   f"(tilt max {self.watch.tilt_max_deg:.1f} deg over the flight); landing")

    def _outcome(self, reason: str | None, link_lost: bool) -> FlightOutcome:
        from rcac_companion.records.metrics import error_stats

        s = self.samples.arrays()
        rms = stats = None
        window = None
        if (self.SCORED and len(s["mission_t"])
                and s["mission_t"].max() > self.plan.settle_s):
            err = np.column_stack([s["error"], s["yaw_error"]])
            window = self.scoring_window
            stats = error_stats(s["error_t"], err, window)
            rms = stats["rms"]
        timing = self.timing.report(self.mission_t0, window, s["t"],
                                    None if stats is None else stats["duration_s"],
                                    self.clock.offset)
        return FlightOutcome(
            result="completed" if reason is None else "aborted", reason=reason,
            phase=self.phase, samples=self.samples, rms=rms, events=self.events,
            origin_ned_m=self.origin.tolist(), link_lost=link_lost,
            landed=not self.tel.in_air, disarmed=not self.tel.armed,
            setpoints_sent=self.setpoints, stats=stats, timing=timing,
            ringing=self.watch.report() if self.watch is not None else None,
            restored_in_air=self.restored_in_air)
