"""What a vehicle is: a multirotor profile as plain data (rotors, allocation, drag).

Each profile is a frozen dataclass with SI units in the field names, validated when
constructed (:class:`VehicleError`, one line naming the field). The built-in profiles
(:mod:`sim.vehicles`) are read from vehicle files (format and checks:
:mod:`sim.vehicle_files`).

Two thrust models (``Rotors.thrust_model``):

- ``quadratic``: the rotor state is the rotor speed w [rad/s], ``F = k w^2``; the ESC
  linearizes thrust (PX4's THR_MDL_FAC = 1), a normalized command u asks for
  ``w = w_max sqrt(u)``, i.e. ``u F_max``; the lag acts on the speed (Gazebo-like).
- ``linear``: the rotor state is the lagged normalized command s in [command_min, 1],
  ``F = T_max s``: PX4 SIH (sih.cpp: ``F_i = T_MAX u_i``, ``u += dt / T_TAU (u_sp - u)``).

Two geometries: the **physical** one (``positions_m``, ``directions``, ``moment_ratio_m``),
which the target plant integrates, and PX4's **allocation** (CA_ROTORi_PX/PY/KM/CT,
:class:`Allocation`), from which PX4 builds its mixer. They may differ (PX4 SIH: the
allocation is a +-1 m square with KM 0.05 m, the physics 0.2 m arms with c_m 0.02 m);
without an allocation PX4 is assumed configured with the physical geometry.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

import numpy as np

STANDARD_GRAVITY_M_S2 = 9.81
"""Gravity used by the paper's model [m/s^2]."""

THRUST_MODELS = ("quadratic", "linear")


class VehicleError(ValueError):
    """A vehicle profile or vehicle file is malformed or out of range (one line, naming the
    file where there is one and the key)."""


def _fail(table: str, key: str, detail: str) -> VehicleError:
    return VehicleError(f"[{table}]: {key}: {detail}")


