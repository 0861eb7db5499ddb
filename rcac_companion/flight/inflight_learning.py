"""Learning in flight: the companion closes the position and velocity loops itself, over
MAVLink, and adapts their 9 gains with CT-RCAC while it flies (``fly --learn-in-flight``).

**The law** (:class:`OuterLaw`): the paper's outer P-PI law of
:mod:`rcac_companion.learning.controller`, per NED axis i (x, y, z):

    e = r - y,  e_v = k_p1 e [+ r'] - y',  u = k_p1 e + k_p2 e_v + k_i int(e_v)  [N]

(``ppi_loop`` itself, called as plain Python), the desired force ``F_d = u - m g e_z``
(gravity feed-forward with the profile's mass), turned into a collective thrust T [N] and
roll, pitch [rad] for the reference yaw by the law's ``force_to_attitude``; the attitude
goes out as a quaternion (MAVSDK ``Offboard.set_attitude``: SET_ATTITUDE_TARGET, type mask
7) with the normalized thrust ``T_norm = hover * T / (m g)``.

**The thrust scale** ``hover``: what PX4 itself flies to hover, measured in PX4's Hold after
the take-off (``HOVER_SETTLE_S`` to settle, then ``HOVER_WINDOW_S``): the mean of PX4's
collective thrust setpoints (ATTITUDE_TARGET.thrust, which PX4 streams by default, about
10 Hz) times the cosine of their tilt, corrected by the window's mean vertical acceleration
(:func:`hover_from_hold`). On real PX4 that thrust is its hover-thrust estimate
(``hover_thrust_estimate``, MPC_USE_HTE) plus its velocity integrator; PX4 puts neither on
MAVLink by itself, and MPC_THR_HOVER is only the estimator's start. A vehicle heavier (or
weaker) than its profile then flies the law as the profile's: the force the law asks for is
scaled by the true mass over the profile's, so its accelerations are the ones it computed.
MPC_THR_HOVER (read before take-off; the profile's hover fraction when it cannot be read) is
kept when the Hold gives too few setpoints, tilts or accelerates (said in an event). With
MPC_THR_HOVER alone a vehicle 15 % heavier than its profile hung 0.70 m low under the
sim-learned gains (their z integral is negative), and one 30 % heavier sagged past the
supervisor's 1-m bound within a second of offboard. PX4 keeps its attitude and
rate loops with whatever gains are on the vehicle. Units: SI, NED, body FRD; time is flight
time (the vehicle's clock). The integral is forward Euler over the measured tick interval,
held while its loop saturates (anti-windup by conditional integration: :meth:`OuterLaw.step`).
The law flies every offboard setpoint (the transfer to the start point, the hold, the
mission); the commanded tilt is limited to the supervisor's tilt bound.

**The transfer** to the mission's start point is a minimum-jerk line (s = 10 x^3 - 15 x^4 +
6 x^5 of the way at x = t / T, T = 1.875 d / ``transfer_speed_m_s``: that speed at its peak)
flown with its velocity fed forward (e_v = k_p1 e + r' - y'), whatever the gains' options
say for the mission. The base flight's line (1 m/s from the first tick to the last, no
feed-forward) left the law trailing by about |r'| / k_p1 and overshooting at its end: on the
x500 the error peaked at 0.81 m, 0.2 m under the supervisor's bound, which a loaded
machine's delay crossed (a CI run's "tracking error 1.00 m, 0.99 s into learning"). Seeds
1-3, speed factor 2, the largest error from offboard's start to the scored window: 0.78-0.79 m
with that line, 0.62-0.64 m with this one (`benchmarks/bench_inflight.py`'s
``before_mission_peak_m``). What is left is the overshoot of the sim-learned gains' lightly
damped outer loop (about 0.35 on the ideal model), not the reference.

**The adaptation** (:class:`InFlightRCAC`): CT-RCAC of :mod:`rcac_companion.learning.rcac`
per outer loop (z = y - r, Phi = [e, e_v, int e_v], the applied u; G_f, R_z and R_theta from
a hyperparameter preset or file, x, y, z loops), from the first setpoint after offboard
starts (the transfer to the start point, the hold, the mission) to the end of the mission.
Discretized as follows: between two setpoint ticks the measured signals (Phi, u and z of the
earlier tick) are held (zero-order hold, as the autopilot holds the setpoint); over the
measured interval h the filter G_f is integrated exactly (the matrix exponential of its
realization, through its modes), and the information integrals ``int Phi_f' R_z Phi_f`` and
``int Phi_f' R_z (z - u_f)`` by Simpson's rule on the filter's exact outputs at both ends
and the middle (tests/test_inflight_learning.py checks it against CT-RCAC's ODE integrated
finely). The gains are the minimizer of the paper's cost with the prior centred on the start gains
instead of zero,

    J(theta) = int zhat' R_z zhat + (theta - theta0)' R_theta (theta - theta0),
    theta* = (R_theta + int Phi_f' R_z Phi_f)^-1 (R_theta theta0 - int Phi_f' R_z (z - u_f)),

so that the flight starts from gains that fly (never from zero in the air) and R_theta says
how much the data must show before they move. With theta0 = 0 it is the learning run's
minimizer. The new gains are checked by the supervisor
(:mod:`rcac_companion.flight.learning_supervisor`) before they are applied.

**Start gains** (:func:`start_gains`): a gains file (``learn``'s, for this vehicle: a file
whose provenance names another vehicle is refused), or ``baseline``: PX4's default gains of
the profile's airframe in the law's terms (the matched mapping's inverse,
:func:`rcac_companion.transfer.px4_mapping.px4_to_gains`). The inner-loop rows of the start
gains are carried into the learned gains file unchanged (PX4 flies the attitude).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from rcac_companion.errors import RcacError
from rcac_companion.flight.identification_flight import euler_to_quaternion, tilt_deg
from rcac_companion.flight.learning_supervisor import Supervisor, SupervisorLimits
from rcac_companion.flight.offboard_flight import FlightAbort, FlightPlan, OffboardFlight
from rcac_companion.flight.swing_monitor import SwingLimits, SwingMonitor
from rcac_companion.learning.controller import ControllerOptions, force_to_attitude, ppi_loop
from rcac_companion.learning.rcac import realize_filter

OUTER = ("x", "y", "z")
THRUST_CLIP = (0.02, 0.98)  # the normalized thrust sent is clipped here (the supervisor
# aborts well inside: SupervisorLimits.thrust_min/max)

RELATIVE_FLOOR = 0.2  # gain units (SI): see InFlightLearningFlight.report
TRACE_ENV = "RCAC_COMPANION_INFLIGHT_TRACE"  # a path: the setpoint trace written there (bench)
MIN_JERK_PEAK = 1.875  # a minimum-jerk line's peak speed over its mean
HOVER_SETTLE_S = 1.0  # flight s in PX4's Hold after the take-off before the hover is measured
HOVER_WINDOW_S = 2.0  # flight s over which PX4's own collective thrust is averaged
HOVER_MIN_SAMPLES = 5
HOVER_MAX_TILT_DEG = 10.0
HOVER_MAX_ACCEL_M_S2 = 1.0
_ppi = ppi_loop.py_func
_force_to_attitude = force_to_attitude.py_func


# ---------------------------------------------------------------- start gains
@dataclass(frozen=True)
class StartGains:
    """Where a learning flight starts: ``values`` (6, 3) SI gains (rows x, y, z, roll, pitch,
    yaw), ``label`` (a file name or ``baseline``), the law's ``options``."""

    values: np.ndarray
    label: str
    options: ControllerOptions = ControllerOptions()
    path: Path | None = None


