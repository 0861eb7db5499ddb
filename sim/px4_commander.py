"""What PX4's commander, navigator and land detector do around the control loops.

A small state machine on vehicle time, driven by the PX4 parameters currently set
(:mod:`sim.px4_parameters`), that turns commands (arm, take-off, land, mode changes) and
offboard setpoints into the setpoint the cascade flies (:class:`sim.vehicle_model.Setpoint`),
and raises PX4's failsafes. It knows nothing of MAVLink: :mod:`sim.mavlink_vehicle` feeds it
and reports its state; command results are MAVLink's MAV_RESULT numbers.

Modelled after PX4 v1.15 as seen on the wire (``../shared/data/px4-sitl/``):

- **Modes** (PX4 custom main/sub modes): Hold (AUTO.LOITER, the mode at boot and after
  disarming), Takeoff, Land, Return, Offboard, and Position (which, with no RC, holds).
- **Arming**: only when healthy (after the boot time), landed and in Hold, Position, Takeoff
  or Offboard (with a live stream); otherwise TEMPORARILY_REJECTED with PX4's "Arming denied"
  text. Disarming in the air needs the force value 21196. Armed on the ground without a
  take-off for COM_DISARM_PRFLT, or landed for COM_DISARM_LAND, it disarms itself.
- **Mode changes** are always accepted while disarmed (PX4 checks them at arming); armed, a
  mode that cannot run (Offboard without a setpoint stream, manual modes without RC) is
  TEMPORARILY_REJECTED; an unknown AUTO sub mode is rejected, an unknown main mode accepted
  and ignored, as PX4 v1.15 does.
- **Take-off**: to MIS_TAKEOFF_ALT above home (or the command's altitude) at MPC_TKO_SPEED,
  accelerating at 2 m/s^2; when the setpoint is there and the estimate within 0.3 m, Hold.
- **Land**: descend at MPC_Z_V_AUTO_DN above MPC_LAND_ALT1, MPC_LAND_SPEED below
  MPC_LAND_ALT2 (linear between), x/y held; landed after LNDMC_TRIG_TIME of ground contact.
- **Return**: climb to RTL_RETURN_ALT above home if lower, fly home at MPC_XY_CRUISE, land.
- **Offboard**: needs a setpoint received within COM_OF_LOSS_T to be entered; if the stream
  stops for COM_OF_LOSS_T the offboard-loss failsafe COM_OBL_RC_ACT runs. The setpoint is the
  last one received of any kind: position/velocity (SET_POSITION_TARGET_LOCAL_NED), or
  attitude or body rates with a collective thrust (SET_ATTITUDE_TARGET), which bypass the
  position loops (and, for rates, the attitude loop) and, armed on the ground, run the
  motors with any thrust above zero; the stream rules are the same for all.
- **Failsafes** (PX4 v1.15 failsafe framework): offboard loss runs COM_OBL_RC_ACT at once
  (0-2, position/altitude/manual: Position mode, which with no RC holds; 3 return, 4 land,
  5 hold, 6 terminate, 7 disarm). Data link loss: once a ground-station heartbeat has been
  seen, none for COM_DL_LOSS_T runs NAV_DLL_ACT (0 off, 1 hold, 2 return, 3 land, 5 terminate,
  6 disarm), holding first for COM_FAIL_ACT_T unless the action is hold. Geofence:
  GF_MAX_HOR_DIST (2-D from home) and GF_MAX_VER_DIST (height above home), GF_ACTION at once
  (1 warning, 2 hold, 3 return, 4 terminate, 5 land).

Not modelled: RC, missions, battery, manual modes, the hover-thrust estimator, PX4's
jerk-limited trajectory generator (setpoints are ramps).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from sim.vehicle_model import Setpoint

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
# MAV_LANDED_STATE
ON_GROUND, IN_AIR, TAKING_OFF, LANDING = 1, 2, 3, 4
FORCE_MAGIC = 21196
TAKEOFF_ACCEL_M_S2 = 2.0
TAKEOFF_DONE_M = 0.3
TAKEOFF_TRIGGER_M = 0.2
AIRBORNE_AFTER_S = 0.5


class Mode(Enum):
    """PX4 modes as (main mode, sub mode) of PX4's custom_mode."""

    MANUAL = (1, 0)
    ALTITUDE = (2, 0)
    POSITION = (3, 0)
    HOLD = (4, 3)
    TAKEOFF = (4, 2)
    LAND = (4, 6)
    RETURN = (4, 5)
    MISSION = (4, 4)
    ACRO = (5, 0)
    OFFBOARD = (6, 0)
    STABILIZED = (7, 0)

    @property
    def custom_mode(self) -> int:
        """PX4's HEARTBEAT custom_mode: main << 16 | sub << 24."""
        main, sub = self.value
        return main << 16 | sub << 24

    @classmethod
    def from_main_sub(cls, main: int, sub: int) -> Mode | None:
        """The mode of a DO_SET_MODE request (the sub mode matters only for AUTO); None if
        PX4 has no such mode."""
        for m in cls:
            if m.value[0] == main and (main != 4 or m.value[1] == sub):
                return m
        return None

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> Mode | None:
        return cls.from_main_sub((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


FLYABLE = (Mode.HOLD, Mode.TAKEOFF, Mode.LAND, Mode.RETURN, Mode.OFFBOARD, Mode.POSITION)

# failsafe actions
WARN, HOLD, RETURN, LAND, TERMINATE, DISARM = "warn", "hold", "return", "land", "terminate", \
    "disarm"
POSITION_HOLD = "position"
_OBL_ACTION = {0: POSITION_HOLD, 1: POSITION_HOLD, 2: POSITION_HOLD, 3: RETURN, 4: LAND,
               5: HOLD, 6: TERMINATE, 7: DISARM}
_DLL_ACTION = {1: HOLD, 2: RETURN, 3: LAND, 5: TERMINATE, 6: DISARM}
_GF_ACTION = {1: WARN, 2: HOLD, 3: RETURN, 4: TERMINATE, 5: LAND}


@dataclass
class OffboardSetpoint:
    """The last offboard setpoint: SET_POSITION_TARGET_LOCAL_NED (local NED; None where the
    type mask ignores), or SET_ATTITUDE_TARGET: an attitude (w, x, y, z, body FRD -> NED)
    or body rates [rad/s, FRD], with the collective normalized thrust [0, 1]."""

    position_ned_m: tuple[float, float, float] | None
    velocity_ned_m_s: tuple[float, float, float] | None
    yaw_rad: float | None
    received_s: float
    attitude_q: tuple[float, float, float, float] | None = None
    body_rates_rad_s: tuple[float, float, float] | None = None
    thrust: float = 0.0


@dataclass
class Estimate:
    """What PX4's estimator says, as the commander reads it (local NED)."""

    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    yaw_rad: float


@dataclass
class CommanderState:
    """The commander's memory (public so that telemetry can report it)."""

    mode: Mode = Mode.HOLD
    armed: bool = False
    landed: bool = True
    healthy: bool = False
    failsafe: str = ""
    home_ned_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    home_yaw_rad: float = 0.0
    armed_s: float = 0.0
    landed_s: float = 0.0
    airborne_since_s: float | None = None
    mode_since_s: float = 0.0
    hold_ned_m: np.ndarray | None = None
    hold_yaw_rad: float = 0.0
    takeoff_target_z: float = 0.0
    takeoff_start: np.ndarray | None = None
    land_xy: np.ndarray | None = None
    pending_action: tuple[str, float, str] | None = None  # (action, at time, reason)
    last_gcs_heartbeat_s: float | None = None
    link_lost: bool = False
    geofence_breached: bool = False
    controller_active: bool = False


class Commander:
    """PX4's modes and failsafes on top of :class:`sim.vehicle_model.VehicleModel`.

    Args:
        parameters: the live parameter table (name -> value); read at every update, so a
            changed parameter takes effect at once.
        boot_s: vehicle time after which the estimator and GPS are healthy [s].
        statustext: called with ``(severity, text)`` for PX4's STATUSTEXT messages
            (MAV_SEVERITY numbers: 2 critical, 4 warning, 6 info).
        heartbeat_time_scale: COM_DL_LOSS_T is multiplied by this. Ground stations and
            MAVSDK send heartbeats at 1 Hz of *wall* time whatever the simulator's speed
            factor, so with a speed factor F a vehicle-time timeout would see a heartbeat only
            every F vehicle seconds; the vehicle passes F, making the check wall-time.
        offboard_loss_min_s: the offboard-loss timeout is at least this [s of vehicle time],
            whatever COM_OF_LOSS_T says (0: PX4's). A vehicle faster than real time passes
            a wall-time floor times its speed factor, so that a client held back by the
            machine for a tenth of a second is not an offboard loss at 10x.
    """

    def __init__(self, parameters: dict[str, float], boot_s: float, statustext,
                 heartbeat_time_scale: float = 1.0, offboard_loss_min_s: float = 0.0) -> None:
        self.p = parameters
        self.boot_s = boot_s
        self.heartbeat_time_scale = heartbeat_time_scale
        self.offboard_loss_min_s = offboard_loss_min_s
        self.say = statustext
        self.s = CommanderState()
        self.offboard: OffboardSetpoint | None = None
        self.setpoint = Setpoint((0.0, 0.0, 0.0))
        self.ground_z_m = 0.0

    # ------------------------------------------------------------------ inputs
    def gcs_heartbeat(self, t: float) -> None:
        """A ground-station heartbeat arrived (MAV_TYPE_GCS)."""
        self.s.last_gcs_heartbeat_s = t
        if self.s.link_lost:
            self.s.link_lost = False
            self.say(6, "GCS connection regained")

    def offboard_setpoint(self, sp: OffboardSetpoint) -> None:
        self.offboard = sp

    def _offboard_fresh(self, t: float) -> bool:
        return (self.offboard is not None
                and t - self.offboard.received_s <= max(float(self.p["COM_OF_LOSS_T"]),
                                                        self.offboard_loss_min_s))

    # ------------------------------------------------------------------ commands
    def arm(self, t: float, est: Estimate, force: bool = False) -> int:
        s = self.s
        if s.armed:
            return ACCEPTED
        if not force:
            if not (s.healthy and s.landed):
                self.say(2, "Arming denied: Resolve system health failures first")
                return TEMPORARILY_REJECTED
            if s.mode not in (Mode.HOLD, Mode.POSITION, Mode.OFFBOARD, Mode.TAKEOFF) or (
                    s.mode is Mode.OFFBOARD and not self._offboard_fresh(t)):
                self.say(2, f"Arming denied: {s.mode.name.title()} mode not available")
                return TEMPORARILY_REJECTED
        s.armed, s.armed_s = True, t
        if s.mode is Mode.TAKEOFF:
            s.takeoff_start, s.mode_since_s = est.position_ned_m.copy(), t
        s.home_ned_m = est.position_ned_m.copy()
        s.home_yaw_rad = est.yaw_rad
        self._hold_here(est)
        self.say(6, "Armed by external command")
        return ACCEPTED

    def disarm(self, t: float, force: bool = False, reason: str = "external command") -> int:
        s = self.s
        if not s.armed:
            return ACCEPTED
        if not (s.landed or force):
            self.say(2, "Disarming denied: not landed")
            return TEMPORARILY_REJECTED
        s.armed = False
        s.controller_active = False
        s.pending_action = None
        s.failsafe = ""
        self.say(6, f"Disarmed by {reason}")
        self._set_mode(Mode.HOLD, t)
        return ACCEPTED

    def takeoff(self, t: float, est: Estimate, altitude_amsl_m: float | None,
                origin_alt_m: float) -> int:
        s = self.s
        if altitude_amsl_m is None or not math.isfinite(altitude_amsl_m):
            rel = float(self.p["MIS_TAKEOFF_ALT"])
            self.say(6, f"Using default takeoff altitude: {rel:.1f} m")
        else:
            rel = altitude_amsl_m - (origin_alt_m - s.home_ned_m[2])
        s.takeoff_target_z = float(s.home_ned_m[2] - max(rel, 0.5))
        s.takeoff_start = est.position_ned_m.copy()
        self._set_mode(Mode.TAKEOFF, t)
        return ACCEPTED

    def set_mode(self, t: float, est: Estimate, mode: Mode | None) -> int:
        s = self.s
        if mode is None:
            return ACCEPTED  # PX4: an unknown main mode is accepted and changes nothing
        if s.armed and (mode not in FLYABLE
                        or (mode is Mode.OFFBOARD and not self._offboard_fresh(t))):
            self.say(4, f"Switching to {mode.name.title()} is currently not available")
            return TEMPORARILY_REJECTED
        if mode is Mode.TAKEOFF:
            return self.takeoff(t, est, None, 0.0)
        if mode is Mode.LAND and s.landed:
            return ACCEPTED if not s.armed else self._switch(mode, t, est)
        return self._switch(mode, t, est)

    def _switch(self, mode: Mode, t: float, est: Estimate) -> int:
        s = self.s
        s.pending_action = None
        s.failsafe = ""
        if mode in (Mode.HOLD, Mode.POSITION):
            self._hold_here(est)
        if mode is Mode.LAND:
            self.say(6, "Landing at current position")
        self._set_mode(mode, t, est)
        return ACCEPTED

    def _set_mode(self, mode: Mode, t: float, est: Estimate | None = None) -> None:
        s = self.s
        if mode is Mode.LAND and est is not None:
            s.land_xy = est.position_ned_m[:2].copy()
        if mode is Mode.RETURN and est is not None:
            s.land_xy = None
            s.hold_ned_m = est.position_ned_m.copy()
        s.mode, s.mode_since_s = mode, t

    def _hold_here(self, est: Estimate) -> None:
        self.s.hold_ned_m = est.position_ned_m.copy()
        self.s.hold_yaw_rad = est.yaw_rad

    # ------------------------------------------------------------------ failsafes
    def _trigger(self, t: float, est: Estimate, action: str, reason: str,
                 delayed: bool = False) -> None:
        """Run a failsafe action; ``delayed``: hold for COM_FAIL_ACT_T first (PX4's auto
        takeover actions), unless the action is itself a hold."""
        s = self.s
        if action == WARN:
            self.say(4, reason)
            return
        s.failsafe = reason
        if action in (HOLD, POSITION_HOLD):
            self.say(2, "Failsafe activated")
            self._hold_here(est)
            self._set_mode(Mode.POSITION if action == POSITION_HOLD else Mode.HOLD, t)
            return
        delay = float(self.p["COM_FAIL_ACT_T"]) if delayed else 0.0
        if delay > 0.0:
            self.say(2, f"Failsafe activated: entering Hold for {delay:g} seconds")
            self._hold_here(est)
            self._set_mode(Mode.HOLD, t)
            s.pending_action = (action, t + delay, reason)
        else:
            self.say(2, "Failsafe activated")
            self._run_action(t, est, action)

    def _run_action(self, t: float, est: Estimate, action: str) -> None:
        s = self.s
        if action == LAND:
            self.say(6, "Landing at current position")
            self._set_mode(Mode.LAND, t, est)
        elif action == RETURN:
            self.say(6, "Returning to launch")
            self._set_mode(Mode.RETURN, t, est)
        elif action in (TERMINATE, DISARM):
            self.disarm(t, force=True, reason=f"failsafe ({action})")
        s.pending_action = None

    def _failsafes(self, t: float, est: Estimate) -> None:
        s = self.s
        if s.pending_action is not None and t >= s.pending_action[1]:
            self._run_action(t, est, s.pending_action[0])
        if not s.armed or s.landed:
            return
        if s.mode is Mode.OFFBOARD and not self._offboard_fresh(t):
            action = _OBL_ACTION.get(int(self.p["COM_OBL_RC_ACT"]), POSITION_HOLD)
            self._trigger(t, est, action, "offboard signal lost")
        timeout = float(self.p["COM_DL_LOSS_T"]) * self.heartbeat_time_scale
        last = s.last_gcs_heartbeat_s
        if not s.link_lost and last is not None and t - last > timeout:
            s.link_lost = True
            self.say(6, "Connection to ground station lost")
            action = _DLL_ACTION.get(int(self.p["NAV_DLL_ACT"]))
            if action is not None and s.pending_action is None:
                self._trigger(t, est, action, "no connection to the ground station",
                              delayed=True)
        self._geofence(t, est)

    def _geofence(self, t: float, est: Estimate) -> None:
        s = self.s
        hor, ver = float(self.p["GF_MAX_HOR_DIST"]), float(self.p["GF_MAX_VER_DIST"])
        d = est.position_ned_m - s.home_ned_m
        outside = ((hor > 0.0 and math.hypot(d[0], d[1]) > hor)
                   or (ver > 0.0 and -d[2] > ver))
        if outside and not s.geofence_breached:
            s.geofence_breached = True
            action = _GF_ACTION.get(int(self.p["GF_ACTION"]))
            if action is not None:
                far = hor > 0.0 and math.hypot(d[0], d[1]) > hor
                self.say(2, "Maximum distance from home reached" if far
                         else "Maximum altitude above home reached")
                self._trigger(t, est, action, "geofence breached")
        elif not outside:
            s.geofence_breached = False

    # ------------------------------------------------------------------ every frame
    def update(self, t: float, est: Estimate, on_ground: bool, ground_contact_s: float,
               airborne_s: float) -> Setpoint:
        """Advance the state machine to vehicle time ``t`` [s]; returns the setpoint for the
        next frame and sets ``state.controller_active``.

        Args:
            est: the estimate; on_ground: the vehicle rests on the ground;
            ground_contact_s: for how long; airborne_s: for how long it has not touched it.
        """
        s = self.s
        if not s.healthy and t >= self.boot_s:
            s.healthy = True
            s.home_ned_m = est.position_ned_m.copy()
            s.home_yaw_rad = est.yaw_rad
            self._hold_here(est)
            self.say(6, "Ready for takeoff!")
        self._land_detector(t, on_ground, ground_contact_s, airborne_s)
        self._failsafes(t, est)
        sp = self._mode_setpoint(t, est)
        self.setpoint = sp
        if not s.armed:
            s.controller_active = False
        elif s.landed and not s.controller_active:
            up = (sp.position_valid[2] and sp.position_ned_m[2] < est.position_ned_m[2]
                  - TAKEOFF_TRIGGER_M) or sp.velocity_ned_m_s[2] < -TAKEOFF_TRIGGER_M
            if sp.attitude_q is not None or sp.body_rates_rad_s is not None:
                up = sp.thrust > 0.0  # attitude or rates: the motors get what is asked
            s.controller_active = bool(up)
        self._auto_disarm(t)
        return sp

    def _land_detector(self, t: float, on_ground: bool, contact_s: float,
                       airborne_s: float) -> None:
        s = self.s
        if s.landed and s.controller_active and airborne_s >= AIRBORNE_AFTER_S:
            s.landed = False
            self.say(6, "Takeoff detected")
        elif not s.landed and on_ground and contact_s >= float(self.p["LNDMC_TRIG_TIME"]):
            s.landed, s.landed_s = True, t
            s.controller_active = False
            if s.armed:
                self.say(6, "Landing detected")

    def _auto_disarm(self, t: float) -> None:
        s = self.s
        if not (s.armed and s.landed):
            return
        land_t, preflight_t = float(self.p["COM_DISARM_LAND"]), float(self.p["COM_DISARM_PRFLT"])
        took_off = s.landed_s > s.armed_s
        if took_off and land_t > 0.0 and t - s.landed_s >= land_t:
            self.disarm(t, reason="landing")
        elif (not took_off and not s.controller_active and preflight_t > 0.0
              and t - s.armed_s >= preflight_t):
            self.disarm(t, reason="auto preflight disarming")

    def _mode_setpoint(self, t: float, est: Estimate) -> Setpoint:
        s, p = self.s, self.p
        hold = s.hold_ned_m if s.hold_ned_m is not None else est.position_ned_m
        if s.mode is Mode.OFFBOARD and self.offboard is not None:
            o = self.offboard
            if o.attitude_q is not None or o.body_rates_rad_s is not None:
                # PX4: the position and velocity loops do not run; nothing of the position
                # setpoint is flown (reported as the estimate, velocity-only)
                return Setpoint(tuple(est.position_ned_m), (0.0, 0.0, 0.0), est.yaw_rad,
                                (False, False, False), o.attitude_q, o.body_rates_rad_s,
                                o.thrust)
            pos = o.position_ned_m
            vel = o.velocity_ned_m_s or (0.0, 0.0, 0.0)
            yaw = o.yaw_rad if o.yaw_rad is not None else s.hold_yaw_rad
            if pos is None:
                return Setpoint(tuple(est.position_ned_m), vel, yaw, (False, False, False))
            return Setpoint(pos, vel, yaw)
        if s.mode is Mode.TAKEOFF:
            return self._takeoff_setpoint(t, est)
        if s.mode is Mode.LAND:
            xy = s.land_xy if s.land_xy is not None else est.position_ned_m[:2]
            height = s.home_ned_m[2] - est.position_ned_m[2]
            fast, slow = float(p["MPC_Z_V_AUTO_DN"]), float(p["MPC_LAND_SPEED"])
            alt1, alt2 = float(p["MPC_LAND_ALT1"]), float(p["MPC_LAND_ALT2"])
            if height >= alt1:
                v = fast
            elif height <= alt2 or alt1 <= alt2:
                v = slow
            else:
                v = slow + (fast - slow) * (height - alt2) / (alt1 - alt2)
            return Setpoint((xy[0], xy[1], est.position_ned_m[2]), (0.0, 0.0, v),
                            s.hold_yaw_rad, (True, True, False))
        if s.mode is Mode.RETURN:
            return self._return_setpoint(t, est)
        return Setpoint(tuple(hold), (0.0, 0.0, 0.0), s.hold_yaw_rad)

    def _takeoff_setpoint(self, t: float, est: Estimate) -> Setpoint:
        s = self.s
        start = s.takeoff_start if s.takeoff_start is not None else est.position_ned_m
        climb = start[2] - s.takeoff_target_z
        v, a = float(self.p["MPC_TKO_SPEED"]), TAKEOFF_ACCEL_M_S2
        tau = t - s.mode_since_s
        ramp = v / a
        dist = 0.5 * a * tau * tau if tau < ramp else 0.5 * a * ramp * ramp + v * (tau - ramp)
        done = dist >= climb
        dist = min(dist, climb)
        speed = 0.0 if done else (a * tau if tau < ramp else v)
        z = start[2] - dist
        if done and abs(est.position_ned_m[2] - s.takeoff_target_z) < TAKEOFF_DONE_M:
            s.hold_ned_m = np.array([start[0], start[1], s.takeoff_target_z])
            s.hold_yaw_rad = s.home_yaw_rad
            self._set_mode(Mode.HOLD, t)
        return Setpoint((start[0], start[1], z), (0.0, 0.0, -speed), s.home_yaw_rad)

    def _return_setpoint(self, t: float, est: Estimate) -> Setpoint:
        """Climb to RTL_RETURN_ALT above home (if lower), fly home at MPC_XY_CRUISE, land."""
        s, p = self.s, self.p
        home, pos = s.home_ned_m, est.position_ned_m
        start = s.hold_ned_m if s.hold_ned_m is not None else pos
        cruise_z = min(start[2], home[2] - float(p["RTL_RETURN_ALT"]))
        if pos[2] > cruise_z + 0.5:
            return Setpoint((start[0], start[1], cruise_z), (0.0, 0.0, 0.0), s.hold_yaw_rad)
        d = home[:2] - pos[:2]
        dist = math.hypot(d[0], d[1])
        if dist > 0.5:
            carrot = pos[:2] + d / dist * min(dist, float(p["MPC_XY_CRUISE"]))
            return Setpoint((carrot[0], carrot[1], cruise_z), (0.0, 0.0, 0.0), s.hold_yaw_rad)
        self._set_mode(Mode.LAND, t, est)
        return self._mode_setpoint(t, est)
