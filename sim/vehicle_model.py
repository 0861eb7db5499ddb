"""The simulated vehicle's physics: the target plant of ``validate`` flown by the PX4-like
cascade, advanced frame by frame with a held setpoint, standing on a ground.

This is the closed loop of :func:`rcac_companion.transfer.target.fly_target` (same plant, sensor
noise, feedback delay, gyro filter, loop rates and seeded generator; see
:mod:`sim.environment`) cut into frames, so that a caller can change the setpoint, the
parameters and the arming state between frames, as the MAVLink endpoint does when messages
arrive. Each frame is a whole number of physics steps (default 10 ms = one position-loop
period at 100 Hz), run by one compiled call.

What differs from ``fly_target``, because a vehicle is not a scored experiment:

- a **ground** at ``ground_z_m`` (local NED, down positive): below it the vehicle cannot go;
  while the rotors do not carry its weight it stands level and still (yaw kept);
- **disarmed** or idling on the ground the motors get no command (rotors at minimum speed,
  controller memory reset); the cascade runs only while ``controller_active``;
- a setpoint axis may be **free** (``position_valid`` False): its position error is zeroed as
  PX4 does for a NaN position setpoint, leaving velocity control (used for landing);
- noise and wind are drawn from the seeded generator in blocks as the flight goes on, in the
  same order and distributions as ``validate``'s tables;
- an **estimate glitch** (a step added to the position the controller sees, for a time) can be
  injected, as a failing GPS or EKF reset would;
- the setpoint may be an **offboard attitude or body rates** with a collective thrust
  (:class:`Setpoint`), which bypass the position loops (and for rates the attitude loop) of
  the cascade (:mod:`sim.px4_autopilot`, ``S_MODE``);
- a **tick record** (:attr:`VehicleModel.record_ticks`, off by default) keeps every rate-loop
  tick of the last frame: the raw gyro and the accelerometer with their noise (the
  accelerometer's noise from a generator of its own, so that the flight is the same with
  and without it), what the controller used and what it asked of the motors
  (:data:`TICK_COLUMNS`), for a flight log and the vehicle's high-rate streams.

Frames: world local NED (origin where the estimator started, not where the vehicle stands),
body FRD, quaternions (w, x, y, z) body -> NED; SI units.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.aot import kernel, njit
from sim.environment import TargetEnvironment
from sim.px4_autopilot import (
    MODE_ATTITUDE,
    MODE_POSITION,
    MODE_RATES,
    S_MODE,
    S_Q_SP,
    S_RATE_SP,
    S_SIZE,
    S_THRUST,
    S_TORQUE,
    parameter_vector,
    px4_update,
)
from sim.px4_parameters import CONTROL_PARAMETERS
from sim.rotations import quat_to_rotation
from sim.sensors import N_ATT, N_GYRO, N_POS, N_VEL, SensorNoise, biquad, perturb_quaternion
from sim.target_plant import (
    P_DLIN,
    P_DQUAD,
    P_G,
    P_MASS,
    P_WMIN,
    plant_parameters,
    plant_step,
    rotor_command,
    rotor_wrench,
)
from sim.vehicle_profile import VehicleProfile
from sim.wind import WindStream

# counters (int64): physics step k, rate tick, next noise row, ground contact steps, rows of
# the tick record written in the last frame
C_STEP, C_TICK, C_NOISE, C_CONTACT, C_REC = 0, 1, 2, 3, 4
NOISE_BLOCK_TICKS = 5000

TICK_BASE_COLUMNS = ("t_s", "gyro_x", "gyro_y", "gyro_z", "acc_x", "acc_y", "acc_z",
                     "rate_x", "rate_y", "rate_z", "rate_sp_x", "rate_sp_y", "rate_sp_z",
                     "torque_x", "torque_y", "torque_z", "thrust")
"""The columns of :attr:`VehicleModel.tick_samples` before the motor commands ``u0..u{n-1}``
(:func:`tick_columns`); :data:`TICK_COLUMNS` is the list of a quadrotor."""
T_T, T_GYRO, T_ACC, T_RATE, T_RATE_SP, T_TORQUE, T_THRUST, T_U = 0, 1, 4, 7, 10, 13, 16, 17
T_EXTRA = 4  # private columns after the motor commands: the attitude estimate q (w, x, y, z)


def tick_columns(rotors: int) -> tuple[str, ...]:
    """Names of the tick record's columns for a vehicle with ``rotors`` motors."""
    return TICK_BASE_COLUMNS + tuple(f"u{i}" for i in range(rotors))


