"""Stability margins of PX4's attitude and rate loops, per axis, for a parameter set on a
vehicle: the check that tells, before an upload, whether mapped gains will ring.

Small-angle, linear model of one axis of PX4's cascade (stage 5 and 6 of
:mod:`sim.px4_autopilot`) on the vehicle of a profile, in the frequency domain:

    plant        omega = tau / (J s + D)            J inertia [kg m^2], D angular damping
    motors       tau = tau_unit u / (T_m s + 1)     tau_unit: N m per normalized PX4 unit
    rate loop    u = K (P + I / s) (omega_sp - omega_meas),  omega_meas = F(s) e^{-s d} omega
    attitude     omega_sp = K_att (theta_sp - theta_meas),   theta_meas = e^{-s d} theta

F is the gyro's second-order Butterworth low-pass, d the feedback delay plus half a sample of
each loop (zero-order hold); K_att is MC_ROLL_P (MC_PITCH_P; for yaw MC_YAW_P, whose PX4
de-weighting cancels for small yaw errors). The rate D term acts on the measured angular
acceleration (K D s F e^{-s d} omega), as PX4's does.

Margins are those of the attitude loop opened at theta_meas, with the rate loop closed
(``L = K_att T_rate(s) / s e^{-s d}``), and of the rate loop opened at omega_meas: the phase
margin at the gain crossover and the gain margin at the phase crossover, whose frequency is
where a loop with too little margin rings (a limit cycle sits near it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

AXES = ("roll", "pitch", "yaw")
_NAMES = {
    "roll": ("MC_ROLL_P", "MC_ROLLRATE_P", "MC_ROLLRATE_I", "MC_ROLLRATE_D", "MC_ROLLRATE_K"),
    "pitch": ("MC_PITCH_P", "MC_PITCHRATE_P", "MC_PITCHRATE_I", "MC_PITCHRATE_D",
              "MC_PITCHRATE_K"),
    "yaw": ("MC_YAW_P", "MC_YAWRATE_P", "MC_YAWRATE_I", "MC_YAWRATE_D", "MC_YAWRATE_K"),
}
MIN_PHASE_MARGIN_DEG = 30.0
"""Below this the attitude loop is called ringing (a well-damped loop has 45 deg or more)."""


@dataclass(frozen=True)
class LoopMargins:
    """Margins of one axis. Frequencies in Hz, gain margins in dB (inf: the phase never
    crosses -180 deg), phase margins in degrees (negative: unstable).

    Attributes:
        axis: roll, pitch or yaw.
        attitude_phase_margin_deg, attitude_crossover_hz: of the attitude loop.
        attitude_gain_margin_db, attitude_phase_crossover_hz: where it would ring.
        rate_phase_margin_deg, rate_crossover_hz, rate_gain_margin_db: of the rate loop.
    """

    axis: str
    attitude_phase_margin_deg: float
    attitude_crossover_hz: float
    attitude_gain_margin_db: float
    attitude_phase_crossover_hz: float
    rate_phase_margin_deg: float
    rate_crossover_hz: float
    rate_gain_margin_db: float

    @property
    def ringing(self) -> bool:
        return not self.attitude_phase_margin_deg >= MIN_PHASE_MARGIN_DEG

    def describe(self) -> str:
        return (f"{self.axis}: attitude loop phase margin {self.attitude_phase_margin_deg:.0f} "
                f"deg at {self.attitude_crossover_hz:.2f} Hz, gain margin "
                f"{self.attitude_gain_margin_db:.1f} dB (phase -180 deg at "
                f"{self.attitude_phase_crossover_hz:.2f} Hz); rate loop phase margin "
                f"{self.rate_phase_margin_deg:.0f} deg at {self.rate_crossover_hz:.1f} Hz")


def _butterworth2(s: np.ndarray, cutoff_hz: float | None) -> np.ndarray:
    if cutoff_hz is None:
        return np.ones_like(s)
    wc = 2.0 * math.pi * cutoff_hz
    return wc * wc / (s * s + math.sqrt(2.0) * wc * s + wc * wc)


def _margins(freq_hz: np.ndarray, loop: np.ndarray) -> tuple[float, float, float, float]:
    """(phase margin [deg], gain crossover [Hz], gain margin [dB], phase crossover [Hz]) of
    an open-loop frequency response sampled on an increasing grid."""
    mag = np.abs(loop)
    phase = np.unwrap(np.angle(loop))
    below = np.flatnonzero((mag[:-1] >= 1.0) & (mag[1:] < 1.0))
    if below.size:
        i = below[0]
        f = np.interp(0.0, [-math.log(mag[i]), -math.log(mag[i + 1])], freq_hz[i:i + 2])
        ph = np.interp(f, freq_hz[i:i + 2], phase[i:i + 2])
        pm, fc = math.degrees(ph) + 180.0, float(f)
    else:
        pm, fc = math.inf, math.nan
    cross = np.flatnonzero((phase[:-1] > -math.pi) & (phase[1:] <= -math.pi))
    if cross.size:
        i = cross[0]
        f = np.interp(-math.pi, [phase[i + 1], phase[i]], [freq_hz[i + 1], freq_hz[i]])
        g = np.interp(f, freq_hz[i:i + 2], mag[i:i + 2])
        gm, fp = -20.0 * math.log10(g), float(f)
    else:
        gm, fp = math.inf, math.nan
    return pm, fc, gm, fp


def _axis_model(axis: str, vehicle, environment, freq_hz: np.ndarray | None):
    """The frequency-domain pieces of one axis that :func:`axis_margins` and
    :func:`attitude_gain_limits` share: ``(f, s, plant, gyro, d_att)``, the frequency grid
    [Hz] and s = j 2 pi f, the torque-per-unit plant with its motor lag [rad/s^2 per PX4
    unit, as rate over unit], the measured rate's filter and delay, and the attitude loop's
    feedback delay [s]."""
    i = AXES.index(axis)
    r = vehicle.rotors
    inertia = vehicle.inertia_kg_m2[i]
    damping = vehicle.drag.angular_nm_per_rad_s[i] if hasattr(vehicle.drag,
                                                              "angular_nm_per_rad_s") else 0.0
    tau_unit = r.torque_per_unit_nm()[i]
    t_motor = 0.5 * (r.time_constant_up_s + r.time_constant_down_s)
    sens = environment.sensors
    f = np.geomspace(0.01, 0.45 * environment.rate_loop_hz, 4000) if freq_hz is None else freq_hz
    s = 2j * math.pi * f
    d = sens.delay_s
    d_rate = d + 0.5 / environment.rate_loop_hz
    d_att = d + 0.5 / environment.attitude_loop_hz
    plant = tau_unit / ((t_motor * s + 1.0) * (inertia * s + damping))
    gyro = _butterworth2(s, sens.gyro_cutoff_hz) * np.exp(-s * d_rate)
    return f, s, plant, gyro, d_att


def axis_margins(axis: str, values: dict[str, float], vehicle, environment,
                 freq_hz: np.ndarray | None = None) -> LoopMargins:
    """The margins of ``axis`` for PX4 parameters ``values`` (missing names: PX4's defaults)
    on ``vehicle`` (a profile with rotors) in ``environment`` (loop rates, gyro filter,
    feedback delay)."""
    from sim.px4_parameters import px4_defaults

    p = px4_defaults(vehicle.px4_airframe) | dict(values)
    k_att, rate_p, rate_i, rate_d, rate_k = (float(p[n]) for n in _NAMES[axis])
    f, s, plant, gyro, d_att = _axis_model(axis, vehicle, environment, freq_hz)
    rate_loop = rate_k * ((rate_p + rate_i / s) + rate_d * s) * plant * gyro
    closed_rate = (rate_k * (rate_p + rate_i / s) * plant) / (1.0 + rate_loop)
    att_loop = k_att * closed_rate / s * np.exp(-s * d_att)
    pm, fc, gm, fp = _margins(f, att_loop)
    rpm, rfc, rgm, _ = _margins(f, rate_loop)
    return LoopMargins(axis, pm, fc, gm, fp, rpm, rfc, rgm)


def margins(values: dict[str, float], vehicle, environment) -> dict[str, LoopMargins]:
    """:func:`axis_margins` of roll, pitch and yaw."""
    return {a: axis_margins(a, values, vehicle, environment) for a in AXES}


def enforce_phase_margin(values: dict[str, float], vehicle, environment,
                         min_phase_margin_deg: float = 45.0) -> tuple[dict[str, float],
                                                                      list[str]]:
    """Lower the roll and pitch attitude P (MC_ROLL_P, MC_PITCH_P) until each attitude loop
    has ``min_phase_margin_deg`` of phase margin, keeping the rate loop as it is; the largest
    such P (by bisection, to 0.5 %). Returns the new values and one note per change. Yaw is
    left alone: its loop is slow and soft by design (PX4's own default has about 42 deg on
    the x500) and it is not where mapped gains rang.

    Why the attitude P: the learned law pairs a stiff attitude loop with a slow rate loop
    (its k_p2 is small), so the attitude loop crosses over near the rate loop's bandwidth;
    with the motors' lag and the feedback delay that leaves little phase (it rang at 1.3 Hz
    in real PX4). Lowering the outer gain restores the cascade's separation; raising the
    rate gain instead would push the rate loop into the motors' lag."""
    out = dict(values)
    notes = []
    for axis in ("roll", "pitch"):
        k_name = _NAMES[axis][0]
        before = axis_margins(axis, out, vehicle, environment)
        if before.attitude_phase_margin_deg >= min_phase_margin_deg or k_name not in out:
            continue
        lo, hi = 0.0, float(out[k_name])
        while hi - lo > 0.005 * hi:
            mid = 0.5 * (lo + hi)
            pm = axis_margins(axis, out | {k_name: mid}, vehicle,
                              environment).attitude_phase_margin_deg
            lo, hi = (mid, hi) if pm >= min_phase_margin_deg else (lo, mid)
        if lo <= 0.0:
            notes.append(f"MARGIN {axis}: no attitude P gives {min_phase_margin_deg:g} deg "
                         f"({before.describe()}); left as it is")
            continue
        after = axis_margins(axis, out | {k_name: lo}, vehicle, environment)
        notes.append(f"MARGIN {k_name}: {out[k_name]:.4g} -> {lo:.4g} for a "
                     f"{min_phase_margin_deg:g} deg phase margin of the {axis} attitude loop "
                     f"on {vehicle.name} (was {before.attitude_phase_margin_deg:.0f} deg at "
                     f"{before.attitude_crossover_hz:.2f} Hz: it would ring; now "
                     f"{after.attitude_phase_margin_deg:.0f} deg)")
        out[k_name] = lo
    return out, notes


