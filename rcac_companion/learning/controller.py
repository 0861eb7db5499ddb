"""The paper's modified cascaded P-PI law: six SISO loops, 18 gains.

Each loop (x, y, z on position; roll, pitch, yaw on 3-2-1 Euler angles):

    e   = r - y
    e_v = k_p1 e + [r'] - y'            (r' only with velocity feed-forward)
    u   = k_p1 e + k_p2 e_v + k_i int(e_v)  = Phi theta,
    Phi = [e, e_v, int(e_v)],  theta = [k_p1, k_p2, k_i]

The outer loops output the desired force F_d in world NED [N]; F_d sets the thrust and the
desired roll and pitch (body -z along F_d, yaw from the reference); the inner loops output
the body torque [N m]. Units of the gains: outer k_p2 [N/(m/s)], k_i [N/m]; inner k_p2
[N m/(rad/s)], k_i [N m/rad]; k_p1 is [1/s] inside e_v and a stiffness [N/m] or [N m/rad]
in the direct term (the law is not homogeneous in units, so learned numbers mean something
only in SI units).

Every option that changes the law is a field of :class:`ControllerOptions`. The defaults
reproduce the paper's law: gravity feed-forward on (without it the z gains start at zero, F_d
is horizontal and the vehicle tumbles), no velocity feed-forward, thrust = |F_d|, no limits,
inner loops in SI units (errors in rad, rates as Euler angle rates, output torque in N m).
The inner-loop unit options exist to test readings of the paper's inner loop
(docs/reproduction.md); gains learned with them are only meaningful under the same options,
which the gains file records and the flight law (:func:`ppi_update`) applies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rcac_companion.errors import Choice
from sim.aot import njit
from sim.rotations import euler321_rates, quat_to_rotation, rotation_to_euler321, wrap_pi


class ThrustMode(Choice):
    """How the thrust magnitude follows from the desired force F_d."""

    MAGNITUDE = "magnitude"
    """T = |F_d| (the paper: 'modulating the total force')."""
    PROJECTED = "projected"
    """T = -F_d . (R e3), the part of F_d along the current thrust axis, clipped at 0."""


class InnerRates(Choice):
    """Which rate the inner loops use as y' (in e_v = k_p1 e - y')."""

    EULER = "euler"
    """Euler angle rates S(Theta) w (the 3-2-1 angles' own derivatives)."""
    BODY = "body"
    """Body rates w (FRD), as a gyro measures them (PX4's rate loop)."""


INNER_ANGLE_UNITS = {"rad": 1.0, "deg": 180.0 / math.pi}
"""Units of the inner loops' errors and rates, and the factor from rad (rad/s) to them."""

# Indices of the option vector handed to the compiled closed loops.
OPT_GRAVITY_FF, OPT_VELOCITY_FF, OPT_PROJECTED, OPT_MAX_THRUST, OPT_MAX_TILT = 0, 1, 2, 3, 4
OPT_MAX_TORQUE = 5       # three entries
OPT_ANGLE_SCALE = 8      # inner errors and rates: value in the law's unit per rad (rad/s)
OPT_BODY_RATES = 9       # 1: y' of the inner loops is the body rate, 0: the Euler rate
OPT_TORQUE_SCALE = 10    # three entries: torque [N m] applied per unit of the inner u
OPT_FORCE_SCALE = 16     # three entries: force [N] per unit of the outer u
# Entries of the learning run's setup (not the law; filled by the learning closed loop,
# neutral here, so the flight law never sees them): see learning.setup.LearningSetup.
OPT_YAW_STEP = 13        # yaw reference step [rad] ...
OPT_YAW_STEP_T = 14      # ... from this time on [s]
OPT_GAIN_SCALE = 15      # gains applied = this x (-A^-1 beta) (1: the exact minimizer)
OPT_Z_SIGN = 19          # +1: the RCAC's performance variable is z = y - r; -1: r - y
OPT_SIZE = 20


@dataclass(frozen=True)
class ControllerOptions:
    """Switches that change the P-PI law. Defaults reproduce the paper.

    Attributes:
        gravity_feedforward: add m g (upwards) to F_d.
        velocity_feedforward: use e_v = k_p1 e + r' - y' in the outer loops (as PX4 does).
        thrust_mode: see :class:`ThrustMode`.
        max_thrust_n: upper thrust limit [N], or None for none.
        max_tilt_deg: limit of the desired tilt from vertical [deg], or None.
        max_torque_nm: per-axis body torque limits (x, y, z) [N m], or None.
        inner_angle_unit: unit of the inner loops' errors e [rad or deg] and rates y'
            [rad/s or deg/s] (so of Phi and z), a key of :data:`INNER_ANGLE_UNITS`.
        inner_rates: y' of the inner loops, see :class:`InnerRates`.
        inner_torque_scale: torque [N m] applied per unit of the inner loops' u, per body
            axis (x, y, z); (1, 1, 1) means u is the torque in N m; J's diagonal means u
            is an angular acceleration [rad/s^2].
        outer_force_scale: force [N] of F_d per unit of the outer loops' u, per axis
            (north, east, down); (1, 1, 1) means u is the force in N; the mass means u is
            an acceleration [m/s^2]. The gravity feed-forward is added in N after it.
    """

    gravity_feedforward: bool = True
    velocity_feedforward: bool = False
    thrust_mode: ThrustMode = ThrustMode.MAGNITUDE
    max_thrust_n: float | None = None
    max_tilt_deg: float | None = None
    max_torque_nm: tuple[float, float, float] | None = field(default=None)
    inner_angle_unit: str = "rad"
    inner_rates: InnerRates = InnerRates.EULER
    inner_torque_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    outer_force_scale: tuple[float, float, float] = (1.0, 1.0, 1.0)

    def __post_init__(self) -> None:
        if self.max_thrust_n is not None and not self.max_thrust_n > 0.0:
            raise ValueError(f"max_thrust_n must be positive, got {self.max_thrust_n}")
        if self.max_tilt_deg is not None and not 0.0 < self.max_tilt_deg < 90.0:
            raise ValueError(f"max_tilt_deg must be in (0, 90), got {self.max_tilt_deg}")
        if self.max_torque_nm is not None and (
            len(self.max_torque_nm) != 3 or not all(t > 0.0 for t in self.max_torque_nm)
        ):
            raise ValueError(f"max_torque_nm needs three positive limits, got {self.max_torque_nm}")
        if self.inner_angle_unit not in INNER_ANGLE_UNITS:
            raise ValueError(f"unknown inner_angle_unit {self.inner_angle_unit!r}; choices: "
                             f"{', '.join(INNER_ANGLE_UNITS)}")
        for key in ("inner_torque_scale", "outer_force_scale"):
            scale = getattr(self, key)
            if len(scale) != 3 or not all(math.isfinite(v) and 1e-6 <= v <= 1e6
                                          for v in scale):
                raise ValueError(f"{key} needs three numbers in [1e-06, 1e+06], got "
                                 f"{list(scale)}")

    def as_array(self) -> np.ndarray:
        """The option vector of the compiled closed loop (inf means no limit)."""
        opts = np.full(OPT_SIZE, np.inf)
        opts[OPT_GRAVITY_FF] = float(self.gravity_feedforward)
        opts[OPT_VELOCITY_FF] = float(self.velocity_feedforward)
        opts[OPT_PROJECTED] = float(self.thrust_mode is ThrustMode.PROJECTED)
        if self.max_thrust_n is not None:
            opts[OPT_MAX_THRUST] = self.max_thrust_n
        if self.max_tilt_deg is not None:
            opts[OPT_MAX_TILT] = math.radians(self.max_tilt_deg)
        if self.max_torque_nm is not None:
            opts[OPT_MAX_TORQUE:OPT_MAX_TORQUE + 3] = self.max_torque_nm
        opts[OPT_ANGLE_SCALE] = INNER_ANGLE_UNITS[self.inner_angle_unit]
        opts[OPT_BODY_RATES] = float(self.inner_rates is InnerRates.BODY)
        opts[OPT_TORQUE_SCALE:OPT_TORQUE_SCALE + 3] = self.inner_torque_scale
        opts[OPT_FORCE_SCALE:OPT_FORCE_SCALE + 3] = self.outer_force_scale
        opts[OPT_YAW_STEP], opts[OPT_YAW_STEP_T], opts[OPT_GAIN_SCALE] = 0.0, 0.0, 1.0
        opts[OPT_Z_SIGN] = 1.0
        return opts

    def as_dict(self) -> dict:
        """Plain-data form for files (None entries omitted, as TOML has no null)."""
        d = {
            "gravity_feedforward": self.gravity_feedforward,
            "velocity_feedforward": self.velocity_feedforward,
            "thrust_mode": self.thrust_mode.value,
        }
        if self.max_thrust_n is not None:
            d["max_thrust_n"] = self.max_thrust_n
        if self.max_tilt_deg is not None:
            d["max_tilt_deg"] = self.max_tilt_deg
        if self.max_torque_nm is not None:
            d["max_torque_nm"] = list(self.max_torque_nm)
        # The inner-loop unit options only when they differ from SI, so files written
        # before they existed and files written with the defaults read the same.
        if self.inner_angle_unit != "rad":
            d["inner_angle_unit"] = self.inner_angle_unit
        if self.inner_rates is not InnerRates.EULER:
            d["inner_rates"] = self.inner_rates.value
        if tuple(self.inner_torque_scale) != (1.0, 1.0, 1.0):
            d["inner_torque_scale"] = list(self.inner_torque_scale)
        if tuple(self.outer_force_scale) != (1.0, 1.0, 1.0):
            d["outer_force_scale"] = list(self.outer_force_scale)
        return d


@njit(cache=True, inline="always")
def inner_measurements(roll, pitch, p, q, r, opts):
    """The inner loops' rates y' in the law's unit: Euler angle rates ``S(Theta) w`` or the
    body rates ``w = (p, q, r)`` [rad/s], times ``opts[OPT_ANGLE_SCALE]``."""
    if opts[OPT_BODY_RATES] > 0.5:
        rates = (p, q, r)
    else:
        rates = euler321_rates(roll, pitch, p, q, r)
    c = opts[OPT_ANGLE_SCALE]
    if c == 1.0:  # SI: no multiplication, so the default law is bit-identical to before
        return rates
    return (c * rates[0], c * rates[1], c * rates[2])


@njit(cache=True, inline="always")
def ppi_loop(kp1, kp2, ki, e, y_rate, integral, rate_ff):
    """One P-PI loop: returns ``(u, e_v)`` for error ``e = r - y``, measured rate ``y'`` and
    ``integral = int(e_v)``; ``rate_ff`` is r' (0 without velocity feed-forward)."""
    e_v = kp1 * e + rate_ff - y_rate
    return kp1 * e + kp2 * e_v + ki * integral, e_v


@njit(cache=True, inline="always")
def force_to_attitude(fx, fy, fz, yaw, r13, r23, r33, projected, max_tilt):
    """Thrust [N] and desired roll, pitch [rad] that realize the force F_d (world NED) [N].

    The desired body z axis (thrust along body -z) is ``-F_d / |F_d|``, tilted at most
    ``max_tilt`` [rad] (inf: no limit); roll and pitch are the 3-2-1 angles that put it
    there for the reference yaw exactly. ``(r13, r23, r33) = R e3`` is the current body z
    axis, used when ``projected`` is true (T = -F_d . R e3); otherwise T = |F_d|, or, when
    the tilt limit clamps, the part of F_d along the limited axis. T is clipped at 0. A zero
    F_d, and a straight-down F_d under a tilt limit, give a level attitude.
    """
    fn = math.sqrt(fx * fx + fy * fy + fz * fz)
    if fn < 1e-12:
        return 0.0, 0.0, 0.0
    bx, by, bz = -fx / fn, -fy / fn, -fz / fn
    clamped = False
    if max_tilt < math.pi:
        h = math.sqrt(bx * bx + by * by)
        if math.atan2(h, bz) > max_tilt:
            clamped = True
            if h > 1e-12:
                st = math.sin(max_tilt)
                bx, by, bz = st * bx / h, st * by / h, math.cos(max_tilt)
            else:  # F_d straight down: no direction to lean in, stay level
                bx, by, bz = 0.0, 0.0, 1.0
    cy, sy = math.cos(yaw), math.sin(yaw)
    vx = cy * bx + sy * by
    vy = -sy * bx + cy * by
    pitch_d = math.atan2(vx, bz)
    roll_d = math.atan2(-vy, math.sqrt(vx * vx + bz * bz))
    if projected:
        thrust = -(fx * r13 + fy * r23 + fz * r33)
    elif clamped:
        thrust = -(fx * bx + fy * by + fz * bz)  # the part of F_d along the limited axis
    else:
        thrust = fn
    if thrust < 0.0:
        thrust = 0.0
    return thrust, roll_d, pitch_d


@njit(cache=True, inline="always")
def inner_error(difference_rad, opts):
    """The inner loop's error e in the law's unit from ``wanted - angle`` [rad] (wrapped to
    (-pi, pi] first)."""
    e = wrap_pi(difference_rad)
    c = opts[OPT_ANGLE_SCALE]
    return e if c == 1.0 else c * e


@njit(cache=True, inline="always")
def inner_torque(u, axis, opts):
    """Torque [N m] about body ``axis`` (0, 1, 2) from the inner loop's output ``u``."""
    s = opts[OPT_TORQUE_SCALE + axis]
    return u if s == 1.0 else s * u


@njit(cache=True, inline="always")
def outer_force(u, axis, opts):
    """Force [N] along NED ``axis`` (0, 1, 2) from the outer loop's output ``u``."""
    s = opts[OPT_FORCE_SCALE + axis]
    return u if s == 1.0 else s * u


# ---------------------------------------------------------------- the law in discrete time
# memory of :func:`ppi_update`
M_INT, M_THRUST, M_ROLL_D, M_PITCH_D, M_TORQUE = 0, 6, 7, 8, 9
M_SIZE = 12


@njit(cache=True)
def ppi_update(tick, pos_every, dt, meas, ref, gains, opts, mass, gravity, rotor_from_wrench,
               max_rotor_thrust, mem, u):
    """The learned P-PI law on a flight controller: one rate-loop tick.

    The outer loops (x, y, z) run every ``pos_every`` ticks, the inner loops (roll, pitch,
    yaw) every tick of ``dt`` [s]; integrals are forward Euler. Thrust [N] and torque [N m]
    are turned into rotor thrusts with ``rotor_from_wrench`` (n x 4, the pseudo-inverse of
    the rotor effectiveness) and then into normalized motor commands ``u`` in [0, 1]
    (fractions of ``max_rotor_thrust`` [N]), clipped.

    Args:
        meas: [pos (3), vel (3), q (4), gyro (3)] as measured (NED, FRD).
        ref: [pos (3), vel (3), yaw]; the velocity is used only with velocity feed-forward.
        gains: (6, 3) [k_p1, k_p2, k_i] in LOOPS order; opts: ControllerOptions.as_array().
        mass, gravity: for the gravity feed-forward [kg, m/s^2].
        mem: M_SIZE floats, zeros at start.
    """
    rot = quat_to_rotation(meas[6], meas[7], meas[8], meas[9])
    if tick % pos_every == 0:
        dtp = dt * pos_every
        use_vff = opts[OPT_VELOCITY_FF] > 0.5
        f = np.empty(3)
        for i in range(3):
            e = ref[i] - meas[i]
            ff = ref[3 + i] if use_vff else 0.0
            u_i, e_v = ppi_loop(gains[i, 0], gains[i, 1], gains[i, 2], e, meas[3 + i],
                                mem[M_INT + i], ff)
            f[i] = outer_force(u_i, i, opts)
            mem[M_INT + i] += e_v * dtp
        thrust, roll_d, pitch_d = force_to_attitude(
            f[0], f[1], f[2] - mass * gravity * opts[OPT_GRAVITY_FF], ref[6], rot[2], rot[5],
            rot[8], opts[OPT_PROJECTED] > 0.5, opts[OPT_MAX_TILT])
        mem[M_THRUST] = min(thrust, opts[OPT_MAX_THRUST])
        mem[M_ROLL_D], mem[M_PITCH_D] = roll_d, pitch_d
    roll, pitch, yaw = rotation_to_euler321(rot[0], rot[3], rot[6], rot[7], rot[8])
    rates = inner_measurements(roll, pitch, meas[10], meas[11], meas[12], opts)
    angles = (roll, pitch, yaw)
    wanted = (mem[M_ROLL_D], mem[M_PITCH_D], ref[6])
    for i in range(3):
        e = inner_error(wanted[i] - angles[i], opts)
        tau, e_v = ppi_loop(gains[3 + i, 0], gains[3 + i, 1], gains[3 + i, 2], e, rates[i],
                            mem[M_INT + 3 + i], 0.0)
        mem[M_INT + 3 + i] += e_v * dt
        lim = opts[OPT_MAX_TORQUE + i]
        mem[M_TORQUE + i] = max(-lim, min(lim, inner_torque(tau, i, opts)))
    for r in range(rotor_from_wrench.shape[0]):
        fr = (rotor_from_wrench[r, 0] * mem[M_THRUST] + rotor_from_wrench[r, 1] * mem[M_TORQUE]
              + rotor_from_wrench[r, 2] * mem[M_TORQUE + 1]
              + rotor_from_wrench[r, 3] * mem[M_TORQUE + 2])
        u[r] = min(max(fr / max_rotor_thrust, 0.0), 1.0)
