"""The target environment: physics and control rates, sensors, wind.

Control runs in discrete time at rates that divide the physics rate: the rate loop every
``physics_hz / rate_loop_hz`` physics steps, the attitude and position loops every so many
rate-loop ticks. Defaults: 1 kHz physics, 500 Hz rate loop, 250 Hz attitude loop (the
paper's Pixhawk 6C ran at 250 Hz), 100 Hz position loop. (PX4's rate loop runs at the gyro
rate, 400 Hz by default; 400 does not divide 1000, so 500 Hz is the nearest rate here.)
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sim.sensors import AxisEstimatorError, EstimatorError, SensorProfile
from sim.wind import WindProfile


@dataclass(frozen=True)
class TargetEnvironment:
    """Attributes:
        physics_hz: physics (RK4) rate [Hz].
        rate_loop_hz, attitude_loop_hz, position_loop_hz: controller rates [Hz].
        sensors: what the controller sees.
        wind: wind and gusts.
        command_delay_s: setpoints reach the controller this much later [s] (real PX4 SITL
            took about 60 ms from the companion's send to trajectory_setpoint).
    """

    physics_hz: float = 1000.0
    rate_loop_hz: float = 500.0
    attitude_loop_hz: float = 250.0
    position_loop_hz: float = 100.0
    sensors: SensorProfile = field(default_factory=SensorProfile)
    wind: WindProfile = field(default_factory=WindProfile)
    command_delay_s: float = 0.0

    def __post_init__(self) -> None:
        if not (self.command_delay_s >= 0.0 and self.command_delay_s < 10.0):
            raise ValueError(f"command_delay_s must be in [0, 10) s, got {self.command_delay_s}")
        pairs = ((self.physics_hz, self.rate_loop_hz, "rate_loop_hz", "physics_hz"),
                 (self.rate_loop_hz, self.attitude_loop_hz, "attitude_loop_hz", "rate_loop_hz"),
                 (self.rate_loop_hz, self.position_loop_hz, "position_loop_hz", "rate_loop_hz"))
        for fast, slow, name, base in pairs:
            if not (slow > 0 and fast >= slow and abs(fast / slow - round(fast / slow)) < 1e-9):
                raise ValueError(f"{name} ({slow:g} Hz) must divide {base} ({fast:g} Hz)")

    @property
    def rate_every(self) -> int:
        """Physics steps per rate-loop tick."""
        return round(self.physics_hz / self.rate_loop_hz)

    @property
    def attitude_every(self) -> int:
        """Rate-loop ticks per attitude-loop tick."""
        return round(self.rate_loop_hz / self.attitude_loop_hz)

    @property
    def position_every(self) -> int:
        """Rate-loop ticks per position-loop tick."""
        return round(self.rate_loop_hz / self.position_loop_hz)

    @property
    def delay_steps(self) -> int:
        """Feedback delay in physics steps."""
        return round(self.sensors.delay_s * self.physics_hz)


PX4_GPS_ESTIMATOR = EstimatorError(
    axes=(
        AxisEstimatorError(velocity=(0.151, 2.37), velocity_fast=(0.043, 1.40),
                           position_lag_s=1.60, position_gain=0.53,
                           position_residual=(0.035, 0.71)),
        AxisEstimatorError(velocity=(0.321, 1.86), velocity_fast=(0.062, 0.69),
                           position_lag_s=1.52, position_gain=0.51,
                           position_residual=(0.037, 0.60)),
        AxisEstimatorError(velocity=(0.184, 3.71), velocity_fast=(0.091, 2.20),
                           position_lag_s=20.4, position_gain=0.61,
                           position_residual=(0.467, 5.63)),
    ),
    source="PX4 v1.15.2 SITL (SIH quadrotor, simulated GPS): vehicle_local_position minus "
    "SIH's ground truth at 125 Hz, all eight flights of ../shared/data/px4-sitl/flights "
    "(about 11 min airborne; two independent noise realizations: sigma uncertain by about "
    "30 %), fitted per axis to the model's structure function (docs/prediction.md)")
"""PX4's EKF fusing a (simulated) GPS, as measured on real PX4 SITL: errors of 0.09-0.23 m
horizontally and 0.6-1.1 m vertically, correlated over seconds, velocity errors of 0.11-0.34
m/s. North and east differ because SIH's accelerometer noise does (0.5 and 1.7 m/s^2)."""

ENVIRONMENTS: dict[str, TargetEnvironment] = {
    "default": TargetEnvironment(),
    "px4-gps": TargetEnvironment(
        sensors=SensorProfile(estimator=PX4_GPS_ESTIMATOR, gyro_cutoff_hz=40.0, delay_s=0.005),
        command_delay_s=0.006),
}
"""Named environments (``--environment NAME``): ``default``, the estimate as a measurement
with white noise (a motion-capture-like estimate); ``px4-gps``, PX4's EKF with GPS as
measured on real PX4 SITL (its estimator error, PX4's default 40 Hz gyro filter, 5 ms of
feedback delay, which with that filter puts the rates 10-11 ms and the attitude 5 ms behind
the truth, as measured: 10-12 ms and 6-16 ms; 6 ms command delivery, half the 13 ms round
trip seen on the recorded link)."""