def attitude_gain_limits(axis: str, vehicle, environment, rate_p: np.ndarray,
                         rate_i: np.ndarray, min_phase_margin_deg: float = 45.0,
                         rate_d: float = 0.0, freq_hz: np.ndarray | None = None) -> np.ndarray:
    """The largest attitude P [1/s] (MC_ROLL_P, MC_PITCH_P, MC_YAW_P) whose attitude loop has
    ``min_phase_margin_deg`` of phase margin, on the grid ``rate_p`` x ``rate_i`` of the
    axis's rate P and I (PX4 units, MC_*RATE_K = 1, rate D ``rate_d``), on ``vehicle`` in
    ``environment``: shape (len(rate_p), len(rate_i)); inf where no P is limited.

    The model is :func:`axis_margins`'s, on its frequency grid. With the attitude loop
    ``L = K G(s)``, G = T_rate / s e^{-s d}, the phase margin is at least the asked one for
    every K up to ``1 / |G(j w_pm)|``, w_pm the first frequency where G's phase falls to
    ``-(180 - margin)`` deg: below w_pm the phase is above that, so a first gain crossover
    there has more margin, and at w_pm the loop gain is at most 1. (That is what
    :func:`enforce_phase_margin`'s bisection finds, to its 0.5 %.)"""
    f, s, plant, gyro, d_att = _axis_model(axis, vehicle, environment, freq_hz)
    p = np.asarray(rate_p, dtype=float)[:, None, None]
    ki = np.asarray(rate_i, dtype=float)[None, :, None]
    pi_term = p + ki / s
    rate_loop = (pi_term + rate_d * s) * plant * gyro
    g = pi_term * plant / (1.0 + rate_loop) / s * np.exp(-s * d_att)
    phase = np.unwrap(np.angle(g), axis=-1)
    limit = -math.pi + math.radians(min_phase_margin_deg)
    below = phase <= limit
    first = np.argmax(below, axis=-1)
    found = below.any(axis=-1)
    mag = np.take_along_axis(np.abs(g), first[..., None], axis=-1)[..., 0]
    return np.where(found, 1.0 / np.maximum(mag, 1e-300), np.inf)