TICK_COLUMNS = tick_columns(4)
"""Columns of :attr:`VehicleModel.tick_samples` (a quadrotor; :func:`tick_columns` for
others): ``t_s`` vehicle time of the rate-loop tick [s]; ``gyro_*`` the raw gyro [rad/s, body
FRD] and ``acc_*`` the accelerometer's specific force [m/s^2, body FRD], both with the
sensor noise the vehicle models, as the controller received them at that tick (they describe
the body ``sensors.delay_s`` earlier: the feedback delay); ``rate_*`` the low-passed rates
the rate controller used [rad/s]; ``rate_sp_*`` its setpoint [rad/s]; ``torque_*`` and
``thrust`` the normalized torque and collective thrust asked of the allocation (PX4's
units); ``u*`` the motor commands [0, 1] in PX4's motor order. Setpoints, torque, thrust and
commands are 0 while the cascade does not run (disarmed, idling on the ground)."""


@njit(cache=True)
def _ground_contact(x, ground_z, thrust_n, mass_kg, gravity):
    """Keep the vehicle on or above the ground; returns True while it rests on it."""
    if x[2] < ground_z:
        return False
    x[2] = ground_z
    if x[5] > 0.0:
        x[5] = 0.0
    tilt_cos = 1.0 - 2.0 * (x[7] * x[7] + x[8] * x[8])
    if thrust_n * tilt_cos > mass_kg * gravity:
        return False  # lifting off
    # standing: level, still, yaw kept
    yaw = math.atan2(2.0 * (x[6] * x[9] + x[7] * x[8]), 1.0 - 2.0 * (x[8] * x[8] + x[9] * x[9]))
    x[3] = x[4] = x[5] = 0.0
    x[6], x[7], x[8], x[9] = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)
    x[10] = x[11] = x[12] = 0.0
    return True


@njit(cache=True)
def _record_tick(row, t, d, acc_nz, meas, mem, u, active, plant, rotor_xy, rotor_dir):
    """One row of the tick record (the raw gyro is written by the caller): the specific force
    of the delayed state ``d`` (rotor thrust and drag over the mass, or the ground's reaction
    while standing) plus noise, and what the controller used and asked for."""
    n_rot = rotor_dir.size
    row[T_T] = t
    rot = quat_to_rotation(d[6], d[7], d[8], d[9])
    if d[16 + n_rot] > 0.5:  # standing: the ground holds the weight
        g = plant[P_G]
        fx, fy, fz = -g * rot[6], -g * rot[7], -g * rot[8]
    else:
        thrust = rotor_wrench(d, plant, rotor_xy, rotor_dir)[0]
        an, ae, ad = d[3] - d[13 + n_rot], d[4] - d[14 + n_rot], d[5] - d[15 + n_rot]
        bx = rot[0] * an + rot[3] * ae + rot[6] * ad
        by = rot[1] * an + rot[4] * ae + rot[7] * ad
        bz = rot[2] * an + rot[5] * ae + rot[8] * ad
        speed = math.sqrt(bx * bx + by * by + bz * bz)
        m = plant[P_MASS]
        fx = (-plant[P_DLIN] * bx - plant[P_DQUAD] * speed * bx) / m
        fy = (-plant[P_DLIN + 1] * by - plant[P_DQUAD + 1] * speed * by) / m
        fz = (-plant[P_DLIN + 2] * bz - plant[P_DQUAD + 2] * speed * bz - thrust) / m
    row[T_ACC] = fx + acc_nz[0]
    row[T_ACC + 1] = fy + acc_nz[1]
    row[T_ACC + 2] = fz + acc_nz[2]
    for i in range(3):
        row[T_RATE + i] = meas[10 + i]
        row[T_RATE_SP + i] = mem[S_RATE_SP + i] if active else 0.0
        row[T_TORQUE + i] = mem[S_TORQUE + i] if active else 0.0
    row[T_THRUST] = mem[S_THRUST] if active else 0.0
    for i in range(n_rot):
        row[T_U + i] = u[i]
    for i in range(4):
        row[T_U + n_rot + i] = meas[6 + i]


