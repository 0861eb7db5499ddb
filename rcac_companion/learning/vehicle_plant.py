"""The vehicle that will fly, as the learning run sees it: actuators, drag and feedback delays.

The paper learns on an ideal rigid body: the law's thrust and torque act at once and it
measures the true state. :class:`LearningPlant` adds, for a vehicle profile with rotors, what
lies between the law and the rigid body on the real vehicle (in the same model as the target
plant, :mod:`sim.target_plant`):

- **actuators**: the wrench ``(T, tau)`` is split into rotor thrusts by the pseudo-inverse of
  the physical rotor effectiveness, each normalized by F_max and clipped to [0, 1]
  (saturation); the ESC's command follows the profile's **thrust curve** (``quadratic``: the
  speed ``max(w_max sqrt(u), w_min)``, F = k w^2; ``linear``: the command within
  [command_min, 1], F = T_max s); each rotor state follows its command with the **motor lag**,
  ``time_constant_up_s`` rising and ``time_constant_down_s`` falling. The rigid body gets the
  wrench of the rotor states, and the airframe's drag (linear and quadratic on the body-frame
  velocity, angular damping on the body rates; no wind).
- **feedback delays** of an environment (``--environment``, as ``validate`` has them): a
  first-order lag of time constant d on each measured signal, the ODE's stand-in for a pure
  delay d (equal phase to first order, ``-atan(w d)`` against ``-w d``): on the position and
  velocity ``d = delay + 0.5 / position_loop_hz``, on the Euler angles ``delay + 0.5 /
  attitude_loop_hz``, on the rates ``delay + 0.5 / rate_loop_hz`` plus the group delay of the
  gyro's Butterworth low-pass ``sqrt(2) / (2 pi f_c)``. The command delay of the environment
  shifts the reference: the law follows ``r(t - d_cmd)``.

Everything here is plain data for the compiled closed loop (:mod:`.learn`); the ideal
setup is ``LearningPlant`` absent, and then the closed loop is bit-identical to the paper's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rcac_companion.errors import RcacError
from sim.vehicle_profile import VehicleProfile

# Layout of the ``ext`` vector of the compiled closed loop (zeros: the ideal model).
EXT_ACTUATORS = 0     # 1: rotors with lag, thrust curve, saturation
EXT_ACT_START = 1     # index of the first rotor state in the closed-loop state
EXT_NROT = 2          # number of rotors
EXT_MODEL = 3         # 0 quadratic, 1 linear
EXT_KF = 4            # k [N/(rad/s)^2] or T_max [N]
EXT_SMIN, EXT_SMAX = 5, 6       # rotor-state limits (speed [rad/s] or command)
EXT_TUP, EXT_TDOWN = 7, 8       # motor lag up / down [s]
EXT_FMAX = 9          # F_max of one rotor [N]
EXT_DRAG_LIN = 10     # three: linear drag per body axis [N/(m/s)]
EXT_DRAG_QUAD = 13    # three: quadratic drag [N/(m/s)^2]
EXT_DRAG_ANG = 16     # three: angular damping [N m/(rad/s)]
EXT_DELAYS = 19       # 1: measured signals lagged
EXT_DELAY_START = 20  # index of the 12 delay states: position 3, velocity 3, angles 3, rates 3
EXT_D_POS, EXT_D_ATT, EXT_D_RATE = 21, 22, 23   # their time constants [s]
EXT_CMD_DELAY = 24    # reference delay [s]
EXT_PROJECT = 25      # 1: gains projected onto the PX4-feasible set (px4_ready)
EXT_SIZE = 26
DELAY_STATES = 12
RMAT_COLS = 7         # per rotor: pinv(effectiveness) row (4), x [m], y [m], direction


@dataclass(frozen=True)
class FeedbackDelays:
    """Lags standing for the feedback delays of an environment [s] (module docstring).

    Attributes:
        position_s: of the measured position and velocity.
        attitude_s: of the measured Euler angles.
        rate_s: of the measured rates.
        command_s: of the reference (setpoints reach the controller this much later).
        source: the environment's name.
    """

    position_s: float
    attitude_s: float
    rate_s: float
    command_s: float = 0.0
    source: str = ""

    def as_dict(self) -> dict:
        return {"position_s": self.position_s, "attitude_s": self.attitude_s,
                "rate_s": self.rate_s, "command_s": self.command_s, "environment": self.source}


def delays_of(environment, name: str = "") -> FeedbackDelays:
    """The lags of a :class:`sim.environment.TargetEnvironment` (module docstring)."""
    sens = environment.sensors
    d = sens.delay_s
    gyro = 0.0 if sens.gyro_cutoff_hz is None else math.sqrt(2.0) / (2.0 * math.pi *
                                                                    sens.gyro_cutoff_hz)
    return FeedbackDelays(position_s=d + 0.5 / environment.position_loop_hz,
                          attitude_s=d + 0.5 / environment.attitude_loop_hz,
                          rate_s=d + 0.5 / environment.rate_loop_hz + gyro,
                          command_s=environment.command_delay_s, source=name)


@dataclass(frozen=True)
class LearningPlant:
    """What the learning run adds to the rigid body of ``vehicle``.

    Attributes:
        vehicle: the profile (its rotors give the actuators).
        actuators: rotors with lag, thrust curve and saturation, and the airframe's drag.
        delays: feedback lags, or None for the true state.
        lumped: with actuators, the feedback lags added to the rotors' time constants (the
            rate lag: in a SISO loop a lag in the feedback and one in the forward path give
            the loop the same phase) instead of 12 lag states of their own: no stiffer
            states than the rotors', so 1.5-2x fewer steps; the command delay stays.
    """

    vehicle: VehicleProfile
    actuators: bool = True
    delays: FeedbackDelays | None = None
    lumped: bool = False

    def __post_init__(self) -> None:
        if self.actuators and self.vehicle.rotors is None:
            raise RcacError(f"vehicle {self.vehicle.name!r} has no actuator dynamics (no "
                            "[rotors] table: motor time constant, thrust curve, saturation); "
                            "learning on the vehicle needs them: give a profile with rotors "
                            "(x500, sih-quadx or your own from `rcac-companion identify`)")
        if self.delays is not None:
            for key in ("position_s", "attitude_s", "rate_s"):
                v = getattr(self.delays, key)
                if not (math.isfinite(v) and 1e-4 <= v <= 0.5):
                    raise RcacError(f"feedback lag {key} must be in [0.0001, 0.5] s, got {v!r}")

    @property
    def rotor_count(self) -> int:
        return self.vehicle.rotors.count if self.actuators else 0

    @property
    def lag_states(self) -> bool:
        return self.delays is not None and not (self.lumped and self.actuators)

    def extra_states(self) -> int:
        """States after the CT-RCAC blocks: rotors, then delays."""
        return self.rotor_count + (DELAY_STATES if self.lag_states else 0)

    def arrays(self, start: int) -> tuple[np.ndarray, np.ndarray]:
        """``(ext, rmat)`` for the compiled closed loop, extra states from index ``start``."""
        ext = np.zeros(EXT_SIZE)
        rmat = np.zeros((0, RMAT_COLS))
        v = self.vehicle
        if self.actuators:
            r = v.rotors
            ext[EXT_ACTUATORS] = 1.0
            ext[EXT_ACT_START] = start
            ext[EXT_NROT] = r.count
            linear = r.thrust_model == "linear"
            ext[EXT_MODEL] = 1.0 if linear else 0.0
            ext[EXT_KF] = r.thrust_max_n if linear else r.thrust_coefficient
            ext[EXT_SMIN], ext[EXT_SMAX] = r.state_limits
            ext[EXT_TUP], ext[EXT_TDOWN] = r.time_constant_up_s, r.time_constant_down_s
            if self.delays is not None and self.lumped:
                ext[EXT_TUP] += self.delays.rate_s
                ext[EXT_TDOWN] += self.delays.rate_s
            ext[EXT_FMAX] = r.max_thrust_per_rotor_n
            ext[EXT_DRAG_LIN:EXT_DRAG_LIN + 3] = v.drag.linear_n_per_m_s
            ext[EXT_DRAG_QUAD:EXT_DRAG_QUAD + 3] = v.drag.quadratic_n_per_m2_s2
            ext[EXT_DRAG_ANG:EXT_DRAG_ANG + 3] = v.drag.angular_nm_per_rad_s
            rmat = np.zeros((r.count, RMAT_COLS))
            rmat[:, 0:4] = np.linalg.pinv(r.effectiveness())
            rmat[:, 4:6] = np.array(r.positions_m, dtype=float)
            rmat[:, 6] = np.array(r.directions, dtype=float)
            # the moment ratio folded into the direction column: tau_z = sum dir c_m F
            rmat[:, 6] *= r.moment_ratio_m
        if self.lag_states:
            ext[EXT_DELAYS] = 1.0
            ext[EXT_DELAY_START] = start + self.rotor_count
            ext[EXT_D_POS] = self.delays.position_s
            ext[EXT_D_ATT] = self.delays.attitude_s
            ext[EXT_D_RATE] = self.delays.rate_s
        if self.delays is not None:
            ext[EXT_CMD_DELAY] = self.delays.command_s
        return ext, np.ascontiguousarray(rmat)

    def initial_extra(self, euler0: tuple[float, float, float]) -> np.ndarray:
        """Rotors at the hover state, delay states at the (resting) start: position and
        velocity 0, the start's Euler angles [rad], rates 0."""
        out = np.zeros(self.extra_states())
        if self.actuators:
            r = self.vehicle.rotors
            out[:r.count] = r.state_for_thrust(self.vehicle.hover_thrust_n / r.count)
        if self.lag_states:
            o = self.rotor_count
            out[o + 6:o + 9] = euler0
        return out

    def as_dict(self) -> dict:
        """Plain data for the gains file's provenance."""
        d: dict = {"actuators": self.actuators}
        if self.actuators:
            r = self.vehicle.rotors
            d |= {"thrust_model": r.thrust_model, "time_constant_up_s": r.time_constant_up_s,
                  "time_constant_down_s": r.time_constant_down_s,
                  "max_thrust_per_rotor_n": r.max_thrust_per_rotor_n, "rotors": r.count}
        if self.delays is not None:
            d["feedback_lags"] = self.delays.as_dict() | {"lumped_into_rotor_lag":
                                                          self.lumped and self.actuators}
        return d


PX4_TILT_MAX_DEG = 45.0
"""PX4's MPC_TILTMAX_AIR default [deg]: the tilt PX4's position controller allows."""


def with_vehicle_limits(hyperparameters, vehicle: VehicleProfile, max_tilt_deg: float | None
                        = PX4_TILT_MAX_DEG):
    """The hyperparameters with the law's unset limits taken from the vehicle: the thrust at
    the rotors' saturation (all at full command) and PX4's tilt limit (the law flown on PX4
    has both; learning without them asked the ideal model for thrust and tilt the vehicle
    cannot give). Limits the hyperparameters set are kept."""
    import dataclasses

    c = hyperparameters.controller
    changes = {}
    if c.max_thrust_n is None and vehicle.rotors is not None:
        changes["max_thrust_n"] = float(vehicle.max_thrust_n)
    if c.max_tilt_deg is None and max_tilt_deg is not None:
        changes["max_tilt_deg"] = float(max_tilt_deg)
    if not changes:
        return hyperparameters
    return dataclasses.replace(hyperparameters, controller=dataclasses.replace(c, **changes))