def baseline_gains(vehicle) -> np.ndarray:
    """PX4's default gains of ``vehicle``'s airframe as the law's (6, 3) SI gains: the outer
    rows by the matched mapping's inverse (the law then has PX4's proportional, damping and
    integral coefficients), the inner rows by it too or, where a PX4 attitude loop has no
    matched equivalent (x500's roll: its integral is too large for its stiffness), by the
    structure-aware one (the inner rows are carried, not flown by the companion)."""
    from rcac_companion.transfer.px4_mapping import Mapping, _loop_from_px4, px4_to_gains
    from sim.px4_parameters import px4_defaults

    values = px4_defaults(vehicle.px4_airframe)
    try:
        return px4_to_gains(values, vehicle, Mapping.MATCHED)
    except RcacError:
        out = px4_to_gains(values, vehicle, Mapping.STRUCTURE_AWARE)
    m = vehicle.mass_kg
    for rows, (k, p, i) in ((slice(0, 2), ("MPC_XY_P", "MPC_XY_VEL_P_ACC", "MPC_XY_VEL_I_ACC")),
                            (slice(2, 3), ("MPC_Z_P", "MPC_Z_VEL_P_ACC", "MPC_Z_VEL_I_ACC"))):
        out[rows] = _loop_from_px4(values[k], m * values[p], m * values[i], Mapping.MATCHED)
    return out


def start_gains(spec: str | Path, vehicle) -> StartGains:
    """``baseline`` or a gains file (module docstring); refuses a file learned for another
    vehicle profile, and outer gains that do not fly (a k_p1 or k_p2 not positive)."""
    if str(spec) == "baseline":
        return StartGains(baseline_gains(vehicle), "baseline")
    from rcac_companion.gains import load_gains
    from rcac_companion.learning.hyperparameters import controller_options

    path = Path(spec)
    gains = load_gains(path)
    prov = gains.provenance or {}
    learned_for = prov.get("vehicle", {})
    name = learned_for.get("name") if isinstance(learned_for, dict) else learned_for
    if name and name != vehicle.name:
        raise RcacError(f"--start-gains {path}: learned for the vehicle {name!r}, this flight "
                        f"is {vehicle.name!r}; learn for it (`rcac-companion learn --vehicle "
                        f"{vehicle.name}`) or start from baseline; nothing was changed")
    options = ControllerOptions()
    table = (prov.get("hyperparameters") or {}).get("controller")
    if isinstance(table, dict):
        options = controller_options(table, f"{path} [provenance.hyperparameters.controller]")
    if not options.gravity_feedforward:
        raise RcacError(f"--start-gains {path}: learned without gravity feed-forward; the "
                        "in-flight law needs it")
    outer = gains.values[:3, :2]
    if not np.all(outer > 0.0):
        raise RcacError(f"--start-gains {path}: outer k_p1 and k_p2 must be positive to fly, "
                        f"got {np.round(gains.values[:3], 4).tolist()}")
    return StartGains(gains.values.copy(), path.name, options, path)