@njit(cache=True)
def _advance(x, steps, h, rate_every, pos_every, att_every, delay, plant, rotor_xy, rotor_dir,
             wind, noise, gyro_coef, gyro_state, line, ref, position_valid, active, prm,
             mixer, mem, u, w_cmd, meas, ground_z, glitch, counters, work, record, samples,
             acc_noise):
    """Advance ``steps`` physics steps with the setpoint ``ref`` = [pos (3), vel_ff (3), yaw]
    held. ``wind`` holds one row per step; ``noise`` (and ``acc_noise``) rows are used from
    ``counters[C_NOISE]``. With ``record``, every rate-loop tick writes a row of ``samples``
    (:data:`TICK_COLUMNS`, then the attitude estimate), ``counters[C_REC]`` rows in all; the
    delay ``line`` then also keeps the rotor states, the wind and the ground contact of each
    step (columns 13.., for the accelerometer)."""
    n_rot = rotor_dir.size
    counters[C_REC] = 0
    for s in range(steps):
        k = counters[C_STEP]
        for i in range(13):  # element by element: a row assignment compiles numba's
            line[k % (delay + 1), i] = x[i]  # shape-error formatting
        if record:
            for i in range(n_rot):
                line[k % (delay + 1), 13 + i] = x[13 + i]
            for i in range(3):
                line[k % (delay + 1), 13 + n_rot + i] = wind[s, i]
            resting = counters[C_CONTACT] > 0 or (k == 0 and x[2] >= ground_z)
            line[k % (delay + 1), 16 + n_rot] = 1.0 if resting else 0.0
        if k % rate_every == 0:
            d = line[(k - delay) % (delay + 1)] if k >= delay else line[0]
            nz = noise[counters[C_NOISE]]
            for i in range(3):
                meas[i] = d[i] + nz[N_POS + i]
                meas[3 + i] = d[3 + i] + nz[N_VEL + i]
                raw = d[10 + i] + nz[N_GYRO + i]
                meas[10 + i] = biquad(gyro_coef, gyro_state, i, raw)
                if record:
                    samples[counters[C_REC], T_GYRO + i] = raw
            t = k * h
            if glitch[0] <= t < glitch[1]:
                for i in range(3):
                    meas[i] += glitch[2 + i]
            q = perturb_quaternion(d[6], d[7], d[8], d[9], nz[N_ATT], nz[N_ATT + 1],
                                   nz[N_ATT + 2])
            meas[6], meas[7], meas[8], meas[9] = q[0], q[1], q[2], q[3]
            if active:
                sp = ref.copy()
                for i in range(3):
                    if position_valid[i] == 0.0:
                        sp[i] = meas[i]  # PX4: a NaN position setpoint leaves velocity control
                px4_update(counters[C_TICK], pos_every, att_every, h * rate_every, meas, sp,
                           prm, mixer, mem, u)
                for i in range(n_rot):
                    w_cmd[i] = rotor_command(u[i], plant)
            else:
                for i in range(n_rot):
                    u[i] = 0.0
                    w_cmd[i] = plant[P_WMIN]
            if record:
                _record_tick(samples[counters[C_REC]], t, d, acc_noise[counters[C_NOISE]],
                             meas, mem, u, active, plant, rotor_xy, rotor_dir)
                counters[C_REC] += 1
            counters[C_NOISE] += 1
            counters[C_TICK] += 1
        plant_step(x, h, w_cmd, wind[s], plant, rotor_xy, rotor_dir, work)
        thrust = rotor_wrench(x, plant, rotor_xy, rotor_dir)[0]
        if _ground_contact(x, ground_z, thrust, plant[0], plant[4]):
            counters[C_CONTACT] += 1
        else:
            counters[C_CONTACT] = 0
        counters[C_STEP] += 1


def prepare_physics(vehicle: VehicleProfile, environment: TargetEnvironment | None = None
                    ) -> str:
    """Make the physics kernel ready before a vehicle needs it: one frame of a throwaway model
    loads the precompiled kernel, or compiles it just in time (numba, 10-30 s the first time
    on a machine). Returns how: ``precompiled``, ``numba cache`` or ``compiled``."""
    from sim import aot

    if aot.status(__name__).precompiled:
        how = "precompiled"
    else:
        how = "numba cache" if aot.jit_cache_warm(_advance) else "compiled"
    VehicleModel(vehicle, environment).advance_frame()
    return how