def _finite(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


def _positive(v) -> bool:
    return _finite(v) and v > 0.0


def _check_points(table: str, key: str, points) -> None:
    for p in points:
        if len(p) != 2 or not all(_finite(c) for c in p):
            raise _fail(table, key, f"each entry must be two finite numbers (x, y), found {p!r}")


def _full_rank(matrix: np.ndarray) -> bool:
    return int(np.linalg.matrix_rank(matrix)) == 4


@dataclass(frozen=True)
class Allocation:
    """PX4's control allocation as the autopilot is configured (CA_ROTORi_* parameters).

    PX4 builds its mixer from these, not from the physics: for rotor i along body -z
    (CA_ROTORi_AX/AY/AZ = 0, 0, -1; CA_ROTORi_PZ then has no effect) its effectiveness
    column is ``ct_i (1, -py_i, px_i, km_i)`` (thrust, roll, pitch, yaw; ActuatorEffectiveness
    Rotors: ``moment = ct p x axis - ct km axis``), and the mixer is the normalized
    pseudo-inverse of that (:meth:`Rotors.normalized_mixer`).

    Attributes:
        positions_m: (CA_ROTORi_PX, CA_ROTORi_PY) per rotor, body FRD [m], PX4 motor order.
        moment_ratios_m: CA_ROTORi_KM, signed: positive for a rotor turning
            counter-clockwise seen from above [m].
        thrust_coefficients: CA_ROTORi_CT [-] (scale-free when all equal); None: all equal.
    """

    positions_m: tuple[tuple[float, float], ...]
    moment_ratios_m: tuple[float, ...]
    thrust_coefficients: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        n = len(self.positions_m)
        _check_points("allocation", "positions_m", self.positions_m)
        if len(self.moment_ratios_m) != n:
            raise _fail("allocation", "moment_ratios_m",
                        f"one per rotor position: {n} positions, {len(self.moment_ratios_m)} "
                        "moment ratios")
        if not all(_finite(k) for k in self.moment_ratios_m):
            raise _fail("allocation", "moment_ratios_m",
                        f"must be finite numbers, found {list(self.moment_ratios_m)}")
        if self.thrust_coefficients is not None:
            if len(self.thrust_coefficients) != n:
                raise _fail("allocation", "thrust_coefficients",
                            f"one per rotor position: {n} positions, "
                            f"{len(self.thrust_coefficients)} coefficients")
            if not all(_positive(c) for c in self.thrust_coefficients):
                raise _fail("allocation", "thrust_coefficients",
                            f"must be positive, found {list(self.thrust_coefficients)}")
        if n >= 1 and not _full_rank(self.effectiveness()):
            raise _fail("allocation", "positions_m",
                        "with these moment ratios PX4 could not command thrust, roll, pitch "
                        "and yaw independently (effectiveness rank < 4)")

    @property
    def count(self) -> int:
        return len(self.positions_m)

    def effectiveness(self) -> np.ndarray:
        """(4, n) matrix from rotor commands to (T, roll, pitch, yaw) as PX4 computes it."""
        x = np.array([p[0] for p in self.positions_m], dtype=float)
        y = np.array([p[1] for p in self.positions_m], dtype=float)
        km = np.array(self.moment_ratios_m, dtype=float)
        ct = (np.ones_like(x) if self.thrust_coefficients is None
              else np.array(self.thrust_coefficients, dtype=float))
        return ct * np.vstack([np.ones_like(x), -y, x, km])

    def px4_parameters(self) -> dict[str, float]:
        """The CA_* parameters this allocation stands for (PX4's names), e.g. to compare with
        what a vehicle reports."""
        out: dict[str, float] = {"CA_ROTOR_COUNT": float(self.count)}
        for i, ((px, py), km) in enumerate(zip(self.positions_m, self.moment_ratios_m)):
            out[f"CA_ROTOR{i}_PX"], out[f"CA_ROTOR{i}_PY"] = float(px), float(py)
            out[f"CA_ROTOR{i}_KM"] = float(km)
            if self.thrust_coefficients is not None:
                out[f"CA_ROTOR{i}_CT"] = float(self.thrust_coefficients[i])
        return out


@dataclass(frozen=True)
class Rotors:
    """Rotors, motors and ESCs of a multirotor (body FRD, rotors spinning about body z).

    Rotor i produces thrust ``F_i`` [N] along body -z at ``positions_m[i]`` and a reaction
    torque ``directions[i] * moment_ratio_m * F_i`` [N m] about body +z (+1 for a propeller
    turning counter-clockwise seen from above). Its state (rotor speed, or lagged command in
    the linear model: module docstring) follows the command with a first-order lag,
    ``time_constant_up_s`` when rising and ``time_constant_down_s`` when falling, within
    :attr:`state_limits`.

    Attributes:
        positions_m: (x, y) of each rotor hub, body FRD [m], in PX4's motor order.
        directions: +1 / -1 per rotor (see above).
        thrust_coefficient: quadratic model: k [N/(rad/s)^2]; None for linear.
        moment_ratio_m: c_m, rotor drag torque over thrust [m].
        speed_min_rad_s, speed_max_rad_s: quadratic model: motor speed limits [rad/s]; None
            for linear.
        time_constant_up_s, time_constant_down_s: motor lag [s].
        thrust_model: ``"quadratic"`` or ``"linear"``.
        thrust_max_n: linear model: thrust of one rotor at full command [N] (SIH_T_MAX).
        command_min: linear model: lowest command the motor follows [0, 1) (None: 0).
        allocation: PX4's CA_* allocation; None: PX4 configured with the physical geometry
            and moment ratio.
    """

    positions_m: tuple[tuple[float, float], ...]
    directions: tuple[int, ...]
    thrust_coefficient: float | None
    moment_ratio_m: float
    speed_min_rad_s: float | None
    speed_max_rad_s: float | None
    time_constant_up_s: float
    time_constant_down_s: float
    thrust_model: str = "quadratic"
    thrust_max_n: float | None = None
    command_min: float | None = None
    allocation: Allocation | None = None

    def __post_init__(self) -> None:
        n = len(self.positions_m)
        if n < 3:
            raise _fail("rotors", "positions_m", f"need at least 3 rotors, found {n}")
        _check_points("rotors", "positions_m", self.positions_m)
        if len(self.directions) != n:
            raise _fail("rotors", "directions", f"one per rotor position: {n} positions, "
                        f"{len(self.directions)} directions")
        if not all(d in (-1, 1) and not isinstance(d, bool) for d in self.directions):
            raise _fail("rotors", "directions",
                        f"must be +1 or -1 each, found {list(self.directions)}")
        if self.thrust_model not in THRUST_MODELS:
            raise _fail("rotors", "thrust_model",
                        f"{self.thrust_model!r} is not one of {', '.join(THRUST_MODELS)}")
        for key in ("moment_ratio_m", "time_constant_up_s", "time_constant_down_s"):
            if not _positive(getattr(self, key)):
                raise _fail("rotors", key, f"must be positive, found {getattr(self, key)!r}")
        own, other = (("thrust_coefficient", "speed_max_rad_s"),
                      ("thrust_max_n", "command_min"))
        if self.thrust_model == "linear":
            own, other = ("thrust_max_n",), ("thrust_coefficient", "speed_min_rad_s",
                                             "speed_max_rad_s")
        for key in own:
            if not _positive(getattr(self, key)):
                raise _fail("rotors", key, f"must be positive for thrust_model "
                            f"{self.thrust_model!r}, found {getattr(self, key)!r}")
        for key in other:
            if getattr(self, key) is not None:
                raise _fail("rotors", key, f"does not apply to thrust_model "
                            f"{self.thrust_model!r}")
        lo, hi = self.state_limits
        if self.thrust_model == "quadratic" and not (_finite(lo) and 0.0 <= lo < hi):
            raise _fail("rotors", "speed_min_rad_s",
                        f"need 0 <= speed_min_rad_s < speed_max_rad_s, found {lo!r} and {hi!r}")
        if self.thrust_model == "linear" and not (_finite(lo) and 0.0 <= lo < 1.0):
            raise _fail("rotors", "command_min", f"must lie in [0, 1), found {lo!r}")
        if not _full_rank(self.effectiveness()):
            raise _fail("rotors", "positions_m", "these rotors cannot produce thrust, roll, "
                        "pitch and yaw torque independently (effectiveness rank < 4)")
        if self.allocation is not None and self.allocation.count != n:
            raise _fail("allocation", "positions_m", f"{self.allocation.count} rotors in the "
                        f"allocation, {n} in [rotors]")

    @property
    def count(self) -> int:
        return len(self.directions)

    @property
    def max_thrust_per_rotor_n(self) -> float:
        """F_max [N]: k w_max^2 (quadratic) or thrust_max_n (linear); a normalized command u
        asks for u F_max in both models."""
        if self.thrust_model == "linear":
            return self.thrust_max_n
        return self.thrust_coefficient * self.speed_max_rad_s ** 2

    @property
    def state_limits(self) -> tuple[float, float]:
        """Bounds of the rotor state: (w_min, w_max) [rad/s] or (command_min, 1)."""
        if self.thrust_model == "linear":
            return (0.0 if self.command_min is None else self.command_min), 1.0
        return self.speed_min_rad_s, self.speed_max_rad_s

    def state_for_thrust(self, thrust_n: float) -> float:
        """The rotor state that gives ``thrust_n`` [N] from one rotor."""
        if self.thrust_model == "linear":
            return thrust_n / self.thrust_max_n
        return math.sqrt(thrust_n / self.thrust_coefficient)

    @property
    def arm_length_m(self) -> float:
        """Mean distance of the rotor hubs from the centre [m]."""
        return float(np.mean([math.hypot(x, y) for x, y in self.positions_m]))

    def effectiveness(self) -> np.ndarray:
        """(4, n) physical matrix from rotor thrusts [N] to (T [N], tau_x, tau_y, tau_z
        [N m]), FRD."""
        x = np.array([p[0] for p in self.positions_m])
        y = np.array([p[1] for p in self.positions_m])
        d = np.array(self.directions, dtype=float)
        return np.vstack([np.ones_like(x), -y, x, d * self.moment_ratio_m])

    def allocation_effectiveness(self) -> np.ndarray:
        """(4, n) effectiveness PX4 builds its mixer from: the allocation's, or the physical
        one when there is no allocation."""
        if self.allocation is None:
            return self.effectiveness()
        return self.allocation.effectiveness()

    def normalized_mixer(self) -> np.ndarray:
        """(n, 4) PX4-style allocation from motor commands to (T, roll, pitch, yaw).

        As PX4's control allocator (ControlAllocationPseudoInverse): the pseudo-inverse of
        the allocation effectiveness (:meth:`allocation_effectiveness`: PX4's CA_* geometry,
        not the physics), its roll and pitch columns divided by one shared scale (the larger
        of sqrt(|col|^2 / (non-zero entries / 2)) of the two), yaw and thrust by their
        largest entry. On a square X a unit roll or pitch command moves each motor by
        +-0.707, unit yaw by +-1, unit collective thrust sets every motor to 1
        (reference/px4.md 2), whatever the arm length and KM; on an asymmetric frame roll and
        pitch get equal torque per unit and stay decoupled.
        """
        mix = np.linalg.pinv(self.allocation_effectiveness())  # columns: T, roll, pitch, yaw
        scales = []
        for col in (1, 2):
            c = mix[:, col]
            nonzero = int(np.sum(np.abs(c) > 1e-3 * np.abs(c).max()))
            scales.append(math.sqrt(float(c @ c) / (nonzero / 2.0)))
        rp = max(scales)
        out = np.empty_like(mix)
        out[:, 0] = mix[:, 0] / np.abs(mix[:, 0]).max()
        out[:, 1] = mix[:, 1] / rp
        out[:, 2] = mix[:, 2] / rp
        out[:, 3] = mix[:, 3] / np.abs(mix[:, 3]).max()
        out[np.abs(out) < 1e-12] = 0.0
        return out

    def unit_torque_matrix_nm(self) -> np.ndarray:
        """(3, 3) physical body torque [N m] (rows tau_x, tau_y, tau_z) of unit normalized
        roll, pitch, yaw commands (columns) through PX4's mixer: the diagonal is
        :meth:`torque_per_unit_nm`; off-diagonal entries are the cross-coupling an allocation
        that disagrees with the physics causes."""
        return self.effectiveness()[1:] @ (self.normalized_mixer()[:, 1:] *
                                           self.max_thrust_per_rotor_n)

    def torque_per_unit_nm(self) -> tuple[float, float, float]:
        """Physical body torque [N m] of a unit normalized roll, pitch, yaw command: the
        physical effectiveness times PX4's mixer (built from the allocation) times F_max."""
        tau = self.unit_torque_matrix_nm()
        return float(tau[0, 0]), float(tau[1, 1]), float(tau[2, 2])


@dataclass(frozen=True)
class Drag:
    """Airframe drag on the air-relative velocity v in body FRD:
    ``F = -linear * v - quadratic * |v| * v`` per axis [N], and angular damping on the body
    rates w: ``M = -angular * w`` per axis [N m] (PX4 SIH's SIH_KDW).

    Attributes:
        linear_n_per_m_s: per body axis [N/(m/s)] (rotor drag, roughly linear in airspeed).
        quadratic_n_per_m2_s2: per body axis [N/(m/s)^2] (parasitic drag).
        angular_nm_per_rad_s: per body axis [N m/(rad/s)].
    """

    linear_n_per_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quadratic_n_per_m2_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    angular_nm_per_rad_s: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for key in ("linear_n_per_m_s", "quadratic_n_per_m2_s2", "angular_nm_per_rad_s"):
            v = getattr(self, key)
            if len(v) != 3 or not all(_finite(c) and c >= 0.0 for c in v):
                raise _fail("drag", key, f"need three finite numbers >= 0, found {list(v)}")


@dataclass(frozen=True)
class VehicleProfile:
    """Rigid-body numbers of a multirotor.

    Attributes:
        name: short identifier used on the command line.
        mass_kg: total mass [kg].
        inertia_kg_m2: principal moments of inertia about body FRD x, y, z [kg m^2].
        gravity_m_s2: gravitational acceleration [m/s^2], along +z of NED.
        source: where the numbers come from.
        rotors: rotors, motors and ESCs (None: a rigid body only, the ideal model).
        drag: airframe drag and angular damping.
        px4_airframe: PX4 parameters this airframe's config sets over PX4's defaults.
        provenance: free-form plain data on where the numbers come from (a fitted profile's
            logs, windows, quality and uncertainty per field); never used by the physics.
    """

    name: str
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]
    gravity_m_s2: float = STANDARD_GRAVITY_M_S2
    source: str = ""
    rotors: Rotors | None = None
    drag: Drag = field(default_factory=Drag)
    px4_airframe: dict[str, float] = field(default_factory=dict)
    provenance: dict = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        if not _positive(self.mass_kg):
            raise VehicleError(f"vehicle {self.name!r}: mass_kg must be positive, "
                               f"got {self.mass_kg}")
        if len(self.inertia_kg_m2) != 3 or not all(_positive(j) for j in self.inertia_kg_m2):
            raise VehicleError(
                f"vehicle {self.name!r}: inertia_kg_m2 needs three positive moments, "
                f"got {self.inertia_kg_m2}"
            )
        if not _positive(self.gravity_m_s2):
            raise VehicleError(f"vehicle {self.name!r}: gravity_m_s2 must be positive, "
                               f"got {self.gravity_m_s2}")

    @property
    def hover_thrust_n(self) -> float:
        """Thrust that balances gravity [N]."""
        return self.mass_kg * self.gravity_m_s2

    @property
    def max_thrust_n(self) -> float:
        """Total thrust with every rotor at full command [N]."""
        if self.rotors is None:
            raise VehicleError(f"vehicle {self.name!r} has no rotor data")
        return self.rotors.count * self.rotors.max_thrust_per_rotor_n

    @property
    def hover_thrust_fraction(self) -> float:
        """m g / T_max: the normalized thrust that hovers (PX4's MPC_THR_HOVER ideally)."""
        return self.hover_thrust_n / self.max_thrust_n

    def as_dict(self) -> dict:
        """Rigid-body numbers in plain form, as written into a gains file's provenance."""
        return {
            "name": self.name,
            "mass_kg": self.mass_kg,
            "inertia_kg_m2": list(self.inertia_kg_m2),
            "gravity_m_s2": self.gravity_m_s2,
            "source": self.source,
        }

    def with_motor_lag(self, up_s: float, down_s: float) -> VehicleProfile:
        """The same vehicle with other motor time constants (for sensitivity studies)."""
        import dataclasses

        if self.rotors is None:
            raise VehicleError(f"vehicle {self.name!r} has no rotor data")
        rotors = dataclasses.replace(self.rotors, time_constant_up_s=up_s,
                                     time_constant_down_s=down_s)
        return dataclasses.replace(self, rotors=rotors)