# ---------------------------------------------------------------- the law
@dataclass
class OuterCommand:
    """One tick of the outer law: attitude [rad], normalized thrust, and what the RCAC
    needs (per loop z = y - r, Phi = [e, e_v, int e_v], u [N]), and the thrust [N]."""

    roll: float
    pitch: float
    yaw: float
    thrust: float
    thrust_n: float
    z: np.ndarray
    phi: np.ndarray
    u: np.ndarray

    @property
    def quaternion(self) -> tuple[float, ...]:
        return euler_to_quaternion(self.roll, self.pitch, self.yaw)


class OuterLaw:
    """The outer P-PI law (module docstring) with gains ``gains`` (3, 3) [k_p1, k_p2, k_i].

    Args:
        gains: x, y, z rows (SI).
        options: the law's options (gravity feed-forward, velocity feed-forward, thrust
            mode, tilt limit).
        mass_kg, gravity_m_s2: the profile's.
        hover: normalized hover thrust (MPC_THR_HOVER).
        max_tilt_deg: commanded tilt limit [deg] (the smaller of this and the options').
    """

    def __init__(self, gains, options: ControllerOptions, mass_kg: float, gravity_m_s2: float,
                 hover: float, max_tilt_deg: float) -> None:
        self.gains = np.asarray(gains, dtype=float).reshape(3, 3).copy()
        self.options = options
        self.mass, self.g = float(mass_kg), float(gravity_m_s2)
        if not 0.05 <= hover <= 0.95:
            raise RcacError(f"hover thrust {hover:g} outside [0.05, 0.95]")
        self.hover = float(hover)
        tilt = max_tilt_deg if options.max_tilt_deg is None else min(max_tilt_deg,
                                                                     options.max_tilt_deg)
        self.max_tilt = math.radians(tilt)
        self.integral = np.zeros(3)
        self.held = [0, 0, 0]  # ticks each loop's integral was held (anti-windup)

    def step(self, dt: float, pos, vel, q, ref_pos, ref_vel, yaw_ref: float,
             feedforward: bool | None = None) -> OuterCommand:
        """The command for the estimate (position NED [m], velocity [m/s], attitude q) and the
        reference (position, velocity, yaw); the integrals advance by ``dt`` [s] after, each
        unless its loop saturates (anti-windup, conditional integration): x and y hold while
        the commanded tilt is at its limit and their increment would lean further the same
        way (k_i e_v of the sign of the horizontal force asked for); z holds while the
        normalized thrust is outside ``THRUST_CLIP`` (or the force at ``max_thrust_n``) and
        its increment would push it further out. ``held`` counts the ticks each held.
        ``feedforward``: the reference velocity fed forward (None: as the options say)."""
        opts = self.options
        use_ff = opts.velocity_feedforward if feedforward is None else feedforward
        z, phi, u = np.empty(3), np.empty((3, 3)), np.empty(3)
        f, ev = np.empty(3), np.empty(3)
        for i in range(3):
            kp1, kp2, ki = self.gains[i]
            e = float(ref_pos[i] - pos[i])
            ff = float(ref_vel[i]) if use_ff else 0.0
            ui, e_v = _ppi(kp1, kp2, ki, e, float(vel[i]), float(self.integral[i]), ff)
            phi[i] = (e, e_v, self.integral[i])
            z[i] = -e
            u[i] = ui
            ev[i] = e_v
            f[i] = ui * opts.outer_force_scale[i]
        w, x, y, zq = q
        r13 = 2.0 * (x * zq + w * y)
        r23 = 2.0 * (y * zq - w * x)
        r33 = 1.0 - 2.0 * (x * x + y * y)
        fz = f[2] - self.mass * self.g
        thrust_n, roll, pitch = _force_to_attitude(
            f[0], f[1], fz, yaw_ref, r13, r23, r33,
            opts.thrust_mode.value == "projected", self.max_tilt)
        thrust_capped = opts.max_thrust_n is not None and thrust_n > opts.max_thrust_n
        if thrust_capped:
            thrust_n = opts.max_thrust_n
        thrust = self.hover * thrust_n / (self.mass * self.g)
        # anti-windup: which way each integral's increment pushes the force (N, NED)
        push = self.gains[:, 2] * ev
        tilted = math.atan2(math.hypot(f[0], f[1]), -fz) > self.max_tilt
        hold = [tilted and push[i] * f[i] > 0.0 for i in range(2)]
        high = thrust_capped or thrust > THRUST_CLIP[1]  # up is -z: more thrust, push < 0
        low = thrust < THRUST_CLIP[0]
        hold.append((high and push[2] < 0.0) or (low and push[2] > 0.0))
        for i in range(3):
            if hold[i]:
                self.held[i] += 1
            else:
                self.integral[i] += ev[i] * dt
        return OuterCommand(roll, pitch, yaw_ref, thrust, thrust_n, z, phi, u)


