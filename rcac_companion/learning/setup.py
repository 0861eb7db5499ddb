"""The learning run's setup apart from the law: where it starts and what the RCAC applies.

These are readings of the paper's simulation that its text leaves open (docs/reproduction.md
tests each against its gain table). The defaults are this project's run: start at rest and
level at the origin, the mission's constant yaw reference, the exact minimizer of J.

- ``initial_euler_deg``: the model's initial 3-2-1 attitude [roll, pitch, yaw] [deg] (the
  vehicle still at rest at the origin). A yaw different from the reference, or a tilt, gives
  the inner loops a transient of their own while the outer gains are still zero.
- ``yaw_step_deg``, ``yaw_step_s``: a yaw reference of its own, the mission's yaw plus a step
  of ``yaw_step_deg`` [deg] from ``yaw_step_s`` [s] on.
- ``minimizer``: ``"exact"``, the gains are the minimizer theta* = -A^-1 beta of the paper's
  stated cost; ``"printed"``, the paper's printed Proposition 1 taken literally: theta = P b
  with b' = 2 Phi_f' R_z (z - u_f), which is -2x the exact expression.
- ``performance``: the RCAC's performance variable, ``"y-r"`` (the paper's z = y - r) or
  ``"r-y"`` (the loops' tracking error e = r - y used as z, as an implementation might).
  With positive G_f, "exact" with "r-y" and "printed" with "y-r" are positive feedback
  and diverge. "printed" with "r-y" is a different, stable law. For slowly varying gains
  (u_f ~ Phi_f theta), with P = A^-1 and z = y - r, the exact minimizer moves as
  theta' = -P Phi_f' R_z z (it integrates as long as z correlates with Phi_f), the printed
  one with z = r - y as theta' = -P Phi_f' R_z (2 z + 3 Phi_f theta): a leak towards the
  least-squares fit Phi_f theta ~ -2 z / 3, so its gains settle where the data put them
  (docs/reproduction.md).

In a hyperparameter file they are the optional table ``[setup]`` (see
:mod:`rcac_companion.learning.hyperparameters`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rcac_companion.learning.controller import (
    OPT_GAIN_SCALE,
    OPT_YAW_STEP,
    OPT_YAW_STEP_T,
    OPT_Z_SIGN,
)
from sim.rotations import euler321_to_quat

MAX_INITIAL_TILT_DEG = 80.0
"""Largest initial roll or pitch accepted [deg]: 3-2-1 angles are singular at 90 deg."""
MINIMIZERS = {"exact": 1.0, "printed": -2.0}
"""Gains applied per unit of -A^-1 beta (module docstring)."""
PERFORMANCES = {"y-r": 1.0, "r-y": -1.0}
"""Sign of the RCAC's performance variable relative to y - r."""


@dataclass(frozen=True)
class LearningSetup:
    """Start and RCAC reading of a learning run (module docstring).

    Attributes:
        initial_euler_deg: initial roll, pitch, yaw [deg], body FRD relative to NED.
        yaw_step_deg: yaw reference step [deg] added to the mission's yaw ...
        yaw_step_s: ... from this time [s] on.
        minimizer: ``"exact"`` or ``"printed"`` (:data:`MINIMIZERS`).
        performance: ``"y-r"`` or ``"r-y"`` (:data:`PERFORMANCES`).
    """

    initial_euler_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw_step_deg: float = 0.0
    yaw_step_s: float = 0.0
    minimizer: str = "exact"
    performance: str = "y-r"

    def __post_init__(self) -> None:
        angles = self.initial_euler_deg
        if len(angles) != 3 or not all(math.isfinite(a) for a in angles):
            raise ValueError(f"initial_euler_deg needs three finite angles, got {list(angles)}")
        if max(abs(angles[0]), abs(angles[1])) > MAX_INITIAL_TILT_DEG:
            raise ValueError(f"initial_euler_deg: roll and pitch must be within "
                             f"+-{MAX_INITIAL_TILT_DEG:g} deg, got {list(angles)}")
        if not abs(angles[2]) <= 180.0:
            raise ValueError(f"initial_euler_deg: yaw must be within +-180 deg, got {angles[2]}")
        if not (math.isfinite(self.yaw_step_deg) and abs(self.yaw_step_deg) <= 180.0):
            raise ValueError(f"yaw_step_deg must be within +-180 deg, got {self.yaw_step_deg}")
        if not (math.isfinite(self.yaw_step_s) and self.yaw_step_s >= 0.0):
            raise ValueError(f"yaw_step_s must be a time >= 0 s, got {self.yaw_step_s}")
        if self.minimizer not in MINIMIZERS:
            raise ValueError(f"unknown minimizer {self.minimizer!r}; choices: "
                             f"{', '.join(MINIMIZERS)}")
        if self.performance not in PERFORMANCES:
            raise ValueError(f"unknown performance {self.performance!r}; choices: "
                             f"{', '.join(PERFORMANCES)}")

    @property
    def is_default(self) -> bool:
        return self == LearningSetup()

    def initial_quaternion(self) -> np.ndarray:
        """Unit quaternion (scalar first, body -> NED) of ``initial_euler_deg``."""
        return np.array(euler321_to_quat(*(math.radians(a) for a in self.initial_euler_deg)))

    def apply(self, opts: np.ndarray) -> np.ndarray:
        """A copy of a controller option vector with this setup's entries filled in."""
        out = opts.copy()
        out[OPT_YAW_STEP] = math.radians(self.yaw_step_deg)
        out[OPT_YAW_STEP_T] = self.yaw_step_s
        out[OPT_GAIN_SCALE] = MINIMIZERS[self.minimizer]
        out[OPT_Z_SIGN] = PERFORMANCES[self.performance]
        return out

    def as_dict(self) -> dict:
        """Plain data for a gains file's provenance."""
        return {
            "initial_euler_deg": list(self.initial_euler_deg),
            "yaw_step_deg": self.yaw_step_deg,
            "yaw_step_s": self.yaw_step_s,
            "minimizer": self.minimizer,
            "performance": self.performance,
        }
