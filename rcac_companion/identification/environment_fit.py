"""What predicting a real flight needs beyond the airframe: the delays, the gyro filter and the
estimator's error, as far as a log without ground truth shows them.

- **Gyro filter**: PX4's IMU_GYRO_CUTOFF (a parameter of the log; a second-order
  Butterworth, as :mod:`sim.sensors` models it).
- **Feedback lag**: how far the rates the controller used (vehicle_angular_velocity, or a
  recording's /samples/state rates) trail the raw gyro (sensor_combined, /samples/imu): the
  shift that best fits one to the other by least squares (0-50 ms, 0.5-ms steps). It holds
  the filter's own delay (a 2nd-order Butterworth at f_c delays low frequencies by
  sqrt(2) / (2 pi f_c): 5.6 ms at 40 Hz); what is left over is a pure delay.
- **Loop delay for the model** (``sensors.delay_s`` of :mod:`sim.environment`, which delays
  what the controller sees): that pure delay plus the command-to-rotor delay of the
  rotational fit (the model has no actuator delay of its own; a delay anywhere in the loop
  costs the same phase).
- **Estimator error**: a log has no truth, so only the EKF's own accuracy (vehicle_local_position
  eph, epv, evh, evv: its 1-sigma estimates) can be read; they are the filter's covariance,
  not its error, and say nothing of the error's correlation time. They decide between the
  named environments: a GPS-like accuracy (horizontal velocity sigma over 0.05 m/s) takes
  ``px4-gps`` (its correlation times and structure measured on PX4 SITL against SIH's
  truth), a motion-capture-like one ``default``.
- **Command delay** (companion -> PX4 setpoints): not in a ULog (no send times); kept from the
  chosen environment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rcac_companion.identification.data import IdentificationData
from rcac_companion.identification.fits import build_grid, sample

GPS_LIKE_VELOCITY_SIGMA = 0.05  # m/s: above it the estimate is GPS-like (px4-gps)


@dataclass
class EnvironmentFit:
    """Attributes:
        gyro_cutoff_hz: IMU_GYRO_CUTOFF, or None.
        feedback_lag_s: controller rates behind the raw gyro [s], or None.
        filter_delay_s: the gyro filter's low-frequency delay [s].
        loop_delay_s: the model's sensors.delay_s [s] (pure feedback delay + command delay).
        accuracy: the EKF's median eph, epv [m], evh, evv [m/s] in the air, or None.
        environment: the named environment the accuracy points to.
        notes: how sure, one line each.
    """

    gyro_cutoff_hz: float | None
    feedback_lag_s: float | None
    filter_delay_s: float
    loop_delay_s: float
    accuracy: dict[str, float] | None
    environment: str
    notes: list[str]

    def as_json(self) -> dict:
        return dict(self.__dict__)


def butterworth_delay_s(cutoff_hz: float | None) -> float:
    """Low-frequency group delay of a 2nd-order Butterworth low-pass [s]."""
    return math.sqrt(2.0) / (2.0 * math.pi * cutoff_hz) if cutoff_hz else 0.0


def feedback_lag(data: IdentificationData) -> float | None:
    """Shift [s] that best maps the raw gyro onto the controller's rates, or None."""
    if data.rates is None or data.gyro is None or data.gyro is data.rates:
        return None
    grid = build_grid(data, [data.gyro, data.rates], min_segment_s=2.0)
    if grid is None:
        return None
    raw = sample(data.gyro, grid.t, held=False)
    used_t = data.rates.t
    best, best_cost = None, math.inf
    for lag in np.arange(0.0, 0.0505, 0.0005):
        shifted = np.column_stack([np.interp(used_t - lag, grid.t, raw[:, i]) for i in range(3)])
        keep = (used_t - lag >= grid.t[0]) & (used_t <= grid.t[-1])
        if keep.sum() < 50:
            return None
        cost = float(np.mean((shifted[keep] - data.rates.values[keep]) ** 2))
        if cost < best_cost:
            best, best_cost = float(lag), cost
    return best


def fit_environment(data: IdentificationData, command_delay_s: float) -> EnvironmentFit:
    """The environment part of the fit (module docstring)."""
    notes = []
    cutoff = data.parameters.get("IMU_GYRO_CUTOFF")
    filt = butterworth_delay_s(cutoff)
    lag = feedback_lag(data)
    if lag is None:
        notes.append("feedback lag not measured (no raw gyro beside the controller's rates)")
        pure = 0.0
    else:
        pure = max(0.0, lag - filt)
        notes.append(f"controller rates {lag * 1e3:.1f} ms behind the raw gyro, "
                     f"{filt * 1e3:.1f} ms of it the {cutoff or 0:g}-Hz filter")
    loop = round(pure + command_delay_s, 3)
    accuracy = None
    env = "default"
    if data.accuracy is not None and data.accuracy.t.size:
        t = data.accuracy.t
        air = np.zeros(t.size, dtype=bool)
        for a, b in data.airborne:
            air |= (t >= a) & (t < b)
        if air.any():
            med = np.median(data.accuracy.values[air], axis=0)
            accuracy = {k: float(v) for k, v in zip(("eph_m", "epv_m", "evh_m_s", "evv_m_s"),
                                                     med)}
            env = "px4-gps" if accuracy["evh_m_s"] > GPS_LIKE_VELOCITY_SIGMA else "default"
            notes.append(f"the EKF's own accuracy (median in the air): eph {med[0]:.2f} m, "
                         f"epv {med[1]:.2f} m, evh {med[2]:.2f} m/s, evv {med[3]:.2f} m/s: "
                         f"{env} (a covariance, not a measured error; correlation times not "
                         "observable)")
    else:
        notes.append("no EKF accuracy fields: the estimator error is not observable; "
                     "default environment")
    notes.append("command delay (companion -> PX4): not observable in the log, the "
                 f"environment's {'6 ms' if env == 'px4-gps' else '0 ms'} kept")
    return EnvironmentFit(cutoff, lag, filt, loop, accuracy, env, notes)