advance_kernel = kernel(_advance, """void(f8[::1], i8, f8, i8, i8, i8, i8, f8[::1], f8[:,::1],
    f8[::1], f8[:,::1], f8[:,::1], f8[::1], f8[:,::1], f8[:,::1], f8[::1], f8[::1], b1, f8[::1],
    f8[:,::1], f8[::1], f8[::1], f8[::1], f8[::1], f8, f8[::1], i8[::1], f8[:,::1], b1,
    f8[:,::1], f8[:,::1])""")
""":func:`_advance`, precompiled at install (:mod:`sim.aot`)."""


@dataclass(frozen=True)
class Setpoint:
    """What the controller is asked to follow, local NED.

    Attributes:
        position_ned_m: position setpoint [m].
        velocity_ned_m_s: velocity feed-forward [m/s].
        yaw_rad: yaw setpoint [rad].
        position_valid: per axis; False leaves that axis in velocity control.
        attitude_q: an offboard attitude setpoint (w, x, y, z), body FRD -> NED: the position
            and velocity loops are bypassed (the fields above are then not flown), the
            quaternion goes to the attitude loop and ``thrust`` is the collective thrust.
        body_rates_rad_s: an offboard body-rate setpoint [rad/s, FRD] (roll, pitch, yaw):
            the attitude loop is bypassed too; ``thrust`` as above. Not with ``attitude_q``.
        thrust: collective normalized thrust [0, 1] of an attitude or rate setpoint.
    """

    position_ned_m: tuple[float, float, float]
    velocity_ned_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_rad: float = 0.0
    position_valid: tuple[bool, bool, bool] = (True, True, True)
    attitude_q: tuple[float, float, float, float] | None = None
    body_rates_rad_s: tuple[float, float, float] | None = None
    thrust: float = 0.0

    @property
    def mode(self) -> float:
        """What the cascade flies: :data:`sim.px4_autopilot.MODE_POSITION`, ``_ATTITUDE`` or
        ``_RATES``."""
        if self.attitude_q is not None:
            return MODE_ATTITUDE
        if self.body_rates_rad_s is not None:
            return MODE_RATES
        return MODE_POSITION