def hover_from_hold(thrust, cos_tilt, vz_start_m_s: float, vz_end_m_s: float,
                    window_s: float, gravity_m_s2: float) -> float:
    """The normalized hover thrust from what PX4 flew in its own Hold: ``thrust`` (n,) its
    collective thrust setpoints (ATTITUDE_TARGET.thrust), ``cos_tilt`` (n,) the cosine of
    their tilt, the vertical velocity (NED, down positive) [m/s] at the window's start and
    end, the window [s]. From T_norm cos(tilt) = hover (1 + a_up / g) averaged over the
    window, with a_up = -(vz_end - vz_start) / window [m/s^2] (drag neglected)."""
    t = np.asarray(thrust, dtype=float) * np.asarray(cos_tilt, dtype=float)
    a_up = -(float(vz_end_m_s) - float(vz_start_m_s)) / float(window_s)
    return float(np.mean(t)) / (1.0 + a_up / float(gravity_m_s2))


class AttitudeTargets:
    """PX4's ATTITUDE_TARGET as received (MAVSDK MavlinkDirect callbacks, on MAVSDK's
    threads): (thrust, cos tilt) of each one that carries an attitude (type mask without
    ATTITUDE_IGNORE)."""

    ATTITUDE_IGNORE = 0x80

    def __init__(self, direct) -> None:
        self.direct = direct
        self.samples: list[tuple[float, float]] = []
        self.handle = None

    def start(self) -> None:
        self.handle = self.direct.subscribe_message("ATTITUDE_TARGET", self._on_message)

    def stop(self) -> None:
        if self.handle is not None:
            try:
                self.direct.unsubscribe_message(self.handle)
            except Exception:  # noqa: BLE001 - closing must not fail
                pass
            self.handle = None

    def _on_message(self, msg, _user) -> None:
        try:
            f = json.loads(msg.fields_json)
            if int(f.get("type_mask", 0)) & self.ATTITUDE_IGNORE:
                return
            w, x, y, z = (float(v) for v in f["q"])
            thrust = float(f["thrust"])
        except (ValueError, KeyError, TypeError):
            return
        n = w * w + x * x + y * y + z * z
        if not (math.isfinite(thrust) and n > 0.5):
            return
        self.samples.append((thrust, 1.0 - 2.0 * (x * x + y * y) / n))


# ---------------------------------------------------------------- the adaptation
class InFlightRCAC:
    """CT-RCAC of the three outer loops, discretized for held signals (module docstring):
    about 0.13 ms a tick for the three loops.

    Args:
        hyperparameters: a :class:`~rcac_companion.learning.hyperparameters.Hyperparameters`
            (its x, y, z loops are used).
        theta0: (3, 3) start gains, the prior's centre.
        r_theta_scale: R_theta of the flight = this x the hyperparameters' (the presets'
            R_theta are for a run from zero; a flight from gains that fly needs the data
            to show more before they move).
    """

    def __init__(self, hyperparameters, theta0, r_theta_scale: float = 1.0) -> None:
        if not (math.isfinite(r_theta_scale) and r_theta_scale > 0.0):
            raise RcacError(f"R_theta scale must be positive, got {r_theta_scale:g}")
        self.theta0 = np.asarray(theta0, dtype=float).reshape(3, 3).copy()
        self.loops = []
        for name in OUTER:
            hp = hyperparameters.loops[name]
            real = realize_filter(hp.gf_num, hp.gf_den)
            self.loops.append({
                "a": real.a, "b": real.b, "c": real.c, "r_z": float(hp.r_z),
                "r_theta": r_theta_scale * np.asarray(hp.r_theta, dtype=float),
                "xf": np.zeros((real.order, 4)),  # filter states of Phi (3) and u
                "info": np.zeros((3, 3)), "beta": np.zeros(3),
            })
        # exp(A h) = V diag(exp(lambda h)) V^-1 (the filters' poles are distinct and stable,
        # so A is invertible and B_d = A^-1 (A_d - I) b): no matrix exponential per tick;
        # repeated poles take scipy's expm, imported here, before the flight
        self._modes = []
        for lp in self.loops:
            lam, vec = np.linalg.eig(lp["a"])
            distinct = lam.size == np.unique(np.round(lam, 9)).size
            if distinct and np.linalg.cond(vec) < 1e8:
                self._modes.append((lam, vec, np.linalg.inv(vec), np.linalg.inv(lp["a"])))
            else:
                from scipy.linalg import expm

                self._modes.append(expm)
        self.time_s = 0.0

    def _discrete(self, i: int, h: float) -> tuple[np.ndarray, np.ndarray]:
        """(A_d, B_d) of loop ``i``'s filter for a hold of ``h`` [s] (exact)."""
        lp, mode = self.loops[i], self._modes[i]
        if callable(mode):
            n = lp["a"].shape[0]
            m = np.zeros((n + 1, n + 1))
            m[:n, :n], m[:n, n] = lp["a"] * h, lp["b"] * h
            e = mode(m)
            return e[:n, :n], e[:n, n]
        lam, vec, inv, a_inv = mode
        ad = np.real(vec @ np.diag(np.exp(lam * h)) @ inv)
        return ad, a_inv @ ((ad - np.eye(ad.shape[0])) @ lp["b"])

    def advance(self, h: float, z, phi, u) -> None:
        """Integrate over ``h`` [s] with ``z`` (3,), ``phi`` (3, 3) and ``u`` (3,) held."""
        if not h > 0.0:
            return
        for i, lp in enumerate(self.loops):
            ad, bd = self._discrete(i, h)
            am, bm = self._discrete(i, 0.5 * h)
            v = np.array([phi[i][0], phi[i][1], phi[i][2], u[i]])
            c, xf = lp["c"], lp["xf"]
            f0 = c @ xf
            fm = c @ (am @ xf + np.outer(bm, v))
            lp["xf"] = ad @ xf + np.outer(bd, v)
            f1 = c @ lp["xf"]
            w = h / 6.0 * lp["r_z"]  # Simpson's rule on the filter's outputs
            lp["info"] += w * (np.outer(f0[:3], f0[:3]) + 4.0 * np.outer(fm[:3], fm[:3])
                               + np.outer(f1[:3], f1[:3]))
            lp["beta"] += w * (f0[:3] * (z[i] - f0[3]) + 4.0 * fm[:3] * (z[i] - fm[3])
                               + f1[:3] * (z[i] - f1[3]))
        self.time_s += h

    def gains(self) -> np.ndarray:
        """theta* (3, 3) of the three loops."""
        out = np.empty((3, 3))
        for i, lp in enumerate(self.loops):
            rt = lp["r_theta"]
            out[i] = np.linalg.solve(np.diag(rt) + lp["info"], rt * self.theta0[i] - lp["beta"])
        return out


