"""What the flight controller sees: delayed, noisy state and a low-passed gyro.

Every measurement is the true state ``delay_s`` ago plus noise drawn from a seeded
generator: white Gaussian noise on position and velocity (NED), attitude (a small random
rotation, body axes) and body rates; on position and velocity optionally also an
**estimator error** (:class:`EstimatorError`): what an EKF fusing GPS gets wrong, slowly: a
smooth velocity error (second- plus first-order Gauss-Markov) and a position error that
follows it through a lag, plus a smooth residual, per NED axis (calibrated on real PX4's
estimate-minus-truth: :data:`sim.environment.ENVIRONMENTS`). The gyro then passes a second-order
Butterworth low-pass (``scipy.signal.butter``) run at the rate-loop rate, as PX4's
IMU_GYRO_CUTOFF does.

A Gauss-Markov process of standard deviation sigma and correlation time tau, sampled every
dt: ``g[k+1] = a g[k] + sigma sqrt(1 - a^2) e[k]``, ``a = exp(-dt / tau)``, started in its
stationary distribution; its autocorrelation is ``sigma^2 exp(-|lag| / tau)``, its spectrum
flat below ``1 / (2 pi tau)`` and falling 20 dB per decade above.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sim.aot import njit

# columns of the per-tick noise table
N_POS, N_VEL, N_ATT, N_GYRO = 0, 3, 6, 9
N_SIZE = 12


@dataclass(frozen=True)
class AxisEstimatorError:
    """The estimate's error on one NED axis: velocity error, and a position error that
    follows it.

    velocity error ``e_v = SOGM(velocity) + GM1(velocity_fast)``; position error
    ``T de_p/dt = -e_p + g T e_v`` plus an independent ``SOGM(position_residual)``, with
    ``T = position_lag_s`` and ``g = position_gain``. SOGM(sigma, tau): white noise through
    two equal first-order lags of time constant tau, scaled to standard deviation sigma
    (autocorrelation ``sigma^2 (1 + |l|/tau) exp(-|l|/tau)``: smooth, as an EKF's error is);
    GM1(sigma, tau): one lag (see the module docstring). Each pair is (sigma, tau) in SI
    units (m/s or m, and s).
    """

    velocity: tuple[float, float] = (0.0, 1.0)
    velocity_fast: tuple[float, float] = (0.0, 1.0)
    position_lag_s: float = 1.0
    position_gain: float = 0.0
    position_residual: tuple[float, float] = (0.0, 1.0)

    def __post_init__(self) -> None:
        for name in ("velocity", "velocity_fast", "position_residual"):
            sigma, tau = getattr(self, name)
            if not (math.isfinite(sigma) and sigma >= 0.0 and math.isfinite(tau) and tau > 0.0):
                raise ValueError(f"estimator error: {name} needs (sigma >= 0, tau > 0), got "
                                 f"{getattr(self, name)}")
        if not (self.position_lag_s > 0.0 and math.isfinite(self.position_gain)):
            raise ValueError("estimator error: position_lag_s must be positive and "
                             "position_gain finite")

    @property
    def active(self) -> bool:
        return bool(self.velocity[0] or self.velocity_fast[0] or self.position_residual[0])


@dataclass(frozen=True)
class EstimatorError:
    """Slow errors of the position and velocity estimate, per NED axis (none by default).

    Attributes:
        axes: the model of x (north), y (east), z (down).
        source: where the numbers come from.
    """

    axes: tuple[AxisEstimatorError, AxisEstimatorError, AxisEstimatorError] = (
        AxisEstimatorError(), AxisEstimatorError(), AxisEstimatorError())
    source: str = ""

    def __post_init__(self) -> None:
        if len(self.axes) != 3:
            raise ValueError("estimator error: one model per axis x, y, z")

    @property
    def active(self) -> bool:
        return any(a.active for a in self.axes)


@dataclass(frozen=True)
class SensorProfile:
    """Noise per sample (standard deviations), feedback delay and gyro filter.

    Attributes:
        position_noise_m, velocity_noise_m_s: of the position/velocity estimate.
        attitude_noise_rad: per body axis, of the attitude estimate.
        gyro_noise_rad_s: per axis, of each gyro sample (vibration included).
        accel_noise_m_s2: per axis, of each accelerometer sample [m/s^2] (vibration
            included); the controller does not use the accelerometer, so this changes only
            what the simulated vehicle reports (HIGHRES_IMU, its tick record), never a flight.
        gyro_cutoff_hz: second-order low-pass on the gyro, or None.
        delay_s: transport delay of all feedback [s].
        estimator: slow errors of the position and velocity estimate (none by default).
    """

    position_noise_m: float = 0.02
    velocity_noise_m_s: float = 0.02
    attitude_noise_rad: float = 0.002
    gyro_noise_rad_s: float = 0.005
    accel_noise_m_s2: float = 0.05
    gyro_cutoff_hz: float | None = 30.0
    delay_s: float = 0.010
    estimator: EstimatorError = field(default_factory=EstimatorError)

    def __post_init__(self) -> None:
        for name in ("position_noise_m", "velocity_noise_m_s", "attitude_noise_rad",
                     "gyro_noise_rad_s", "accel_noise_m_s2", "delay_s"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"sensors: {name} must be >= 0, got {getattr(self, name)}")
        if self.gyro_cutoff_hz is not None and not self.gyro_cutoff_hz > 0.0:
            raise ValueError(f"sensors: gyro_cutoff_hz must be positive, got {self.gyro_cutoff_hz}")

    def noise_table(self, ticks: int, rng: np.random.Generator,
                    rate_hz: float = 500.0) -> np.ndarray:
        """(ticks, 12) noise samples, one row per controller tick at ``rate_hz``: position,
        velocity, attitude, gyro (3 each), the estimator's error included."""
        return SensorNoise(self, rate_hz, rng).next(ticks)

    def gyro_filter(self, rate_hz: float) -> np.ndarray:
        """Biquad coefficients ``[b0, b1, b2, a1, a2]`` of the gyro low-pass at ``rate_hz``
        (a pass-through if there is no filter or the cutoff is at or above Nyquist)."""
        import scipy.signal  # here: the install compiles this module's kernels without scipy

        if self.gyro_cutoff_hz is None or self.gyro_cutoff_hz >= 0.5 * rate_hz:
            return np.array([1.0, 0.0, 0.0, 0.0, 0.0])
        sos = scipy.signal.butter(2, self.gyro_cutoff_hz, fs=rate_hz, output="sos")[0]
        return np.array([sos[0], sos[1], sos[2], sos[4], sos[5]])


class SensorNoise:
    """The noise of :meth:`SensorProfile.noise_table` drawn block by block for a flight of
    unknown length: the estimator error's filters keep their state between blocks (and start
    stationary, after a burn-in of ten of their slowest time constants). The white part is
    drawn first in each block, so without an estimator error the draws are those of a single
    table."""

    def __init__(self, profile: SensorProfile, rate_hz: float, rng: np.random.Generator):
        self.profile, self.rng, self.dt = profile, rng, 1.0 / rate_hz
        self.sigma = np.repeat([profile.position_noise_m, profile.velocity_noise_m_s,
                                profile.attitude_noise_rad, profile.gyro_noise_rad_s], 3)
        est = profile.estimator
        self.axes = [_AxisErrorFilter(a, self.dt) for a in est.axes] if est.active else None
        if self.axes is not None:
            slowest = max(max(a.velocity[1], a.velocity_fast[1], a.position_lag_s,
                              a.position_residual[1]) for a in est.axes)
            self._draw(int(10.0 * slowest / self.dt) + 10)  # burn-in: start stationary

    def _draw(self, ticks: int) -> np.ndarray:
        """(ticks, 6) position and velocity errors (x, y, z; vx, vy, vz)."""
        out = np.zeros((ticks, 6))
        for i, f in enumerate(self.axes):
            out[:, i], out[:, 3 + i] = f.next(self.rng, ticks)
        return out

    def next(self, ticks: int) -> np.ndarray:
        table = self.rng.standard_normal((ticks, N_SIZE)) * self.sigma
        if self.axes is not None:
            table[:, N_POS:N_VEL + 3] += self._draw(ticks)
        return table


class _AxisErrorFilter:
    """The filters of one :class:`AxisEstimatorError`, with their state."""

    def __init__(self, model: AxisEstimatorError, dt: float) -> None:
        self.m = model
        self.sogm_v = _Sogm(*model.velocity, dt)
        self.sogm_p = _Sogm(*model.position_residual, dt)
        sigma, tau = model.velocity_fast
        self.a_fast = math.exp(-dt / tau)
        self.b_fast = sigma * math.sqrt(1.0 - self.a_fast ** 2)
        self.z_fast = np.zeros(1)
        self.a_lag = math.exp(-dt / model.position_lag_s)
        self.b_lag = model.position_gain * model.position_lag_s * (1.0 - self.a_lag)
        self.z_lag = np.zeros(1)

    def next(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        import scipy.signal

        ev = self.sogm_v.next(rng, n)
        if self.b_fast:
            fast, self.z_fast = scipy.signal.lfilter([self.b_fast], [1.0, -self.a_fast],
                                                     rng.standard_normal(n), zi=self.z_fast)
            ev = ev + fast
        ep, self.z_lag = scipy.signal.lfilter([self.b_lag], [1.0, -self.a_lag], ev,
                                              zi=self.z_lag)
        return ep + self.sogm_p.next(rng, n), ev


class _Sogm:
    """A second-order Gauss-Markov process of standard deviation sigma: unit white noise
    through ``(1 - a)^2 / (1 - a z^-1)^2`` (a = exp(-dt / tau)), whose stationary variance
    is ``(1 - a)^4 (1 + a^2) / (1 - a^2)^3``, scaled to sigma."""

    def __init__(self, sigma: float, tau: float, dt: float) -> None:
        a = math.exp(-dt / tau)
        var = (1.0 - a) ** 4 * (1.0 + a * a) / (1.0 - a * a) ** 3
        self.sigma = sigma
        self.b = [sigma * (1.0 - a) ** 2 / math.sqrt(var)]
        self.den = [1.0, -2.0 * a, a * a]
        self.z = np.zeros(2)

    def next(self, rng: np.random.Generator, n: int) -> np.ndarray:
        import scipy.signal

        if not self.sigma:
            return np.zeros(n)
        y, self.z = scipy.signal.lfilter(self.b, self.den, rng.standard_normal(n), zi=self.z)
        return y


@njit(cache=True, inline="always")
def biquad(coef, state, i, x):
    """One sample of a biquad (transposed direct form II); ``state[i, 0:2]`` is its memory."""
    y = coef[0] * x + state[i, 0]
    state[i, 0] = coef[1] * x - coef[3] * y + state[i, 1]
    state[i, 1] = coef[2] * x - coef[4] * y
    return y


@njit(cache=True, inline="always")
def perturb_quaternion(qw, qx, qy, qz, ax, ay, az):
    """q (x) exp(a / 2): q rotated by the small body-axis rotation vector a [rad]."""
    angle = math.sqrt(ax * ax + ay * ay + az * az)
    if angle < 1e-12:
        return qw, qx, qy, qz
    s = math.sin(0.5 * angle) / angle
    dw, dx, dy, dz = math.cos(0.5 * angle), ax * s, ay * s, az * s
    return (
        qw * dw - qx * dx - qy * dy - qz * dz,
        qw * dx + qx * dw + qy * dz - qz * dy,
        qw * dy - qx * dz + qy * dw + qz * dx,
        qw * dz + qx * dy - qy * dx + qz * dw,
    )
