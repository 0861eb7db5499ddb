"""The built-in vehicle profiles by name, and :func:`get_vehicle` for a name or a file.

The built-ins are TOML files in ``sim/vehicle_profiles/`` (``paper``, ``x500``,
``sih-quadx``), each number sourced in its comments; :func:`get_vehicle` takes one of their
names or the path of any vehicle file. What a profile holds: :mod:`sim.vehicle_profile`.
"""

from __future__ import annotations

from pathlib import Path

from sim.vehicle_files import BUILTIN_NAMES, load_builtin, load_vehicle
from sim.vehicle_profile import VehicleError, VehicleProfile


def _builtin_profiles() -> dict[str, VehicleProfile]:
    return {name: load_builtin(name) for name in BUILTIN_NAMES}


VEHICLES: dict[str, VehicleProfile] = _builtin_profiles()
"""The built-in profiles by name, read from ``sim/vehicle_profiles/<name>.toml``."""

PAPER = VEHICLES["paper"]
X500 = VEHICLES["x500"]
SIH_QUADX = VEHICLES["sih-quadx"]


def get_vehicle(name_or_path) -> VehicleProfile:
    """A built-in profile by name (``paper``, ``x500``, ``sih-quadx``) or the vehicle file at
    a path (a ``.toml`` file, or any existing file); a built-in name wins over a file of the
    same name in the working directory. Raises :class:`VehicleError` (one line) for an
    unknown name or a bad file."""
    text = str(name_or_path)
    if text in VEHICLES:
        return VEHICLES[text]
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists() or "/" in text or "\\" in text:
        return load_vehicle(path)
    raise VehicleError(
        f"unknown vehicle {text!r}; known vehicles: {', '.join(sorted(VEHICLES))}, "
        "or the path of a vehicle .toml file"
    )