# ---------------------------------------------------------------- the flight
@dataclass(frozen=True)
class LearningConfig:
    """How a learning flight flies and learns.

    Attributes:
        start: the start gains.
        hyperparameters: CT-RCAC's (a Hyperparameters object).
        mass_kg, gravity_m_s2: the profile's, for the gravity feed-forward and thrust scale.
        hover: the vehicle's normalized hover thrust (MPC_THR_HOVER).
        limits: the supervisor's.
        learn: adapt the gains (False: fly the law with the start gains, for comparison).
        vehicle_name: for the gains file's provenance.
        hover_from: where ``hover`` came from (said in the report and provenance).
        r_theta_scale: R_theta of the flight = this x the hyperparameters'.
        measure_hover: the thrust scale from PX4's Hold after the take-off (False: ``hover``).
        swing: the swing monitor's limits (:mod:`rcac_companion.flight.swing_monitor`;
            None: no monitor). It runs only while learning.
    """

    start: StartGains
    hyperparameters: object
    mass_kg: float
    gravity_m_s2: float
    hover: float
    limits: SupervisorLimits = SupervisorLimits()
    learn: bool = True
    vehicle_name: str = ""
    hover_from: str = "MPC_THR_HOVER"
    r_theta_scale: float = 1.0
    measure_hover: bool = True
    swing: SwingLimits | None = SwingLimits()


@dataclass
class LearningRecord:
    """What the learning did: gains over time (flight time [s], 9 outer gains)."""

    t: list = field(default_factory=list)
    gains: list = field(default_factory=list)


