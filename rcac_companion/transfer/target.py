"""Fly a controller in the realistic target plant: the transfer experiment.

Two controllers share one loop and one actuator path (normalized motor commands ->
ESC -> lagged, saturated rotors):

- ``PX4``: the PX4-like cascade of :mod:`sim.px4_autopilot` with a PX4 parameter set
  (baseline, degraded, or learned gains mapped to PX4 parameters);
- ``PPI``: the paper's own law with the learned gains (:func:`controller.ppi_update`), as
  the paper flew it in its Simulink target.

Each physics step (RK4, held inputs) the true state enters a delay line; at every rate-loop
tick the controller gets the delayed state plus seeded noise, the gyro low-passed. A run
that produces non-finite numbers, strays more than 20 m from the reference or tilts past
89 deg is stopped and reported unstable, never as a crash; so is one whose tracking error
keeps growing (RMS of the last quarter of the scored window above 2x that of its second
quarter and above 2 cm).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from rcac_companion.learning.controller import M_SIZE, ControllerOptions, ppi_update
from rcac_companion.missions import Mission, reference
from sim.aot import kernel, njit
from sim.environment import TargetEnvironment
from sim.px4_autopilot import S_SIZE, parameter_vector, px4_update
from sim.rotations import quat_to_rotation, rotation_to_euler321
from sim.sensors import (
    N_ATT,
    N_GYRO,
    N_POS,
    N_VEL,
    EstimatorError,
    biquad,
    perturb_quaternion,
)
from sim.target_plant import (
    hover_state,
    plant_parameters,
    plant_step,
    rotor_command,
    rotor_wrench,
)
from sim.vehicle_profile import VehicleProfile
from sim.wind import wind_series

MAX_FLIGHT_S = 3600.0  # noise, wind and record of a flight are held in memory
ERROR_BOUND_M = 20.0
TILT_BOUND_RAD = math.radians(89.0)
RECORD_HZ = 100.0

# record columns
R_T, R_POS, R_VEL, R_EULER, R_REF, R_YAW_REF, R_THRUST, R_TORQUE = 0, 1, 4, 7, 10, 13, 14, 15
R_EST, R_RATES = 18, 21
R_SIZE = 24
STATUS_OK, STATUS_NONFINITE, STATUS_ASTRAY, STATUS_TILT = 0, 1, 2, 3


class ControllerKind(IntEnum):
    PX4 = 0
    PPI = 1


@dataclass(frozen=True)
class TargetController:
    """A controller to fly in the target.

    Attributes:
        label: name in tables and plots.
        kind: PX4-like cascade or the learned P-PI law.
        px4_parameters: full PX4 parameter set (name -> value) for ``PX4``.
        gains: (6, 3) learned gains for ``PPI``.
        options: the law's options for ``PPI``.
    """

    label: str
    kind: ControllerKind
    px4_parameters: dict[str, float] | None = None
    gains: np.ndarray | None = None
    options: ControllerOptions = field(default_factory=ControllerOptions)


@dataclass(frozen=True)
class TargetScenario:
    """Attributes:
        mission: reference trajectory (flown from a hover at the mission's start point).
        vehicle: the target vehicle (with rotors).
        environment: rates, sensors, wind.
        duration_s: flight length [s].
        feedforward: send the mission's velocity as feed-forward (PX4: vel_ff; P-PI: the
            velocity feed-forward option). Off: position-only setpoints, as the paper's helix.
        settle_s: metrics ignore the first ``settle_s`` seconds [s].
        start_ned_m: where the vehicle hovers at t = 0 [m, local NED] (the mission's origin
            by default: the paper's helix then starts 1 m away).
    """

    mission: Mission
    vehicle: VehicleProfile
    environment: TargetEnvironment = field(default_factory=TargetEnvironment)
    duration_s: float = 60.0
    feedforward: bool = False
    settle_s: float = 10.0
    start_ned_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.duration_s) and 0.0 < self.duration_s <= MAX_FLIGHT_S):
            raise ValueError(f"flight duration must be in (0, {MAX_FLIGHT_S:g}] s, got "
                             f"{self.duration_s!r}")
        if not 0.0 <= self.settle_s < self.duration_s:
            raise ValueError(f"settle_s must be in [0, duration) = [0, {self.duration_s:g}), "
                             f"got {self.settle_s!r}")


@dataclass
class TargetRun:
    """A flight in the target, recorded at 100 Hz (true state, not the measurement).

    Attributes:
        label: controller label; seed: noise and wind seed.
        t, position, velocity, euler, reference, yaw_reference: signals (NED, rad).
        thrust [N], torque [N m, FRD]: produced by the rotors.
        estimate: the position the controller saw (NED [m]: noisy, delayed, with the
            estimator's error), as PX4's vehicle_local_position reports it.
        rates: true body rates [rad/s, FRD].
        stable: False if the run was stopped (see the module docstring); message says why.
        settle_s: start of the scored window [s].
    """

    label: str
    seed: int
    t: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    euler: np.ndarray
    reference: np.ndarray
    yaw_reference: np.ndarray
    thrust: np.ndarray
    torque: np.ndarray
    stable: bool
    message: str
    settle_s: float
    estimate: np.ndarray | None = None
    rates: np.ndarray | None = None

    def metrics(self, of: str = "truth") -> dict[str, float] | None:
        """RMS over t >= settle_s of the position error per axis and horizontal [m], yaw
        error [rad], thrust [N] and each torque component [N m]; None if unstable.
        ``of="estimate"`` scores the estimate against the reference, as a real flight's log
        is scored (PX4's estimate vs its setpoint)."""
        if not self.stable:
            return None
        sel = self.t >= self.settle_s
        pos = self.position if of == "truth" else self.estimate
        err = pos[sel] - self.reference[sel]
        yaw = (self.euler[sel, 2] - self.yaw_reference[sel] + np.pi) % (2 * np.pi) - np.pi

        def rms(v):
            return float(np.sqrt(np.mean(v ** 2)))

        return {
            "x": rms(err[:, 0]), "y": rms(err[:, 1]), "z": rms(err[:, 2]),
            "horizontal": rms(np.hypot(err[:, 0], err[:, 1])), "yaw": rms(yaw),
            "thrust": rms(self.thrust[sel]), "tau_x": rms(self.torque[sel, 0]),
            "tau_y": rms(self.torque[sel, 1]), "tau_z": rms(self.torque[sel, 2]),
        }


@njit(cache=True)
def _target_loop(kind, x, nsteps, h, rate_every, pos_every, att_every, delay, plant, rotor_xy,
                 rotor_dir, wind, noise, gyro_coef, traj_kind, traj, yaw_ref, use_vff, prm,
                 mixer, gains, opts, rotor_from_wrench, max_rotor_thrust, record_every, rec,
                 command_delay):
    n_rot = rotor_dir.size
    work = np.empty((5, x.size))
    line = np.empty((delay + 1, 13))
    for j in range(delay + 1):
        for i in range(13):  # element by element: see sim.vehicle_model._advance
            line[j, i] = x[i]
    mem_px4 = np.zeros(S_SIZE)
    mem_ppi = np.zeros(M_SIZE)
    gyro_state = np.zeros((3, 2))  # at rest: the vehicle starts hovering, rates zero
    u = np.zeros(n_rot)
    w_cmd = x[13:13 + n_rot].copy()
    meas = np.empty(13)
    ref = np.empty(7)
    dt_rate = h * rate_every
    tick, row = np.int64(0), 0  # typed int64 from the start: one px4/ppi_update compile, not
    # a second for the literal 0 that type inference meets first
    for k in range(nsteps):
        t = k * h
        for i in range(13):
            line[k % (delay + 1), i] = x[i]
        rn, re, rd, vn, ve, vd = reference(traj_kind, traj, t)
        if k % rate_every == 0:
            if command_delay > 0.0:  # the setpoint reaches the controller this much later
                sn, se, sd, svn, sve, svd = reference(traj_kind, traj, max(t - command_delay,
                                                                           0.0))
            else:
                sn, se, sd, svn, sve, svd = rn, re, rd, vn, ve, vd
            d = line[(k - delay) % (delay + 1)] if k >= delay else line[0]
            nz = noise[tick]
            for i in range(3):
                meas[i] = d[i] + nz[N_POS + i]
                meas[3 + i] = d[3 + i] + nz[N_VEL + i]
                meas[10 + i] = biquad(gyro_coef, gyro_state, i, d[10 + i] + nz[N_GYRO + i])
            q = perturb_quaternion(d[6], d[7], d[8], d[9], nz[N_ATT], nz[N_ATT + 1],
                                   nz[N_ATT + 2])
            meas[6], meas[7], meas[8], meas[9] = q[0], q[1], q[2], q[3]
            ref[0], ref[1], ref[2] = sn, se, sd
            ref[3], ref[4], ref[5] = svn * use_vff, sve * use_vff, svd * use_vff
            ref[6] = yaw_ref
            if kind == 0:
                px4_update(tick, pos_every, att_every, dt_rate, meas, ref, prm, mixer, mem_px4, u)
            else:
                ppi_update(tick, pos_every, dt_rate, meas, ref, gains, opts, plant[0], plant[4],
                           rotor_from_wrench, max_rotor_thrust, mem_ppi, u)
            for i in range(n_rot):
                w_cmd[i] = rotor_command(u[i], plant)
            tick += 1
        if k % record_every == 0 and row < rec.shape[0]:
            rot = quat_to_rotation(x[6], x[7], x[8], x[9])
            e = rotation_to_euler321(rot[0], rot[3], rot[6], rot[7], rot[8])
            thrust, tx, ty, tz = rotor_wrench(x, plant, rotor_xy, rotor_dir)
            rec[row, 0] = t
            for i in range(3):
                rec[row, 1 + i] = x[i]
                rec[row, 4 + i] = x[3 + i]
                rec[row, 7 + i] = e[i]
            rec[row, 10], rec[row, 11], rec[row, 12] = rn, re, rd
            rec[row, 13] = yaw_ref
            rec[row, 14], rec[row, 15], rec[row, 16], rec[row, 17] = thrust, tx, ty, tz
            for i in range(3):
                rec[row, R_EST + i] = meas[i]
                rec[row, R_RATES + i] = x[10 + i]
            row += 1
        plant_step(x, h, w_cmd, wind[k], plant, rotor_xy, rotor_dir, work)
        for j in range(x.size):
            if not math.isfinite(x[j]):
                return STATUS_NONFINITE, k + 1, row
        err = math.sqrt((x[0] - rn) ** 2 + (x[1] - re) ** 2 + (x[2] - rd) ** 2)
        if err > ERROR_BOUND_M:
            return STATUS_ASTRAY, k + 1, row
        rz = 1.0 - 2.0 * (x[7] * x[7] + x[8] * x[8])  # cos(tilt)
        if rz < math.cos(TILT_BOUND_RAD):
            return STATUS_TILT, k + 1, row
    return STATUS_OK, nsteps, row


target_loop_kernel = kernel(_target_loop, """UniTuple(i8, 3)(i8, f8[::1], i8, f8, i8, i8, i8, i8,
    f8[::1], f8[:,::1], f8[::1], f8[:,::1], f8[:,::1], f8[::1], i8, f8[::1], f8, f8, f8[::1],
    f8[:,::1], f8[:,::1], f8[::1], f8[:,::1], f8, i8, f8[:,::1], f8)""")
""":func:`_target_loop`, precompiled at install (:mod:`sim.aot`)."""


def controller_arrays(controller: TargetController, feedforward: bool):
    """``(px4 parameter vector, (6, 3) gains, law options)`` for the compiled controllers; the
    unused half is filled with PX4 defaults or zeros. ``feedforward`` turns on the law's
    velocity feed-forward (PX4 gets the velocity through the setpoint instead)."""
    if controller.kind is ControllerKind.PX4:
        return (parameter_vector(controller.px4_parameters or {}), np.zeros((6, 3)),
                ControllerOptions().as_array())
    options = controller.options
    if feedforward and not options.velocity_feedforward:
        options = dataclasses.replace(options, velocity_feedforward=True)
    gains = np.ascontiguousarray(controller.gains, dtype=np.float64).reshape(6, 3)
    return parameter_vector({}), gains, options.as_array()


GROWTH_RATIO = 2.0  # an estimator error of real PX4 (px4-gps) moves 1.5x between quarters
GROWTH_FLOOR_M = 0.02


def _growing_error(t: np.ndarray, err: np.ndarray, settle_s: float) -> str:
    """A flight whose tracking error (estimate minus reference) keeps growing is unstable
    even inside the bounds: the RMS error over the last quarter of the scored window may not
    exceed 2x that of its second quarter (and 2 cm). Returns the reason, or ''."""
    sel = t >= settle_s
    if sel.sum() < 8:
        return ""
    tt, e = t[sel], np.linalg.norm(err[sel], axis=1)
    q1, q2, q3 = np.quantile(tt, [0.25, 0.5, 0.75])
    mid = np.sqrt(np.mean(e[(tt >= q1) & (tt < q2)] ** 2))
    end = np.sqrt(np.mean(e[tt >= q3] ** 2))
    if end > GROWTH_RATIO * mid and end > GROWTH_FLOOR_M:
        return (f"unstable: tracking error growing (RMS {mid:.3f} m -> {end:.3f} m over the "
                "scored window)")
    return ""


def fly_target(scenario: TargetScenario, controller: TargetController, seed: int,
               estimate_error=None) -> TargetRun:
    """Fly ``controller`` on ``scenario`` with the noise and wind of ``seed``.

    ``estimate_error``: ``(t_s (m,), error (m, 6))``, an estimator error recorded on a real
    flight (position x, y, z [m] and velocity [m/s], NED, on the scenario's time), added to
    what the controller sees instead of the environment's drawn one (white noise stays)."""
    env, vehicle = scenario.environment, scenario.vehicle
    plant, rotor_xy, rotor_dir = plant_parameters(vehicle)
    h = 1.0 / env.physics_hz
    nsteps = int(round(scenario.duration_s * env.physics_hz))
    rng = np.random.default_rng(seed)
    ticks = nsteps // env.rate_every + 2
    if estimate_error is None:
        noise = env.sensors.noise_table(ticks, rng, env.rate_loop_hz)
    else:
        white = dataclasses.replace(env.sensors, estimator=EstimatorError())
        noise = white.noise_table(ticks, rng, env.rate_loop_hz)
        t_err, err = estimate_error
        tick_t = np.arange(ticks) / env.rate_loop_hz
        for j in range(6):
            noise[:, N_POS + j] += np.interp(tick_t, t_err, err[:, j])
    wind = wind_series(env.wind, nsteps, h, rng)
    gyro_coef = env.sensors.gyro_filter(env.rate_loop_hz)
    mixer = vehicle.rotors.normalized_mixer()
    prm, gains, opts = controller_arrays(controller, scenario.feedforward)
    rotor_from_wrench = np.linalg.pinv(vehicle.rotors.effectiveness())
    record_every = max(1, int(round(env.physics_hz / RECORD_HZ)))
    rec = np.empty((nsteps // record_every + 1, R_SIZE))
    x = hover_state(vehicle, scenario.start_ned_m)
    mission = scenario.mission
    status, steps, rows = target_loop_kernel(
        int(controller.kind), x, nsteps, h, env.rate_every, env.position_every,
        env.attitude_every, env.delay_steps, plant, rotor_xy, rotor_dir, wind, noise, gyro_coef,
        int(mission.kind), mission.params, float(mission.yaw_rad), float(scenario.feedforward),
        prm, mixer, gains, opts, rotor_from_wrench, vehicle.rotors.max_thrust_per_rotor_n,
        record_every, rec, env.command_delay_s)
    rec = rec[:rows]
    message = {
        STATUS_OK: "",
        STATUS_NONFINITE: "non-finite state",
        STATUS_ASTRAY: f"more than {ERROR_BOUND_M:g} m from the reference",
        STATUS_TILT: f"tilted past {math.degrees(TILT_BOUND_RAD):.0f} deg",
    }[status]
    if status != STATUS_OK:
        message = f"unstable at t = {steps * h:.2f} s: {message}"
    elif growing := _growing_error(rec[:, R_T],
                                   rec[:, R_EST:R_EST + 3] - rec[:, R_REF:R_REF + 3],
                                   scenario.settle_s):
        # on the estimate, what the controller holds to the reference: an estimator error
        # that happens to grow moves the truth, not the controller's error
        status, message = STATUS_ASTRAY, growing
    return TargetRun(
        label=controller.label, seed=seed, t=rec[:, R_T], position=rec[:, R_POS:R_POS + 3],
        velocity=rec[:, R_VEL:R_VEL + 3], euler=rec[:, R_EULER:R_EULER + 3],
        reference=rec[:, R_REF:R_REF + 3], yaw_reference=rec[:, R_YAW_REF],
        thrust=rec[:, R_THRUST], torque=rec[:, R_TORQUE:R_TORQUE + 3],
        stable=status == STATUS_OK, message=message, settle_s=scenario.settle_s,
        estimate=rec[:, R_EST:R_EST + 3], rates=rec[:, R_RATES:R_RATES + 3],
    )
