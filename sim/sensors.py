"""What the flight controller sees: delayed, noisy state and a low-passed gyro.

Every measurement is the true state ``delay_s`` ago plus noise drawn from a seeded
generator: white Gaussian noise on position and velocity (NED), attitude (a small random
rotation, body axes) and body rates; on position and velocity optionally also an
**estimator error** (:class:`EstimatorError`): what an EKF fusing GPS gets wrong, slowly, as
first-order Gauss-Markov processes (coloured noise of a given standard deviation and
correlation time, per horizontal and vertical axis). The gyro then passes a second-order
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
import scipy.signal
from numba import njit

# columns of the per-tick noise table
N_POS, N_VEL, N_ATT, N_GYRO = 0, 3, 6, 9
N_SIZE = 12


@dataclass(frozen=True)
class EstimatorError:
    """Slow errors of the position and velocity estimate (first-order Gauss-Markov, per
    axis; horizontal x and y alike, vertical z its own).

    Attributes:
        position_sigma_m: (horizontal, vertical) standard deviation [m].
        position_tau_s: (horizontal, vertical) correlation time [s].
        velocity_sigma_m_s: (horizontal, vertical) standard deviation [m/s].
        velocity_tau_s: (horizontal, vertical) correlation time [s].
        source: where the numbers come from.
    """

    position_sigma_m: tuple[float, float] = (0.0, 0.0)
    position_tau_s: tuple[float, float] = (1.0, 1.0)
    velocity_sigma_m_s: tuple[float, float] = (0.0, 0.0)
    velocity_tau_s: tuple[float, float] = (1.0, 1.0)
    source: str = ""

    def __post_init__(self) -> None:
        for name in ("position_sigma_m", "velocity_sigma_m_s"):
            v = getattr(self, name)
            if len(v) != 2 or not all(math.isfinite(x) and x >= 0.0 for x in v):
                raise ValueError(f"estimator error: {name} needs two values >= 0, got {v}")
        for name in ("position_tau_s", "velocity_tau_s"):
            v = getattr(self, name)
            if len(v) != 2 or not all(math.isfinite(x) and x > 0.0 for x in v):
                raise ValueError(f"estimator error: {name} needs two values > 0, got {v}")

    @property
    def active(self) -> bool:
        return any(self.position_sigma_m) or any(self.velocity_sigma_m_s)

    def columns(self) -> tuple[np.ndarray, np.ndarray]:
        """(sigma, tau) per noise-table column N_POS..N_VEL+2 (x, y, z; vx, vy, vz)."""
        ph, pv = self.position_sigma_m
        vh, vv = self.velocity_sigma_m_s
        th, tv = self.position_tau_s
        uh, uv = self.velocity_tau_s
        return (np.array([ph, ph, pv, vh, vh, vv]), np.array([th, th, tv, uh, uh, uv]))


@dataclass(frozen=True)
class SensorProfile:
    """Noise per sample (standard deviations), feedback delay and gyro filter.

    Attributes:
        position_noise_m, velocity_noise_m_s: of the position/velocity estimate.
        attitude_noise_rad: per body axis, of the attitude estimate.
        gyro_noise_rad_s: per axis, of each gyro sample (vibration included).
        gyro_cutoff_hz: second-order low-pass on the gyro, or None.
        delay_s: transport delay of all feedback [s].
        estimator: slow errors of the position and velocity estimate (none by default).
    """

    position_noise_m: float = 0.02
    velocity_noise_m_s: float = 0.02
    attitude_noise_rad: float = 0.002
    gyro_noise_rad_s: float = 0.005
    gyro_cutoff_hz: float | None = 30.0
    delay_s: float = 0.010
    estimator: EstimatorError = field(default_factory=EstimatorError)

    def __post_init__(self) -> None:
        for name in ("position_noise_m", "velocity_noise_m_s", "attitude_noise_rad",
                     "gyro_noise_rad_s", "delay_s"):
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
        if self.gyro_cutoff_hz is None or self.gyro_cutoff_hz >= 0.5 * rate_hz:
            return np.array([1.0, 0.0, 0.0, 0.0, 0.0])
        sos = scipy.signal.butter(2, self.gyro_cutoff_hz, fs=rate_hz, output="sos")[0]
        return np.array([sos[0], sos[1], sos[2], sos[4], sos[5]])


class SensorNoise:
    """The noise of :meth:`SensorProfile.noise_table` drawn block by block for a flight of
    unknown length: the estimator error's state carries over between blocks. The white part
    is drawn first in each block, so without an estimator error the draws are those of a
    single table."""

    def __init__(self, profile: SensorProfile, rate_hz: float, rng: np.random.Generator):
        self.profile, self.rng = profile, rng
        self.sigma = np.repeat([profile.position_noise_m, profile.velocity_noise_m_s,
                                profile.attitude_noise_rad, profile.gyro_noise_rad_s], 3)
        est = profile.estimator
        self.gm = None
        if est.active:
            sig, tau = est.columns()
            self.gm_sigma = sig
            self.a = np.exp(-1.0 / (rate_hz * tau))
            self.gm = sig * rng.standard_normal(6)  # stationary start

    def next(self, ticks: int) -> np.ndarray:
        table = self.rng.standard_normal((ticks, N_SIZE)) * self.sigma
        if self.gm is not None:
            e = self.rng.standard_normal((ticks, 6)) * (self.gm_sigma
                                                         * np.sqrt(1.0 - self.a ** 2))
            out = np.empty((ticks, 6))
            for j in range(6):  # g[k] = a g[k-1] + e[k], one recursion per column
                out[:, j], zf = scipy.signal.lfilter([1.0], [1.0, -self.a[j]], e[:, j],
                                                     zi=[self.a[j] * self.gm[j]])
            self.gm = out[-1].copy()
            table[:, N_POS:N_VEL + 3] += out
        return table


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