class InFlightLearningFlight(OffboardFlight):
    """:class:`OffboardFlight` whose setpoints are the companion's attitude and thrust
    (module docstring), with CT-RCAC adapting the outer gains during the mission and the
    supervisor watching every tick; a breach is a :class:`FlightAbort` (Hold, land)."""

    def __init__(self, autopilot, plan: FlightPlan, config: LearningConfig, observers=(),
                 stop=None, display=None) -> None:
        super().__init__(autopilot, plan, observers, stop, display)
        self.config = config
        start = config.start.values
        self.law = OuterLaw(start[:3], config.start.options, config.mass_kg,
                            config.gravity_m_s2, config.hover, config.limits.max_tilt_deg)
        self.rcac = InFlightRCAC(config.hyperparameters, start[:3], config.r_theta_scale)
        self.supervisor = Supervisor(start[:3], config.limits)
        self.swing = (SwingMonitor(plan.rate_hz, config.swing)
                      if config.learn and config.swing is not None else None)
        self.record = LearningRecord()
        self._last_t: float | None = None
        self._held = None
        self._primed = False
        self.learned_ticks = 0
        self.hover_from = config.hover_from
        self.hover_measured: dict = {}
        # per setpoint: (the estimate's north [m] as received, the thrust sent): the timing
        # bench matches them with what the vehicle sent and received (TRACE_ENV)
        self.trace: list[tuple[float, float]] = []

    async def _in_hold_before_offboard(self) -> None:
        """The thrust scale from PX4's own Hold (module docstring, "The thrust scale"): after
        ``HOVER_SETTLE_S`` in Hold, PX4's collective thrust setpoints (ATTITUDE_TARGET) over
        ``HOVER_WINDOW_S``, tilt- and acceleration-corrected (:func:`hover_from_hold`); the law
        keeps MPC_THR_HOVER (or the profile's) when too few arrive, the vehicle tilts or
        accelerates, or the result is outside [0.05, 0.95], and says why."""
        if not self.config.measure_hover:
            return
        try:
            from mavsdk.plugins.mavlink_direct import MavlinkDirect

            targets = AttitudeTargets(MavlinkDirect(self.ap.system._system))
            targets.start()
        except Exception as exc:  # noqa: BLE001 - no MavlinkDirect: the parameter's hover
            self._hover_kept(f"ATTITUDE_TARGET not subscribed ({exc})")
            return
        try:
            await self._in_hold_for(HOVER_SETTLE_S)
            n0, vz0, t0 = len(targets.samples), float(self.tel.velocity[2]), self.now()
            await self._in_hold_for(HOVER_WINDOW_S)
            samples = targets.samples[n0:]
            vz1, t1 = float(self.tel.velocity[2]), self.now()
        finally:
            targets.stop()
        if len(samples) < HOVER_MIN_SAMPLES:
            self._hover_kept(f"{len(samples)} ATTITUDE_TARGET in {t1 - t0:.1f} s of Hold")
            return
        thrust, cos_tilt = (np.array(c) for c in zip(*samples))
        a_up = -(vz1 - vz0) / (t1 - t0)
        tilt = math.degrees(math.acos(min(1.0, float(cos_tilt.min()))))
        hover = hover_from_hold(thrust, cos_tilt, vz0, vz1, t1 - t0, self.config.gravity_m_s2)
        self.hover_measured = {"hover": hover, "samples": len(samples), "window_s": t1 - t0,
                               "max_tilt_deg": tilt, "a_up_m_s2": a_up,
                               "parameter": self.config.hover}
        if tilt > HOVER_MAX_TILT_DEG or abs(a_up) > HOVER_MAX_ACCEL_M_S2 \
                or not 0.05 <= hover <= 0.95:
            self._hover_kept(f"PX4's Hold was not steady (tilt up to {tilt:.1f} deg, "
                             f"{a_up:+.2f} m/s^2 up) or its hover {hover:.3f} is implausible")
            return
        self.law.hover = hover
        self.hover_from = (f"PX4's Hold: ATTITUDE_TARGET thrust, {len(samples)} over "
                           f"{t1 - t0:.1f} s ({self.config.hover_from} {self.config.hover:.3f})")
        self.event("info", f"hover thrust {hover:.3f} from {self.hover_from}")

    async def _line(self, a: np.ndarray, b: np.ndarray) -> None:
        """The transfer to the start point (module docstring, "The transfer"): a minimum-jerk
        line, its peak speed ``transfer_speed_m_s``, its velocity [m/s] given to
        :meth:`_send` (fed forward)."""
        dist = float(np.linalg.norm(b - a))
        duration = MIN_JERK_PEAK * dist / self.plan.transfer_speed_m_s
        yaw = self.plan.mission.yaw_rad
        async for tau in self._ticks(duration):
            x = min(1.0, tau / duration) if duration > 0 else 1.0
            s = x ** 3 * (10.0 - 15.0 * x + 6.0 * x * x)
            ds = 30.0 * x * x * (1.0 - x) ** 2 / duration if duration > 0 else 0.0
            self._send(a + s * (b - a), ds * (b - a), yaw)
            self.display(self.phase, self.now(), self._error())

    def _hover_kept(self, why: str) -> None:
        self.event("warning", f"hover thrust: {why}; the law keeps {self.config.hover:.3f} from "
                   f"{self.config.hover_from}")

    async def _in_hold_for(self, flight_s: float) -> None:
        end = self.now() + flight_s
        while self.now() < end:
            self._check()
            await self.sleep(0.05)

    def _send(self, pos: np.ndarray, vel: np.ndarray, yaw: float) -> None:
        from mavsdk.plugins.offboard import Attitude

        t = self.now()
        period = 1.0 / self.plan.rate_hz
        elapsed = period if self._last_t is None else max(t - self._last_t, 0.0)
        dt = min(elapsed, 3 * period)  # the law's and the RCAC's step
        self._last_t = t
        learning = self.config.learn and self.phase in ("transfer", "mission")
        est_p = self.tel.position if self.tel.position is not None else np.asarray(pos)
        if learning and self._held is not None:
            self.rcac.advance(dt, *self._held)
            theta = self.rcac.gains()
            if self.swing is not None:  # the horizontal gains backed off a swing
                for line in self.swing.update(t, elapsed, est_p[:2] - np.asarray(pos)[:2],
                                              self.phase == "mission"):
                    self.event("warning", line)
                theta[:2] *= self.swing.factor[:, None]
            why = self.supervisor.gains(t, theta)
            if why:
                raise FlightAbort(f"supervisor: {why}")
            self.law.gains = theta
            self.learned_ticks += 1
        est_v = self.tel.velocity if self.tel.velocity is not None else np.zeros(3)
        q = self.tel.quaternion
        # the transfer's straight line is fed forward (module docstring, "The transfer")
        cmd = self.law.step(dt, est_p, est_v, q, pos, vel, yaw,
                            True if self.phase == "transfer" else None)
        if self._primed:  # the setpoint before offboard starts is not a tick of the loop
            why = self.supervisor.tick(t, tilt_deg(q), cmd.thrust,
                                       float(np.linalg.norm(est_p - pos)),
                                       t - self.tel.last_position_t)
            if why:
                raise FlightAbort(f"supervisor: {why}")
        thrust = min(max(cmd.thrust, THRUST_CLIP[0]), THRUST_CLIP[1])
        self.trace.append((float(est_p[0]), float(thrust)))
        self.ap.offboard.set_attitude(Attitude(math.degrees(cmd.roll), math.degrees(cmd.pitch),
                                               math.degrees(cmd.yaw), float(thrust)))
        # held over the next interval; not the setpoint before offboard starts
        self._held = (cmd.z, cmd.phi, cmd.u) if learning and self._primed else None
        self.last_setpoint = np.asarray(pos, dtype=float)
        self.setpoints += 1
        self.samples.setpoint_t.append(t)
        self.timing.setpoint(t)
        self._notify("setpoint", t, pos, vel if self.plan.feedforward else None, yaw)
        self._notify("attitude_setpoint", t, cmd.quaternion, None, float(thrust))
        if self._primed and self.phase in ("transfer", "mission"):
            g9 = self.law.gains.reshape(9)
            self.record.t.append(t)
            self.record.gains.append(g9.copy())
            self._notify("outer_gains", t, g9)
        self._primed = True

    def final_gains(self) -> np.ndarray:
        """The 18 gains after the flight: the outer rows as last applied, the inner rows
        the start's."""
        out = self.config.start.values.copy()
        out[:3] = self.law.gains
        return out

    def report(self) -> dict:
        """Plain data for the summary: start and final outer gains, their largest relative
        change, ticks learned, the supervisor's breach and largest setpoint gap."""
        start = self.config.start.values[:3]
        final = self.law.gains
        rel = np.abs(final - start) / np.maximum(np.abs(start), 1e-9)
        # against max(|start|, RELATIVE_FLOOR): a gain near zero (a k_i of -0.03) is measured
        # against the floor, not its own size
        rel_floor = np.abs(final - start) / np.maximum(np.abs(start), RELATIVE_FLOOR)
        return {
            "learn": self.config.learn,
            "start_gains": self.config.start.label,
            "start_outer": start.tolist(),
            "final_outer": final.tolist(),
            "max_relative_change": float(rel.max()),
            "max_change_floored": float(rel_floor.max()),
            "learned_ticks": self.learned_ticks,
            "learned_s": self.rcac.time_s,
            "supervisor_breach": self.supervisor.breach,
            "max_setpoint_gap_s": self.supervisor.max_gap_seen_s,
            "max_gain_rate_fraction": self.supervisor.max_rate_fraction,
            "loop_timing": self.supervisor.timing(),
            "hover": self.law.hover,
            "hover_from": self.hover_from,
            "hover_parameter": self.config.hover,
            "hover_measured": self.hover_measured,
            "r_theta_scale": self.config.r_theta_scale,
            "limits": self.config.limits.as_dict(),
            "swing": None if self.swing is None else self.swing.summary(),
        }


