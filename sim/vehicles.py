"""Vehicle profiles as plain data.

Each profile is a frozen dataclass with SI units in the field names. Sources are given per
profile; see ``../shared/reference/vehicles.md`` in the project's reference notes.
"""

from __future__ import annotations

from dataclasses import dataclass

STANDARD_GRAVITY_M_S2 = 9.81
"""Gravity used by the paper's model [m/s^2]."""


@dataclass(frozen=True)
class VehicleProfile:
    """Rigid-body numbers of a multirotor.

    Attributes:
        name: short identifier used on the command line.
        mass_kg: total mass [kg].
        inertia_kg_m2: principal moments of inertia about body FRD x, y, z [kg m^2].
        gravity_m_s2: gravitational acceleration [m/s^2], along +z of NED.
        source: where the numbers come from.
    """

    name: str
    mass_kg: float
    inertia_kg_m2: tuple[float, float, float]
    gravity_m_s2: float = STANDARD_GRAVITY_M_S2
    source: str = ""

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

    def as_dict(self) -> dict:
        """Plain-data form, as written into a gains file's provenance."""
        return {
            "name": self.name,
            "mass_kg": self.mass_kg,
            "inertia_kg_m2": list(self.inertia_kg_m2),
            "gravity_m_s2": self.gravity_m_s2,
            "source": self.source,
        }


PAPER = VehicleProfile(
    name="paper",
    mass_kg=1.56,
    inertia_kg_m2=(0.03, 0.03, 0.05),
    source="Mirtaba et al., arXiv 2410.03815, source 12-dof model (close to the classic PX4 Iris)",
)

X500 = VehicleProfile(
    name="x500",
    mass_kg=2.064,
    inertia_kg_m2=(0.0217, 0.0217, 0.040),
    source="PX4-gazebo-models x500: 2.0 kg body + 4 x 0.016 kg rotors",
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
