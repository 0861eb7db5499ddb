"""What the flight controller sees: delayed, noisy state and a low-passed gyro.

Every measurement is the true state ``delay_s`` ago plus white Gaussian noise drawn from a
seeded generator: position and velocity (NED), attitude (a small random rotation, body
axes) and body rates. The gyro then passes a second-order Butterworth low-pass
(``scipy.signal.butter``) run at the rate-loop rate, as PX4's IMU_GYRO_CUTOFF does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.signal
from numba import njit

# columns of the per-tick noise table
N_POS, N_VEL, N_ATT, N_GYRO = 0, 3, 6, 9
N_SIZE = 12


@dataclass(frozen=True)
class SensorProfile:
    """Noise per sample (standard deviations), feedback delay and gyro filter.

    Attributes:
        position_noise_m, velocity_noise_m_s: of the position/velocity estimate.
        attitude_noise_rad: per body axis, of the attitude estimate.
        gyro_noise_rad_s: per axis, of each gyro sample (vibration included).
        gyro_cutoff_hz: second-order low-pass on the gyro, or None.
        delay_s: transport delay of all feedback [s].
    """

    position_noise_m: float = 0.02
    velocity_noise_m_s: float = 0.02
    attitude_noise_rad: float = 0.002
    gyro_noise_rad_s: float = 0.005
    gyro_cutoff_hz: float | None = 30.0
    delay_s: float = 0.010

    def __post_init__(self) -> None:
        for name in ("position_noise_m", "velocity_noise_m_s", "attitude_noise_rad",
                     "gyro_noise_rad_s", "delay_s"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"sensors: {name} must be >= 0, got {getattr(self, name)}")
        if self.gyro_cutoff_hz is not None and not self.gyro_cutoff_hz > 0.0:
            raise ValueError(f"sensors: gyro_cutoff_hz must be positive, got {self.gyro_cutoff_hz}")

    def noise_table(self, ticks: int, rng: np.random.Generator) -> np.ndarray:
        """(ticks, 12) noise samples: position, velocity, attitude, gyro (3 each)."""
        sig = np.repeat([self.position_noise_m, self.velocity_noise_m_s,
                         self.attitude_noise_rad, self.gyro_noise_rad_s], 3)
        return rng.standard_normal((ticks, N_SIZE)) * sig

    def gyro_filter(self, rate_hz: float) -> np.ndarray:
        """Biquad coefficients ``[b0, b1, b2, a1, a2]`` of the gyro low-pass at ``rate_hz``
        (a pass-through if there is no filter or the cutoff is at or above Nyquist)."""
        if self.gyro_cutoff_hz is None or self.gyro_cutoff_hz >= 0.5 * rate_hz:
            return np.array([1.0, 0.0, 0.0, 0.0, 0.0])
        sos = scipy.signal.butter(2, self.gyro_cutoff_hz, fs=rate_hz, output="sos")[0]
        return np.array([sos[0], sos[1], sos[2], sos[4], sos[5]])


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