def learned_gains_provenance(flight: InFlightLearningFlight, result: str, recording,
                             mission_name: str) -> dict:
    """The provenance of the gains file a learning flight writes."""
    from rcac_companion import __version__

    cfg = flight.config
    prov = {
        "software": f"rcac-companion {__version__}",
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "method": "CT-RCAC in flight on the companion (outer loops over MAVLink), prior on "
                  "the start gains; inner rows carried from the start gains",
        "flight": str(recording) if recording else "",
        "flight_result": result,
        "complete": result == "completed",
        "mission": mission_name,
        "vehicle": {"name": cfg.vehicle_name, "mass_kg": cfg.mass_kg},
        "hover_thrust": flight.law.hover,
        "hover_from": flight.hover_from,
        "start_gains": cfg.start.label,
        "learned_s": flight.rcac.time_s,
        "hyperparameters": cfg.hyperparameters.as_dict(),
        "r_theta_scale": cfg.r_theta_scale,
        "supervisor": cfg.limits.as_dict(),
        "supervisor_breach": flight.supervisor.breach or "",
    }
    if flight.swing is not None:  # the x and y rows as backed off (swing_monitor)
        sw = flight.swing.summary()
        prov["swing"] = {"amplitude_m": sw["amplitude_m"], "backoffs": len(sw["backoffs"]),
                         "factor": sw["factor"]}
    return prov


# ---------------------------------------------------------------- fly --learn-in-flight
@dataclass
class InFlightLearning:
    """What ``fly --learn-in-flight`` asks (the session's ``FlyRequest.learning``).

    Attributes:
        start: the start gains; hyperparameters: CT-RCAC's; limits: the supervisor's.
        learn: adapt (False: fly the law with the start gains only).
        measure_hover: the thrust scale from PX4's Hold (False: MPC_THR_HOVER as given).
        swing: when the horizontal gains back off a swing (None: never).
        upload_learned: map the final gains (``mapping``, ``clamp``, the attitude loops'
            ``min_phase_margin_deg``) and upload them verified, only after a completed flight.
        flight: the flight, once made.
    """

    start: StartGains
    hyperparameters: object
    limits: SupervisorLimits = SupervisorLimits()
    learn: bool = True
    upload_learned: bool = False
    mapping: str = "matched"
    clamp: bool = False
    min_phase_margin_deg: float = 45.0
    r_theta_scale: float = 1.0
    measure_hover: bool = True
    swing: SwingLimits | None = SwingLimits()
    flight: InFlightLearningFlight | None = None


