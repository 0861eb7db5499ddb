"""The fits: rotational dynamics per axis (effectiveness, damping, motor lag, delay), thrust
per command and its curve, and linear drag, by least squares on flight data.

Everything is resampled onto a uniform grid (the gyro's rate, at most 500 Hz) over the
airborne stretches where every signal a fit needs is present (:func:`build_grid`); held
signals (commands) by zero-order hold, sampled ones (gyro, accelerometer) linearly. Both
sides of each model equation pass the same causal low-pass (a state-variable filter: the
equations are linear and time-invariant, so they hold between the filtered signals), which
keeps noise out of the differentiated gyro without a phase error between the sides. The data
are cut into blocks (default 2 s); each block has its own constant (a trim torque, an
accelerometer bias), removed by taking each block's mean out of every signal
(Frisch-Waugh), and the uncertainties are a bootstrap over blocks (blocks drawn with
replacement, the whole fit, delay and lag included, redone on each draw): the residuals are
coloured, so the least-squares covariance alone would be too small.

Rotational model, per body axis (roll, pitch, yaw; small rates, gyroscopic terms left out)::

    d omega/dt = b s(t) - d omega + e_block,    T s'(t) = c(t - delta) - s

with ``c`` the normalized torque command (PX4's vehicle_torque_setpoint, or the motor
commands through the pseudo-inverse of PX4's mixer), ``T`` the motor time constant and
``delta`` the delay from the command to the rotors, both shared by the three axes (the same
motors). ``b`` [rad/s^2 per unit] is torque per unit over inertia, ``d`` [1/s] damping over
inertia: neither inertia nor torque is observable alone. ``T`` and ``delta`` are found on a
grid (coarse, then fine), ``b`` and ``d`` by linear least squares at each grid point.

Thrust model (specific force along body z from the accelerometer)::

    -a_z = A sum_i s_i + B sum_i s_i^2 + D_z v_bz

with ``s_i`` motor i's lagged command: full thrust over mass is ``A + B`` per rotor [m/s^2]
and PX4's thrust curve factor THR_MDL_FAC ``f = B / (A + B)`` (``F_i = F_max (f u^2 +
(1 - f) u)``). With the collective thrust setpoint instead of the motors (motors logged
too slowly) ``sum_i s_i`` is ``n_eff`` times the lagged setpoint and ``f`` is not fitted.

Drag (body x and y): ``a_x = -(D_x / m) v_bx + e_block`` on the estimated velocity rotated
into body axes (air-relative only without wind: a wind biases it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rcac_companion.identification.data import IdentificationData, Series

AXES = ("roll", "pitch", "yaw")
MAX_GRID_HZ = 500.0
BLOCK_S = 2.0
DRAG_BLOCK_S = 4.0
BOOTSTRAP = 200
ROTATION_CUTOFF_HZ = 30.0
THRUST_CUTOFF_HZ = 5.0
TAU_RANGE_S = (0.004, 0.3)
DELAY_MAX_S = 0.06
# an axis is identified when its effectiveness is this sure and the model explains this much
MAX_RELATIVE_SIGMA = 0.10
MIN_R2 = 0.25
COMMAND_HELD = False  # commands read between samples linearly (see fit_rotation)
MIN_VAF = 0.6  # simulated rate against measured, per block: below it an excited axis is poor


@dataclass
class Grid:
    """A uniform time grid over usable stretches.

    Attributes:
        t: sample times [s] (segments concatenated); h: step [s].
        segments: (start, stop) index ranges of each stretch in ``t``.
    """

    t: np.ndarray
    h: float
    segments: list[tuple[int, int]]

    @property
    def spans_s(self) -> list[tuple[float, float]]:
        return [(float(self.t[a]), float(self.t[b - 1])) for a, b in self.segments]

    @property
    def duration_s(self) -> float:
        return sum(b - a for a, b in self.segments) * self.h


def _gaps(t: np.ndarray, max_gap: float) -> list[tuple[float, float]]:
    """Stretches of ``t`` without a gap longer than ``max_gap``."""
    if t.size < 2:
        return []
    cut = np.flatnonzero(np.diff(t) > max_gap)
    starts = np.concatenate(([0], cut + 1))
    stops = np.concatenate((cut, [t.size - 1]))
    return [(float(t[a]), float(t[b])) for a, b in zip(starts, stops) if t[b] > t[a]]


def _intersect(a: list[tuple[float, float]], b: list[tuple[float, float]]):
    out = []
    for a0, a1 in a:
        for b0, b1 in b:
            lo, hi = max(a0, b0), min(a1, b1)
            if hi > lo:
                out.append((lo, hi))
    return out


def build_grid(data: IdentificationData, signals: list[Series], margin_s: float = 1.0,
               min_segment_s: float = 1.0) -> Grid | None:
    """A grid at the first signal's rate (at most 500 Hz) over the airborne stretches,
    ``margin_s`` in from take-off and landing, where every signal of ``signals`` has no gap
    over 5 of its sample intervals (at least 0.1 s); None if nothing is left."""
    rate = min(signals[0].rate_hz, MAX_GRID_HZ)
    if rate <= 0:
        return None
    h = round(1.0 / rate, 6)
    spans = [(a + margin_s, b - margin_s) for a, b in data.airborne if b - a > 2 * margin_s]
    for s in signals:
        spans = _intersect(spans, _gaps(s.t, max(0.1, 5.0 / max(s.rate_hz, 1e-9))))
    ts, segments, n = [], [], 0
    for a, b in spans:
        if b - a < min_segment_s:
            continue
        k = int((b - a) / h)
        ts.append(a + h * np.arange(k))
        segments.append((n, n + k))
        n += k
    if not segments:
        return None
    return Grid(np.concatenate(ts), h, segments)


def sample(series: Series, t: np.ndarray, held: bool) -> np.ndarray:
    """``series`` at ``t``: zero-order hold (``held``) or linear interpolation; (n, k)."""
    if held:  # a sample at t (to a microsecond, a ULog's resolution) holds from t on
        i = np.clip(np.searchsorted(series.t, t + 1e-7, side="right") - 1, 0,
                    series.t.size - 1)
        return series.values[i]
    return np.column_stack([np.interp(t, series.t, series.values[:, j])
                            for j in range(series.values.shape[1])])


def recursion(a: complex | float, v: np.ndarray, y_init) -> np.ndarray:
    """``y[k] = a y[k-1] + v[k]`` along axis 0 from ``y[-1] = y_init``, |a| < 1, in blocks
    of vectorized sums (numpy only: scipy.signal alone takes about 1.8 s to import, more
    than half of identify's budget on a 10-minute log)."""
    v = np.asarray(v)
    dtype = np.result_type(v, a, complex if isinstance(a, complex) else float)
    out = np.empty(v.shape, dtype=dtype)
    la = -math.log(abs(a)) if abs(a) > 0 else 1e3
    size = int(max(1, min(512, 300.0 / max(la, 1e-12))))
    j = np.arange(size)
    shape = (-1,) + (1,) * (v.ndim - 1)
    prev = np.asarray(y_init, dtype=dtype)
    for k0 in range(0, v.shape[0], size):
        blk = v[k0:k0 + size]
        m = blk.shape[0]
        up = (a ** (j[:m] + 1.0)).reshape(shape)
        down = (a ** (-j[:m].astype(float))).reshape(shape)
        y = up / a * np.cumsum(blk * down, axis=0) + up * prev
        out[k0:k0 + m] = y
        prev = y[-1]
    return out


def butterworth2(cutoff_hz: float, fs: float) -> tuple[float, float, float, float, float]:
    """(b0, b1, b2, a1, a2) of a 2nd-order Butterworth low-pass (bilinear, pre-warped), as
    scipy.signal.butter(2, cutoff, fs=fs) gives them."""
    k = math.tan(math.pi * cutoff_hz / fs)
    norm = 1.0 / (1.0 + math.sqrt(2.0) * k + k * k)
    b0 = k * k * norm
    return b0, 2.0 * b0, b0, 2.0 * (k * k - 1.0) * norm, (1.0 - math.sqrt(2.0) * k + k * k) * norm


def biquad_filter(coef, x: np.ndarray) -> np.ndarray:
    """The biquad ``coef`` (:func:`butterworth2`) along axis 0, started at rest on x[0] (unit
    DC gain), by partial fractions into two complex first-order recursions."""
    b0, b1, b2, a1, a2 = coef
    p = complex(np.roots([1.0, a1, a2])[0])
    q = p.conjugate()
    # H(z) = c0 + r / (1 - p z^-1) + conj(r) / (1 - q z^-1)
    c0 = b2 / a2
    num = lambda z: b0 + b1 / z + b2 / z ** 2  # noqa: E731
    r = (num(p) - c0 * (1 + a1 / p + a2 / p ** 2)) / (1 - q / p)
    x0 = x[0]
    w = recursion(p, x, x0 / (1 - p))
    return c0 * x + 2.0 * np.real(r * w)


def _lowpass(grid: Grid, x: np.ndarray, cutoff_hz: float) -> np.ndarray:
    """Causal 2nd-order Butterworth per segment, started at rest on the first value."""
    fs = 1.0 / grid.h
    coef = butterworth2(min(cutoff_hz, 0.45 * fs), fs)
    out = np.empty_like(x, dtype=float)
    for a, b in grid.segments:
        out[a:b] = biquad_filter(coef, x[a:b])
    return out


def _lag(grid: Grid, x: np.ndarray, tau: float) -> np.ndarray:
    """First-order lag ``tau s' = x - s`` per segment, exact for x linear between samples,
    started at x's first value."""
    h = grid.h
    a = math.exp(-h / tau)
    b0 = 1.0 - tau / h * (1.0 - a)
    b1 = tau / h * (1.0 - a) - a
    out = np.empty_like(x, dtype=float)
    for s0, s1 in grid.segments:
        seg = x[s0:s1]
        v = b0 * seg
        v[1:] += b1 * seg[:-1]
        v[0] += b1 * seg[0]
        out[s0:s1] = recursion(a, v, seg[0])  # at rest on the first value
    return out


def _shift(grid: Grid, x: np.ndarray, delay: float) -> np.ndarray:
    """x(t - delay) per segment, linear between samples, held at the first sample."""
    m, frac = divmod(delay / grid.h, 1.0)
    m = int(m)
    out = np.empty_like(x)
    for a, b in grid.segments:
        seg = x[a:b]
        pad = np.concatenate((np.repeat(seg[:1], m + 1, axis=0), seg))
        n = b - a
        cur = pad[1:1 + n]     # x[k - m]
        prev = pad[0:n]        # x[k - m - 1]
        out[a:b] = (1.0 - frac) * cur + frac * prev
    return out


def _blocks(grid: Grid, block_s: float, trim_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the samples used (``trim_s`` cut after each segment's start) and the start
    of each block within them (blocks never span two segments)."""
    per_block = max(int(round(block_s / grid.h)), 10)
    trim = int(math.ceil(trim_s / grid.h))
    idx, starts, n = [], [], 0
    for a, b in grid.segments:
        a2 = a + trim
        k = (b - a2) // per_block
        if k < 1:
            continue
        idx.append(np.arange(a2, a2 + k * per_block))
        starts.extend(n + per_block * np.arange(k))
        n += k * per_block
    if not idx:
        return np.empty(0, dtype=int), np.empty(0, dtype=int)
    return np.concatenate(idx), np.array(starts, dtype=int)


def _block_sums(x: np.ndarray, starts: np.ndarray) -> np.ndarray:
    return np.add.reduceat(x, starts, axis=-1)


@dataclass
class Estimate:
    """A fitted number: value, 1-sigma uncertainty (bootstrap over blocks) and unit."""

    value: float
    sigma: float
    unit: str

    @property
    def relative(self) -> float:
        return self.sigma / abs(self.value) if self.value else math.inf

    def as_json(self) -> dict:
        return {"value": self.value, "sigma": self.sigma, "unit": self.unit}


@dataclass
class AxisFit:
    """One body axis of the rotational fit.

    Attributes:
        axis: roll, pitch or yaw.
        effectiveness: b, angular acceleration per unit of normalized torque [rad/s^2].
        damping: d, damping over inertia [1/s].
        r2: share of the filtered angular acceleration's variance the model explains.
        vaf: share of the measured rate's variance that the model, simulated per block
            from the measured rate at the block's start, accounts for.
        identified: effectiveness sure to MAX_RELATIVE_SIGMA and r2 >= MIN_R2.
        poor: identified but vaf < MIN_VAF.
        reason: why not identified (empty when identified).
    """

    axis: str
    effectiveness: Estimate
    damping: Estimate
    r2: float
    vaf: float
    identified: bool
    poor: bool
    reason: str = ""


@dataclass
class RotationFit:
    """The three axes, the shared motor time constant and delay, and the grid used."""

    axes: dict[str, AxisFit]
    time_constant: Estimate
    delay: Estimate
    lag_identified: bool
    grid: Grid
    command_source: str
    command_rate_hz: float
    excitation_s: float
    trace: dict = field(default_factory=dict)  # signals for the plots


def _axis_stats(s: np.ndarray, w: np.ndarray, y: np.ndarray, starts: np.ndarray,
                wstats: np.ndarray) -> np.ndarray:
    """Per-block demeaned cross sums of the regressors s (..., n), -w and target y.

    Returns (..., n_blocks, 6): Sss, Ssw, Sww, Ssy, Swy, Syy with w entering as -w."""
    n = np.diff(np.append(starts, s.shape[-1]))
    ss = _block_sums(s * s, starts)
    s1 = _block_sums(s, starts)
    sw = _block_sums(s * w, starts)
    sy = _block_sums(s * y, starts)
    w1, y1, ww, wy, yy = wstats
    out = np.empty(s.shape[:-1] + (starts.size, 6))
    out[..., 0] = ss - s1 * s1 / n
    out[..., 1] = -(sw - s1 * w1 / n)
    out[..., 2] = ww - w1 * w1 / n
    out[..., 3] = sy - s1 * y1 / n
    out[..., 4] = -(wy - w1 * y1 / n)
    out[..., 5] = yy - y1 * y1 / n
    return out


def _solve(stats: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """b, d and RSS from summed stats (..., 6) of y = b s + d (-w)."""
    a11, a12, a22, r1, r2, yy = (stats[..., i] for i in range(6))
    det = a11 * a22 - a12 * a12
    det = np.where(np.abs(det) > 1e-300, det, np.nan)
    b = (a22 * r1 - a12 * r2) / det
    d = (a11 * r2 - a12 * r1) / det
    rss = yy - b * r1 - d * r2
    return b, d, rss


def torque_command(data: IdentificationData, mixer: np.ndarray) -> tuple[Series, str] | None:
    """The normalized torque command (roll, pitch, yaw) and its source: the motor commands
    through the pseudo-inverse of PX4's mixer when they are logged at least as fast as the
    torque setpoint (and at 100 Hz or more), else the torque setpoint."""
    tq = data.torque
    m = data.motors
    if m is not None and m.values.shape[1] == mixer.shape[0] and m.t.size > 10 and (
            tq is None or (m.rate_hz >= 100.0 and m.rate_hz >= 0.9 * tq.rate_hz)):
        c = m.values @ np.linalg.pinv(mixer).T  # (T, roll, pitch, yaw)
        return Series(m.t, c[:, 1:4]), f"{data.motors_source} through the mixer's inverse"
    if tq is not None and tq.t.size > 10:
        return tq, "vehicle_torque_setpoint" if data.kind == "ulog" else "torque setpoint"
    if m is not None and m.values.shape[1] == mixer.shape[0] and m.t.size > 10:
        c = m.values @ np.linalg.pinv(mixer).T
        return Series(m.t, c[:, 1:4]), f"{data.motors_source} through the mixer's inverse"
    return None


def fit_rotation(data: IdentificationData, command: Series, command_source: str,
                 block_s: float = BLOCK_S, seed: int = 0) -> RotationFit | None:
    """The rotational fit (module docstring) of ``data``'s gyro against ``command``; None if
    the two do not overlap in the air for at least one block."""
    grid = build_grid(data, [data.gyro, command])
    if grid is None:
        return None
    h = grid.h
    omega = sample(data.gyro, grid.t, held=False)
    cmd = sample(command, grid.t, held=COMMAND_HELD)
    wf = _lowpass(grid, omega, ROTATION_CUTOFF_HZ)
    yf = np.empty_like(wf)
    for a, b in grid.segments:
        yf[a:b] = np.gradient(wf[a:b], h, axis=0) if b - a > 2 else 0.0
    cf = _lowpass(grid, cmd, ROTATION_CUTOFF_HZ)
    idx, starts = _blocks(grid, block_s, trim_s=0.25)
    if starts.size < 2:
        return None
    w_u, y_u = wf[idx].T, yf[idx].T  # (3, n)
    wstats = np.stack([_block_sums(w_u, starts), _block_sums(y_u, starts),
                       _block_sums(w_u ** 2, starts), _block_sums(w_u * y_u, starts),
                       _block_sums(y_u ** 2, starts)])  # (5, 3 axes, n_blocks)

    def stats_at(taus: np.ndarray, delays: np.ndarray) -> np.ndarray:
        """(n_tau, n_delay, 3 axes, n_blocks, 6)."""
        out = np.empty((taus.size, delays.size, 3, starts.size, 6))
        for i, tau in enumerate(taus):
            lagged = _lag(grid, cf, float(tau))
            for j, dl in enumerate(delays):
                s = _shift(grid, lagged, float(dl))[idx].T  # the three axes at once
                out[i, j] = _axis_stats(s, w_u, y_u, starts, wstats)
        return out

    # per-axis quality at the coarse optimum decides which axes take part in the joint lag
    taus = np.geomspace(*TAU_RANGE_S, 22)
    delays = np.arange(0.0, DELAY_MAX_S + 1e-9, max(h, 0.002))
    coarse = stats_at(taus, delays)
    total = coarse.sum(axis=3)
    _, _, rss = _solve(total)
    r2 = 1.0 - rss / total[..., 5]
    own_best = np.nanmax(r2.reshape(-1, 3), axis=0)
    joint_axes = [a for a in range(3) if own_best[a] >= MIN_R2] or [int(np.nanargmax(own_best))]
    score = np.nansum(1.0 - r2[..., joint_axes], axis=-1)
    i0, j0 = np.unravel_index(np.nanargmin(score), score.shape)
    fine_taus = taus[i0] * np.geomspace(0.8, 1.25, 15)
    fine_delays = np.clip(delays[j0] + h * np.linspace(-1.5, 1.5, 13), 0.0, None)
    fine_delays = np.unique(np.round(fine_delays, 6))
    fine = stats_at(fine_taus, fine_delays)  # (nt, nd, 3, nb, 6)

    def pick(weights: np.ndarray | None):
        st = fine.sum(axis=3) if weights is None else np.einsum("ijabk,b->ijak", fine, weights)
        b, d, rss_ = _solve(st)
        r2_ = 1.0 - rss_ / st[..., 5]
        sc = np.nansum(1.0 - r2_[..., joint_axes], axis=-1)
        i, j = np.unravel_index(np.nanargmin(sc), sc.shape)
        return i, j, b[i, j], d[i, j], r2_[i, j]

    i, j, b, d, r2_best = pick(None)
    rng = np.random.default_rng(seed)
    nb = starts.size
    draws = []
    for _ in range(BOOTSTRAP):
        wts = np.bincount(rng.integers(0, nb, nb), minlength=nb).astype(float)
        bi, bj, bb, bd, _ = pick(wts)
        draws.append((fine_taus[bi], fine_delays[bj], *bb, *bd))
    draws = np.array(draws)
    sd = np.nanstd(draws, axis=0)
    tau, delay = float(fine_taus[i]), float(fine_delays[j])
    lagged = _shift(grid, _lag(grid, cf, tau), delay)
    axes, trace = {}, {"t": grid.t[idx], "measured": w_u.T, "modelled": np.empty_like(w_u.T),
                       "accel_measured": y_u.T, "accel_modelled": np.empty_like(y_u.T),
                       "blocks": starts}
    for a, name in enumerate(AXES):
        s = lagged[idx, a]
        sim, acc = _simulate_blocks(h, s, w_u[a], y_u[a], starts, b[a], d[a])
        trace["modelled"][:, a], trace["accel_modelled"][:, a] = sim, acc
        err = w_u[a] - sim
        vaf = float(1.0 - np.var(err) / np.var(w_u[a])) if np.var(w_u[a]) > 0 else 0.0
        eff = Estimate(float(b[a]), float(sd[2 + a]), "rad/s^2 per unit")
        damp = Estimate(float(d[a]), float(sd[5 + a]), "1/s")
        ok_b = eff.value > 0 and eff.relative <= MAX_RELATIVE_SIGMA
        identified = bool(ok_b and r2_best[a] >= MIN_R2)
        reason = ""
        if not identified:
            reason = (f"not excited enough: effectiveness {eff.value:.3g} +- {eff.sigma:.2g}, "
                      f"R2 {r2_best[a]:.2f} (needs +-{MAX_RELATIVE_SIGMA:.0%} and R2 >= "
                      f"{MIN_R2})")
        axes[name] = AxisFit(name, eff, damp, float(r2_best[a]), vaf, identified,
                             poor=identified and vaf < MIN_VAF, reason=reason)
    lag_ok = any(axes[AXES[a]].identified for a in joint_axes)
    return RotationFit(axes, Estimate(tau, float(sd[0]), "s"), Estimate(delay, float(sd[1]), "s"),
                       lag_identified=lag_ok, grid=grid, command_source=command_source,
                       command_rate_hz=command.rate_hz, excitation_s=idx.size * h, trace=trace)


def _simulate_blocks(h: float, s: np.ndarray, w: np.ndarray, y: np.ndarray,
                     starts: np.ndarray, b: float, d: float) -> tuple[np.ndarray, np.ndarray]:
    """The model's rate, integrated over each block from the measured rate at its start with
    the block's own constant, and its angular acceleration (b s - d w + e)."""
    sim = np.empty_like(w)
    acc = np.empty_like(w)
    d = max(d, 0.0)  # a negative damping (an unexcited axis) would integrate away
    bounds = np.append(starts, w.size)
    for k0, k1 in zip(bounds[:-1], bounds[1:]):
        e = float(np.mean(y[k0:k1] - b * s[k0:k1] + d * w[k0:k1]))
        u = b * s[k0:k1] + e
        a = 1.0 - h * d
        v = np.empty(k1 - k0)
        v[0] = 0.0
        v[1:] = h * u[:-1]
        sim[k0:k1] = recursion(a, v, w[k0] / a) if a > 0 else w[k0]
        acc[k0:k1] = u - d * w[k0:k1]
    return sim, acc


# -- thrust -----------------------------------------------------------------------------------


@dataclass
class ThrustFit:
    """Thrust per command over mass, its curve, vertical drag over mass.

    Attributes:
        thrust_over_mass: full thrust of one rotor over the mass [m/s^2] (A + B).
        curve: THR_MDL_FAC-shaped factor f (None when not fitted).
        drag_z_over_mass: D_z / m [1/s].
        hover_command: the motor command that hovers, m g / (n F_max).
        r2, residual_m_s2: fit quality of the specific force.
        source: the command used.
    """

    thrust_over_mass: Estimate
    curve: Estimate | None
    curve_identified: bool
    drag_z_over_mass: Estimate
    drag_z_identified: bool
    hover_command: Estimate
    r2: float
    residual_m_s2: float
    source: str
    samples_s: float
    trace: dict = field(default_factory=dict)


def body_velocity(data: IdentificationData, t: np.ndarray) -> np.ndarray | None:
    """Estimated velocity rotated into body FRD axes [m/s] at ``t`` (None without both)."""
    if data.velocity is None or data.attitude is None or data.velocity.t.size < 2 or (
            data.attitude.t.size < 2):
        return None
    v = sample(data.velocity, t, held=False)
    q = sample(data.attitude, t, held=False)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    # rotation body -> NED; body velocity = R^T v
    r = np.empty((t.size, 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - w * z)
    r[:, 0, 2] = 2 * (x * z + w * y)
    r[:, 1, 0] = 2 * (x * y + w * z)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - w * x)
    r[:, 2, 0] = 2 * (x * z - w * y)
    r[:, 2, 1] = 2 * (y * z + w * x)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return np.einsum("nji,nj->ni", r, v)


def fit_thrust(data: IdentificationData, mixer: np.ndarray, tau: float, gravity: float,
               block_s: float = BLOCK_S, seed: int = 0) -> ThrustFit | None:
    """The thrust fit (module docstring); None without an accelerometer or a command."""
    if data.accel is None:
        return None
    n = mixer.shape[0]
    use_motors = (data.motors is not None and data.motors.values.shape[1] == n
                  and data.motors.rate_hz >= 20.0)
    if use_motors:
        command, source = data.motors, data.motors_source
    elif data.thrust is not None:
        command, source = data.thrust, ("vehicle_thrust_setpoint" if data.kind == "ulog"
                                        else "thrust setpoint")
        if data.motors is not None:
            source += f" (motors logged at {data.motors.rate_hz:.0f} Hz only)"
    else:
        return None
    grid = build_grid(data, [data.accel, command])
    if grid is None:
        return None
    acc = sample(data.accel, grid.t, held=False)
    u = sample(command, grid.t, held=True)
    s = _lag(grid, u, tau)
    if use_motors:
        r1, r2_ = s.sum(axis=1), (s * s).sum(axis=1)
    else:
        r1 = np.abs(mixer[:, 0]).sum() * s[:, 0]
        r2_ = np.zeros_like(r1)
    vb = body_velocity(data, grid.t)
    vz = vb[:, 2] if vb is not None else np.zeros(grid.t.size)
    y = -acc[:, 2]
    cols = [_lowpass(grid, c, THRUST_CUTOFF_HZ) for c in (r1, r2_, vz, y)]
    idx, starts = _blocks(grid, block_s, trim_s=0.5)
    if starts.size < 1:
        return None
    x = np.column_stack([c[idx] for c in cols[:3]])
    yy = cols[3][idx]
    block_of = np.repeat(np.arange(starts.size), np.diff(np.append(starts, idx.size)))
    nb = starts.size
    # per-block normal equations (no constant: the accelerometer's z reads thrust itself)
    xtx = np.zeros((nb, 3, 3))
    xty = np.zeros((nb, 3))
    np.add.at(xtx, block_of, x[:, :, None] * x[:, None, :])
    np.add.at(xty, block_of, x * yy[:, None])

    def solve(weights, fixed_curve: bool, fixed_drag: bool):
        a = np.einsum("b,bij->ij", weights, xtx)
        r = np.einsum("b,bi->i", weights, xty)
        keep = [0] + ([] if fixed_curve else [1]) + ([] if fixed_drag else [2])
        theta = np.zeros(3)
        try:
            theta[keep] = np.linalg.solve(a[np.ix_(keep, keep)], r[keep])
        except np.linalg.LinAlgError:
            theta[:] = np.nan
        return theta

    curve_free = use_motors and np.std(r1[idx]) > 0.02 * n
    drag_free = vb is not None and np.std(vz[idx]) > 0.05
    rng = np.random.default_rng(seed)
    ones = np.ones(nb)
    theta = solve(ones, not curve_free, not drag_free)
    boots = np.array([solve(np.bincount(rng.integers(0, nb, nb), minlength=nb).astype(float),
                            not curve_free, not drag_free) for _ in range(BOOTSTRAP)])
    total = theta[0] + theta[1]
    total_b = boots[:, 0] + boots[:, 1]
    f = theta[1] / total if total else math.nan
    f_b = boots[:, 1] / total_b
    curve = Estimate(float(f), float(np.nanstd(f_b)), "") if curve_free else None
    fac = data.parameters.get("THR_MDL_FAC", 0.0)
    # a curve is taken only where the data demand one: sure to 0.1 and away from PX4's own
    # THR_MDL_FAC by more than 0.1 and 3 sigma (a spurious curve, extrapolated to full
    # command, moves F_max by several per cent)
    curve_ok = bool(curve is not None and curve.sigma < 0.1 and -0.1 <= f <= 1.1
                    and abs(f - fac) > max(0.1, 3.0 * curve.sigma))
    if curve_free and not curve_ok:  # refit with the curve fixed at PX4's own setting
        r_fixed = (1.0 - fac) * r1 + fac * r2_
        cols[0] = _lowpass(grid, r_fixed, THRUST_CUTOFF_HZ)
        return _refit_fixed(grid, cols, idx, block_of, nb, drag_free, gravity,
                            float(np.abs(mixer[:, 0]).sum()), source, curve, rng)
    pred = x @ theta
    res = yy - pred
    r2 = float(1.0 - np.var(res) / np.var(yy)) if np.var(yy) > 0 else 0.0
    dz = Estimate(float(theta[2]), float(np.nanstd(boots[:, 2])), "1/s")
    n_eff = float(np.abs(mixer[:, 0]).sum())
    hover = Estimate(gravity / (n_eff * total), float(np.nanstd(gravity / (n_eff * total_b))),
                     "")
    return ThrustFit(Estimate(float(total), float(np.nanstd(total_b)), "m/s^2 per rotor"),
                     curve, curve_ok, dz, bool(drag_free and dz.value > 0 and dz.relative < 0.3),
                     hover, r2, float(np.sqrt(np.mean(res ** 2))), source, idx.size * grid.h,
                     {"t": grid.t[idx], "measured": yy, "modelled": pred})


def _refit_fixed(grid, cols, idx, block_of, nb, drag_free, gravity, n_eff, source, curve,
                 rng) -> ThrustFit:
    x = np.column_stack([cols[0][idx], cols[2][idx]])
    yy = cols[3][idx]
    xtx = np.zeros((nb, 2, 2))
    xty = np.zeros((nb, 2))
    np.add.at(xtx, block_of, x[:, :, None] * x[:, None, :])
    np.add.at(xty, block_of, x * yy[:, None])
    keep = [0, 1] if drag_free else [0]

    def solve(w):
        a = np.einsum("b,bij->ij", w, xtx)[np.ix_(keep, keep)]
        r = np.einsum("b,bi->i", w, xty)[keep]
        th = np.zeros(2)
        th[keep] = np.linalg.solve(a, r)
        return th

    theta = solve(np.ones(nb))
    boots = np.array([solve(np.bincount(rng.integers(0, nb, nb), minlength=nb).astype(float))
                      for _ in range(BOOTSTRAP)])
    pred = x @ theta
    res = yy - pred
    r2 = float(1.0 - np.var(res) / np.var(yy)) if np.var(yy) > 0 else 0.0
    dz = Estimate(float(theta[1]), float(np.std(boots[:, 1])), "1/s")
    return ThrustFit(Estimate(float(theta[0]), float(np.std(boots[:, 0])), "m/s^2 per rotor"),
                     curve, False, dz, bool(drag_free and dz.value > 0 and dz.relative < 0.3),
                     Estimate(gravity / (n_eff * theta[0]),
                              float(np.std(gravity / (n_eff * boots[:, 0]))), ""),
                     r2, float(np.sqrt(np.mean(res ** 2))), source, idx.size * grid.h,
                     {"t": grid.t[idx], "measured": yy, "modelled": pred})


# -- drag -------------------------------------------------------------------------------------


@dataclass
class DragFit:
    """Horizontal linear drag over mass, body x and y [1/s]."""

    x_over_mass: Estimate
    y_over_mass: Estimate
    identified: tuple[bool, bool]
    speed_rms_m_s: tuple[float, float]
    samples_s: float


def fit_drag(data: IdentificationData, seed: int = 0) -> DragFit | None:
    """Linear drag over mass on body x and y (module docstring); None without an
    accelerometer, velocity and attitude."""
    if data.accel is None or data.velocity is None or data.attitude is None:
        return None
    grid = build_grid(data, [data.accel, data.velocity, data.attitude])
    if grid is None:
        return None
    acc = sample(data.accel, grid.t, held=False)
    vb = body_velocity(data, grid.t)
    idx, starts = _blocks(grid, DRAG_BLOCK_S, trim_s=0.5)
    if starts.size < 2:
        return None
    out, ok, rms = [], [], []
    rng = np.random.default_rng(seed)
    nb = starts.size
    for a in (0, 1):
        v = _lowpass(grid, vb[:, a], 2.0)[idx]
        y = _lowpass(grid, acc[:, a], 2.0)[idx]
        n = np.diff(np.append(starts, idx.size))
        v1, y1 = _block_sums(v, starts), _block_sums(y, starts)
        vv = _block_sums(v * v, starts) - v1 * v1 / n
        vy = _block_sums(v * y, starts) - v1 * y1 / n
        k = -vy.sum() / vv.sum() if vv.sum() > 0 else math.nan
        boots = []
        for _ in range(BOOTSTRAP):
            w = np.bincount(rng.integers(0, nb, nb), minlength=nb)
            boots.append(-(w @ vy) / (w @ vv) if w @ vv > 0 else math.nan)
        est = Estimate(float(k), float(np.nanstd(boots)), "1/s")
        speed = float(np.sqrt(vv.sum() / idx.size))
        out.append(est)
        rms.append(speed)
        ok.append(bool(speed >= 0.3 and est.value > 0 and est.relative < 0.3))
    return DragFit(out[0], out[1], (ok[0], ok[1]), (rms[0], rms[1]), idx.size * grid.h)