class VehicleModel:
    """The vehicle's physics and inner control, advanced frame by frame.

    Args:
        vehicle: profile with rotors.
        environment: rates, sensors, wind (as ``validate``'s).
        seed: noise and wind seed.
        start_ned_m: where the vehicle stands at start (local NED [m]); the ground is at its
            z.
        yaw_rad: initial heading [rad].
        frame_s: frame length [s], a whole number of physics steps.
    """

    def __init__(self, vehicle: VehicleProfile, environment: TargetEnvironment | None = None,
                 seed: int = 0, start_ned_m=(0.0, 0.0, 0.0), yaw_rad: float = 0.0,
                 frame_s: float = 0.01) -> None:
        env = environment or TargetEnvironment()
        self.vehicle, self.environment = vehicle, env
        self.h = 1.0 / env.physics_hz
        self.steps_per_frame = int(round(frame_s / self.h))
        if self.steps_per_frame < 1 or abs(self.steps_per_frame * self.h - frame_s) > 1e-9:
            raise ValueError(f"frame_s {frame_s} must be a multiple of the physics step {self.h}")
        self.frame_s = self.steps_per_frame * self.h
        self.plant, self.rotor_xy, self.rotor_dir = plant_parameters(vehicle)
        self.mixer = vehicle.rotors.normalized_mixer()
        self.gyro_coef = env.sensors.gyro_filter(env.rate_loop_hz)
        self.rng = np.random.default_rng(seed)
        self.wind = WindStream(env.wind, self.h, self.rng)
        self.ground_z_m = float(start_ned_m[2])
        r = vehicle.rotors
        self.x = np.zeros(13 + r.count)
        self.x[0:3] = start_ned_m
        self.x[6], self.x[9] = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
        self.x[13:] = self.plant[P_WMIN]
        delay = env.delay_steps
        # the delay line: the rigid body, then (kept only while recording) rotor states,
        # wind and ground contact
        self.line = np.zeros((delay + 1, 17 + r.count))
        self.line[:, :13] = self.x[:13]
        self.gyro_state = np.zeros((3, 2))
        self.mem = np.zeros(S_SIZE)
        self.u = np.zeros(r.count)
        self.w_cmd = np.full(r.count, self.plant[P_WMIN])
        self.meas = self.x[:13].copy()
        self.ref = np.zeros(7)
        self.position_valid = np.ones(3)
        self.glitch = np.array([math.inf, math.inf, 0.0, 0.0, 0.0])
        self.counters = np.zeros(5, dtype=np.int64)
        self.work = np.empty((5, self.x.size))
        self.sensor_noise = SensorNoise(env.sensors, env.rate_loop_hz, self.rng)
        self.noise = self.sensor_noise.next(NOISE_BLOCK_TICKS)
        # the accelerometer's noise: a generator of its own, so that the draws above (and so
        # the flight) are those of a vehicle without an accelerometer, as validate's
        self._acc_rng = np.random.default_rng([seed, 375])
        self._acc_sigma = float(env.sensors.accel_noise_m_s2)
        self.acc_noise = self._acc_draw(self.noise.shape[0])
        self.columns = tick_columns(r.count)
        """Names of :attr:`tick_samples`' columns (:data:`TICK_COLUMNS` for a quadrotor)."""
        self._ticks_max = self.steps_per_frame // env.rate_every + 1
        self._samples = np.zeros((1, len(self.columns) + T_EXTRA))
        self._record = False
        self.prm = parameter_vector({})
        self.active = False
        # mem[S_MODE:]: mode, offboard q (4), thrust, body rates (3): the setpoint's, kept
        # there by set_setpoint and set_active
        self._offboard = np.zeros(S_SIZE - S_MODE)

    def _acc_draw(self, ticks: int) -> np.ndarray:
        return self._acc_rng.standard_normal((ticks, 3)) * self._acc_sigma

    # ------------------------------------------------------------------ tick record
    @property
    def record_ticks(self) -> bool:
        """Record every rate-loop tick of each frame in :attr:`tick_samples` (off by default:
        then the frame costs nothing more). It changes nothing of the flight."""
        return self._record

    @record_ticks.setter
    def record_ticks(self, on: bool) -> None:
        on = bool(on)
        if on and not self._record:
            self._samples = np.zeros((self._ticks_max, len(self.columns) + T_EXTRA))
            self.counters[C_REC] = 0
            # the delay line's accelerometer columns, as if they had been kept all along
            # (no wind, resting if it stands on the ground now)
            n = self.vehicle.rotors.count
            self.line[:, 13:13 + n] = self.x[13:]
            self.line[:, 13 + n:16 + n] = 0.0
            self.line[:, 16 + n] = 1.0 if self.on_ground or self.x[2] >= self.ground_z_m else 0.0
        elif not on:
            self.counters[C_REC] = 0
        self._record = on

    @property
    def tick_samples(self) -> np.ndarray:
        """The rate-loop ticks of the last frame (a copy), shape (ticks in frame,
        len(:attr:`columns`)); columns :data:`TICK_COLUMNS` (units there). Empty (0 rows)
        unless :attr:`record_ticks` was on for that frame."""
        return self._samples[:self.counters[C_REC], :len(self.columns)].copy()

    @property
    def tick_attitude(self) -> np.ndarray:
        """The attitude estimate (w, x, y, z) the controller used at each tick of the last
        recorded frame, shape (ticks, 4) (a copy)."""
        return self._samples[:self.counters[C_REC], len(self.columns):].copy()

    # ------------------------------------------------------------------ inputs
    def set_parameters(self, values: dict[str, float]) -> None:
        """The PX4 parameters the cascade flies with (name -> value, PX4 units)."""
        self.prm = parameter_vector({k: v for k, v in values.items()
                                     if k in CONTROL_PARAMETERS})

    def set_setpoint(self, sp: Setpoint) -> None:
        self.ref[0:3] = sp.position_ned_m
        self.ref[3:6] = sp.velocity_ned_m_s
        self.ref[6] = sp.yaw_rad
        self.position_valid[:] = [1.0 if v else 0.0 for v in sp.position_valid]
        off = self._offboard
        off[:] = 0.0
        off[0] = sp.mode
        if sp.attitude_q is not None:
            q = np.asarray(sp.attitude_q, dtype=float)
            off[1:5] = q / np.linalg.norm(q)
        if sp.body_rates_rad_s is not None:
            off[6:9] = sp.body_rates_rad_s
        off[5] = sp.thrust
        self.mem[S_MODE:] = off

    @property
    def setpoint_mode(self) -> float:
        """What the cascade flies now (:attr:`Setpoint.mode`)."""
        return float(self._offboard[0])

    @property
    def rate_setpoint(self) -> np.ndarray:
        """Body-rate setpoint of the cascade [rad/s, FRD] (the attitude loop's, or the
        offboard one); zeros when idle."""
        return self.mem[S_RATE_SP:S_RATE_SP + 3] if self.active else np.zeros(3)

    def set_active(self, active: bool) -> None:
        """Run the cascade (armed and flying) or idle the motors (disarmed, or armed on the
        ground waiting for a take-off); starting resets the controller's memory."""
        if active and not self.active:
            self.mem[:] = 0.0
            self.mem[S_MODE:] = self._offboard
        self.active = bool(active)

    def inject_glitch(self, start_s: float, duration_s: float, offset_ned_m) -> None:
        """Add ``offset_ned_m`` to the position the controller sees from ``start_s`` for
        ``duration_s`` (vehicle time [s])."""
        self.glitch[:] = [start_s, start_s + duration_s, *offset_ned_m]

    # ------------------------------------------------------------------ stepping
    def advance_frame(self) -> None:
        """Advance one frame (``frame_s``)."""
        env = self.environment
        steps = self.steps_per_frame
        ticks = steps // env.rate_every + 1
        if self.counters[C_NOISE] + ticks > self.noise.shape[0]:
            rest = self.noise[self.counters[C_NOISE]:]
            self.noise = np.vstack([rest, self.sensor_noise.next(NOISE_BLOCK_TICKS)])
            self.acc_noise = np.vstack([self.acc_noise[self.counters[C_NOISE]:],
                                        self._acc_draw(NOISE_BLOCK_TICKS)])
            self.counters[C_NOISE] = 0
        advance_kernel(self.x, steps, self.h, env.rate_every, env.position_every,
                       env.attitude_every, env.delay_steps, self.plant, self.rotor_xy,
                       self.rotor_dir, self.wind.next(steps), self.noise, self.gyro_coef,
                       self.gyro_state, self.line, self.ref, self.position_valid, self.active,
                       self.prm, self.mixer, self.mem, self.u, self.w_cmd, self.meas,
                       self.ground_z_m, self.glitch, self.counters, self.work, self._record,
                       self._samples, self.acc_noise)

    # ------------------------------------------------------------------ outputs
    @property
    def time_s(self) -> float:
        """Vehicle time since start [s]."""
        return float(self.counters[C_STEP]) * self.h

    @property
    def truth(self) -> np.ndarray:
        """True rigid-body state (13 floats, layout of :mod:`sim.rigid_body`)."""
        return self.x[:13]

    @property
    def estimate(self) -> np.ndarray:
        """What the controller saw last: [pos (3), vel (3), q (4), filtered gyro (3)]."""
        return self.meas

    @property
    def motor_commands(self) -> np.ndarray:
        """Normalized motor commands in [0, 1], PX4's motor order."""
        return self.u

    @property
    def thrust_setpoint(self) -> float:
        """Collective normalized thrust the cascade asks for (0 when idle)."""
        return float(self.mem[S_THRUST]) if self.active else 0.0

    @property
    def attitude_setpoint(self) -> np.ndarray:
        """Attitude setpoint quaternion (w, x, y, z) of the cascade."""
        return self.mem[S_Q_SP:S_Q_SP + 4]

    @property
    def on_ground(self) -> bool:
        """True while the vehicle rests on the ground."""
        return bool(self.counters[C_CONTACT] > 0)

    @property
    def ground_contact_s(self) -> float:
        """How long it has rested on the ground without a break [s]."""
        return float(self.counters[C_CONTACT]) * self.h

    def specific_force_frd(self) -> np.ndarray:
        """Accelerometer reading [m/s^2, FRD]: rotor thrust and drag over mass, or the ground's
        reaction (-g along body z) while standing."""
        thrust = rotor_wrench(self.x, self.plant, self.rotor_xy, self.rotor_dir)[0]
        if self.on_ground:
            return np.array([0.0, 0.0, -self.vehicle.gravity_m_s2])
        return np.array([0.0, 0.0, -thrust / self.vehicle.mass_kg])