async def learning_flight(req, ap, observers, stop, display) -> InFlightLearningFlight:
    """The flight of a ``FlyRequest`` with ``learning``: the hover thrust read from the vehicle
    (MPC_THR_HOVER; the profile's hover fraction if it cannot be read), the fallback of the
    one the flight measures in PX4's Hold (module docstring, "The thrust scale")."""
    from rcac_companion.flight.parameters import ParameterError, VehicleParameters

    lr, vehicle = req.learning, req.vehicle
    try:
        hover = await VehicleParameters(ap.param).read("MPC_THR_HOVER")
        hover_from = "MPC_THR_HOVER"
    except ParameterError:
        hover, hover_from = vehicle.hover_thrust_fraction, f"the profile {vehicle.name!r}"
    config = LearningConfig(lr.start, lr.hyperparameters, vehicle.mass_kg,
                            vehicle.gravity_m_s2, float(hover), lr.limits, lr.learn,
                            vehicle.name, hover_from, lr.r_theta_scale, lr.measure_hover,
                            lr.swing)
    flight = InFlightLearningFlight(ap, req.plan, config, observers, stop, display)
    lr.flight = flight
    then = ", then measured in PX4's Hold" if lr.measure_hover else ", --learn-hover parameter"
    req.say(f"learning in flight: outer loops on the companion at {req.plan.rate_hz:g} Hz from "
            f"{lr.start.label} (hover thrust {hover:.3f} from {hover_from}{then}); CT-RCAC "
            f"{'on' if lr.learn else 'off'} ({lr.hyperparameters.name}, R_theta x"
            f"{lr.r_theta_scale:g})")
    return flight


def learned_gains_path(recording: Path | None, out_stem: Path, complete: bool) -> Path:
    """Beside the recording (or the flight's outputs): ``<name>-inflight-gains.toml``, or
    ``-inflight-gains-partial.toml`` for a flight that did not complete."""
    base = Path(recording).with_suffix("") if recording else out_stem
    return base.with_name(base.name + ("-inflight-gains.toml" if complete
                                       else "-inflight-gains-partial.toml"))


async def finish_learning(req, params, outcome, summary: dict, say) -> None:
    """After the flight: the learning's report in the summary, the gains file written (partial
    when the flight did not complete) and, with ``upload_learned`` after a completed flight
    only, the final gains mapped and uploaded verified."""
    from rcac_companion.gains import GainSet, save_gains

    lr = req.learning
    flight = lr.flight
    if flight is None:
        return
    summary["learning"] = flight.report()
    complete = outcome.result == "completed"
    path = learned_gains_path(summary.get("recording"), req.out_stem, complete)
    final = flight.final_gains()
    prov = learned_gains_provenance(flight, outcome.result, summary.get("recording"),
                                    req.plan.mission.name)
    errors = {"flight_rms_m": {k: float(v) for k, v in outcome.rms.items()}} \
        if outcome.rms else {}
    try:
        save_gains(GainSet(final, prov, errors), path)
        summary["learned_gains"] = str(path)
        say(f"learned gains{'' if complete else ' (partial: the flight did not complete)'}: "
            f"{path} (outer gains moved at most "
            f"{100 * summary['learning']['max_change_floored']:.1f} % from the start, against "
            f"max(|start|, {RELATIVE_FLOOR:g}))")
    except (OSError, RcacError) as exc:
        summary["learned_gains"] = None
        say(f"the learned gains could not be written: {exc}")
    trace_path = os.environ.get(TRACE_ENV)
    if trace_path:
        Path(trace_path).write_text(json.dumps(flight.trace))
    summary["learned_uploaded"] = {}
    if not lr.upload_learned:
        return
    if not (complete and outcome.landed and not outcome.link_lost):
        say("--upload-learned: nothing uploaded (the flight did not complete)")
        return
    from rcac_companion.transfer.px4_mapping import Mapping, gains_to_px4, with_phase_margin

    try:
        mapped = with_phase_margin(gains_to_px4(final, req.vehicle, Mapping.parse(lr.mapping),
                                                clamp=lr.clamp),
                                   req.vehicle, None, lr.min_phase_margin_deg)
        # only the position controller's: the flight learned the outer loops, not PX4's
        # attitude loops (whose parameters stay as flown)
        outer = {n: v for n, v in mapped.values.items() if n.startswith("MPC_")}
        current = await params.read_many(list(outer))
        report = await params.upload(outer, current)
    except Exception as exc:  # noqa: BLE001 - a refused mapping or upload: said, not raised
        say(f"--upload-learned: not uploaded: {exc}")
        summary["learned_upload_error"] = str(exc)
        return
    summary["learned_uploaded"] = report.written
    say(f"--upload-learned: {len(report.written)} position-controller parameters mapped "
        f"({lr.mapping}) and uploaded (verified); the next flight flies them in PX4's own "
        "position controller")


def read_outer_gains(recording: Path) -> tuple[np.ndarray, np.ndarray]:
    """The gains over time of a learning flight's recording: (t [s], (n, 9) gains)."""
    from rcac_companion.records.mcap_reader import sample_columns
    from rcac_companion.records.mcap_scan import scan_mcap
    from rcac_companion.records.recorder import FlightRecorder

    topic = "/samples/outer_gains"
    keys = tuple(k for k, _ in FlightRecorder.OUTER_GAINS_COLUMNS)
    cols = sample_columns(scan_mcap(Path(recording), [topic]), topic, keys)
    return cols["t_s"], np.column_stack([cols[k] for k in keys[1:]]) if cols["t_s"].size \
        else np.empty((0, 9))
