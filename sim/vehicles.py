"""Vehicle profiles as plain data.

Each profile is a frozen dataclass with SI units in the field names. Sources are given per
profile; see ``../shared/reference/vehicles.md`` in the project's reference notes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

STANDARD_GRAVITY_M_S2 = 9.81
"""Gravity used by the paper's model [m/s^2]."""


@dataclass(frozen=True)
class Rotors:
    """Rotors, motors and ESCs of a multirotor (body FRD, rotors spinning about body z).

    Rotor i produces thrust ``F_i = k w_i^2`` [N] along body -z at ``positions_m[i]`` and a
    reaction torque ``directions[i] * moment_ratio_m * F_i`` [N m] about body +z (+1 for a
    propeller turning counter-clockwise seen from above). Motor speed follows its command
    with a first-order lag, ``time_constant_up_s`` when speeding up and
    ``time_constant_down_s`` when slowing down, within ``[speed_min, speed_max]``. The ESC
    linearizes thrust: a normalized command u in [0, 1] asks for ``u * F_max`` (PX4's
    THR_MDL_FAC = 1), i.e. ``w_cmd = w_max sqrt(u)``.

    Attributes:
        positions_m: (x, y) of each rotor hub, body FRD [m], in PX4's motor order.
        directions: +1 / -1 per rotor (see above).
        thrust_coefficient: k [N/(rad/s)^2].
        moment_ratio_m: c_m, rotor drag torque over thrust [m].
        speed_min_rad_s, speed_max_rad_s: motor speed limits [rad/s].
        time_constant_up_s, time_constant_down_s: motor lag [s].
    """

    positions_m: tuple[tuple[float, float], ...]
    directions: tuple[int, ...]
    thrust_coefficient: float
    moment_ratio_m: float
    speed_min_rad_s: float
    speed_max_rad_s: float
    time_constant_up_s: float
    time_constant_down_s: float

    def __post_init__(self) -> None:
        if len(self.positions_m) != len(self.directions) or len(self.directions) < 3:
            raise ValueError("rotors: need one direction per position and at least 3 rotors")
        if not all(d in (-1, 1) for d in self.directions):
            raise ValueError(f"rotors: directions must be +1 or -1, got {self.directions}")
        for name in ("thrust_coefficient", "moment_ratio_m", "speed_max_rad_s",
                     "time_constant_up_s", "time_constant_down_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"rotors: {name} must be positive, got {getattr(self, name)}")
        if not 0.0 <= self.speed_min_rad_s < self.speed_max_rad_s:
            raise ValueError("rotors: need 0 <= speed_min_rad_s < speed_max_rad_s")

    @property
    def count(self) -> int:
        return len(self.directions)

    @property
    def max_thrust_per_rotor_n(self) -> float:
        """F_max = k w_max^2 [N]."""
        return self.thrust_coefficient * self.speed_max_rad_s ** 2

    @property
    def arm_length_m(self) -> float:
        """Mean distance of the rotor hubs from the centre [m] (PX4's allocation scale L)."""
        return float(np.mean([math.hypot(x, y) for x, y in self.positions_m]))

    def effectiveness(self) -> np.ndarray:
        """(4, n) matrix from rotor thrusts [N] to (T [N], tau_x, tau_y, tau_z [N m]), FRD."""
        x = np.array([p[0] for p in self.positions_m])
        y = np.array([p[1] for p in self.positions_m])
        d = np.array(self.directions, dtype=float)
        return np.vstack([np.ones_like(x), -y, x, d * self.moment_ratio_m])

    def normalized_mixer(self) -> np.ndarray:
        """(n, 4) PX4-style allocation from motor commands to (T, roll, pitch, yaw).

        As PX4's control allocator: the pseudo-inverse of the effectiveness matrix, its roll
        and pitch columns divided by one shared scale (the larger of
        sqrt(|col|^2 / (non-zero entries / 2)) of the two), yaw and thrust by their largest
        entry. On a square X a unit roll or pitch command moves each motor by +-0.707, unit
        yaw by +-1, unit collective thrust sets every motor to 1 (reference/px4.md 2); on an
        asymmetric frame roll and pitch get equal torque per unit and stay decoupled.
        """
        mix = np.linalg.pinv(self.effectiveness())  # columns: T, roll, pitch, yaw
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

    def torque_per_unit_nm(self) -> tuple[float, float, float]:
        """Physical body torque [N m] of a unit normalized roll, pitch, yaw command."""
        tau = self.effectiveness()[1:] @ (self.normalized_mixer()[:, 1:] *
                                          self.max_thrust_per_rotor_n)
        return float(tau[0, 0]), float(tau[1, 1]), float(tau[2, 2])


@dataclass(frozen=True)
class Drag:
    """Airframe drag on the air-relative velocity v in body FRD:
    ``F = -linear * v - quadratic * |v| * v`` per axis [N].

    Attributes:
        linear_n_per_m_s: per body axis [N/(m/s)] (rotor drag, roughly linear in airspeed).
        quadratic_n_per_m2_s2: per body axis [N/(m/s)^2] (parasitic drag).
    """

    linear_n_per_m_s: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quadratic_n_per_m2_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)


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
        drag: airframe drag.
        px4_airframe: PX4 parameters this airframe's config sets over PX4's defaults.
    """

    name: str
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]
    gravity_m_s2: float = STANDARD_GRAVITY_M_S2
    source: str = ""
    rotors: Rotors | None = None
    drag: Drag = field(default_factory=Drag)
    px4_airframe: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.mass_kg > 0.0:
            raise ValueError(f"vehicle {self.name!r}: mass_kg must be positive, got {self.mass_kg}")
        if len(self.inertia_kg_m2) != 3 or not all(j > 0.0 for j in self.inertia_kg_m2):
            raise ValueError(
                f"vehicle {self.name!r}: inertia_kg_m2 needs three positive moments, "
                f"got {self.inertia_kg_m2}"
            )

    @property
    def hover_thrust_n(self) -> float:
        """Thrust that balances gravity [N]."""
        return self.mass_kg * self.gravity_m_s2

    @property
    def max_thrust_n(self) -> float:
        """Total thrust with every rotor at full speed [N]."""
        if self.rotors is None:
            raise ValueError(f"vehicle {self.name!r} has no rotor data")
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
            raise ValueError(f"vehicle {self.name!r} has no rotor data")
        rotors = dataclasses.replace(self.rotors, time_constant_up_s=up_s,
                                     time_constant_down_s=down_s)
        return dataclasses.replace(self, rotors=rotors)


# PX4 quad X motor order: 1 front right (CCW), 2 rear left (CCW), 3 front left (CW),
# 4 rear right (CW).
_QUAD_X_DIRECTIONS = (1, 1, -1, -1)

PAPER = VehicleProfile(
    name="paper",
    mass_kg=1.56,
    inertia_kg_m2=(0.03, 0.03, 0.05),
    source="Mirtaba et al., arXiv 2410.03815, source 12-dof model (close to the classic PX4 "
    "Iris); rotors, motors and drag for the target plant from the classic Iris "
    "(gazebo-classic): k 5.84e-6, c_m 0.06 m, 1100 rad/s, hubs at (+-0.13, 0.20-0.22) m",
    rotors=Rotors(
        positions_m=((0.13, 0.22), (-0.13, -0.20), (0.13, -0.22), (-0.13, 0.20)),
        directions=_QUAD_X_DIRECTIONS,
        thrust_coefficient=5.84e-6,      # N/(rad/s)^2
        moment_ratio_m=0.06,             # m
        speed_min_rad_s=150.0,           # PX4 SITL idle
        speed_max_rad_s=1100.0,
        time_constant_up_s=0.0125,
        time_constant_down_s=0.025,
    ),
    drag=Drag(linear_n_per_m_s=(0.25, 0.25, 0.1), quadratic_n_per_m2_s2=(0.03, 0.03, 0.05)),
    px4_airframe={"MPC_THR_HOVER": 0.54, "SYS_AUTOSTART": 10016},  # gazebo-classic Iris
)

X500 = VehicleProfile(
    name="x500",
    mass_kg=2.064,
    inertia_kg_m2=(0.0217, 0.0217, 0.040),
    source="PX4-gazebo-models x500: 2.0 kg body + 4 x 0.016 kg rotors, hubs (+-0.174, "
    "+-0.174) m, k 8.549e-6, c_m 0.016 m, 1000 rad/s, motor lag 12.5 ms up / 25 ms down; "
    "airframe 4001_gz_x500 (MPC_THR_HOVER 0.60). Drag: rotor drag 8.06e-5 x 4 rotors x "
    "~770 rad/s at hover ~ 0.25 N/(m/s); parasitic 0.03 N/(m/s)^2 (our estimate)",
    rotors=Rotors(
        positions_m=((0.174, 0.174), (-0.174, -0.174), (0.174, -0.174), (-0.174, 0.174)),
        directions=_QUAD_X_DIRECTIONS,
        thrust_coefficient=8.549e-6,
        moment_ratio_m=0.016,
        speed_min_rad_s=150.0,
        speed_max_rad_s=1000.0,
        time_constant_up_s=0.0125,
        time_constant_down_s=0.025,
    ),
    drag=Drag(linear_n_per_m_s=(0.25, 0.25, 0.1), quadratic_n_per_m2_s2=(0.03, 0.03, 0.05)),
    px4_airframe={"MPC_THR_HOVER": 0.60, "SYS_AUTOSTART": 4001},  # 4001_gz_x500
)

VEHICLES: dict[str, VehicleProfile] = {v.name: v for v in (PAPER, X500)}


def get_vehicle(name: str) -> VehicleProfile:
    """The profile called ``name``; the error lists the known ones."""
    try:
        return VEHICLES[name]
    except KeyError:
        raise ValueError(
            f"unknown vehicle {name!r}; known vehicles: {', '.join(sorted(VEHICLES))}"
        ) from None
