"""The target environment: physics and control rates, sensors, wind.

Control runs in discrete time at rates that divide the physics rate: the rate loop every
``physics_hz / rate_loop_hz`` physics steps, the attitude and position loops every so many
rate-loop ticks. Defaults: 1 kHz physics, 500 Hz rate loop, 250 Hz attitude loop (the
paper's Pixhawk 6C ran at 250 Hz), 100 Hz position loop. (PX4's rate loop runs at the gyro
rate, 400 Hz by default; 400 does not divide 1000, so 500 Hz is the nearest rate here.)
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sim.sensors import SensorProfile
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


ENVIRONMENTS: dict[str, TargetEnvironment] = {"default": TargetEnvironment()}
"""Named environments (``--environment NAME``)."""
