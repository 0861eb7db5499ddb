"""Vehicle files: a multirotor profile as TOML, read with one-line errors and written back.

The built-in profiles are such files (``sim/vehicle_profiles/<name>.toml``, every number
sourced in its comments); copy one and edit it for another frame. Units are in the key
names (comments where a unit does not fit a name); frames body FRD, rotors in PX4's motor
order. Layout (optional tables and keys marked):

    name = "x500"                   # [A-Za-z0-9._-]; names output files (logs/params/<name>)
    source = "..."                  # optional: where the numbers come from
    mass_kg = 2.064
    inertia_kg_m2 = [0.0217, 0.0217, 0.040]     # principal moments about body x, y, z
    gravity_m_s2 = 9.81             # optional, default 9.81

    [rotors]                        # optional: without it a rigid body (learning only)
    positions_m = [[0.174, 0.174], [-0.174, -0.174], [0.174, -0.174], [-0.174, 0.174]]
    directions = [1, 1, -1, -1]     # +1: counter-clockwise seen from above
    moment_ratio_m = 0.016          # c_m: reaction torque / thrust [m]
    time_constant_up_s = 0.0125     # first-order motor lag, rising and falling
    time_constant_down_s = 0.025
    thrust_model = "quadratic"      # optional, default; or "linear"
    # quadratic: F = k w^2, w the rotor speed, a command u asks for w_max sqrt(u)
    thrust_coefficient = 8.549e-6   # k [N/(rad/s)^2]
    speed_min_rad_s = 150.0
    speed_max_rad_s = 1000.0
    # linear (PX4 SIH): F = thrust_max_n s, s the lagged command in [command_min, 1]
    # thrust_max_n = 5.0            # per rotor [N]
    # command_min = 0.0             # optional, default 0

    [drag]                          # optional; every key optional, default zeros, >= 0
    linear_n_per_m_s = [0.25, 0.25, 0.1]        # F = -linear v - quadratic |v| v, body axes,
    quadratic_n_per_m2_s2 = [0.03, 0.03, 0.05]  # on the air-relative velocity
    angular_nm_per_rad_s = [0.0, 0.0, 0.0]      # M = -angular w_B

    [allocation]                    # optional: PX4's CA_* as the autopilot is configured;
    positions_m = [[1, 1], ...]     # CA_ROTORi_PX, _PY [m]; default the physical geometry
    moment_ratios_m = [0.05, ...]   # CA_ROTORi_KM [m], signed (+ counter-clockwise)
    thrust_coefficients = [6.5, ...]  # optional: CA_ROTORi_CT

    [px4_airframe]                  # optional: what the airframe sets over PX4's defaults
    MPC_THR_HOVER = 0.60            # names and ranges of sim/px4_parameters.py
    SYS_AUTOSTART = 4001

    [provenance]                    # optional, free-form: where the numbers come from, as
    tool = "rcac-companion identify"  # data (identify writes its logs, windows, fit quality
                                      # and uncertainty per field); kept, never flown

Checks on load (each a one-line :class:`sim.vehicle_profile.VehicleError` naming the file and the
key): UTF-8 TOML; no unknown key; types; finite numbers; positive mass, inertia, gravity,
moment ratio, time constants, thrust constant and limits; limits ordered; one direction of
+-1 per rotor; the keys of the chosen thrust model only; a geometry (physical and
allocation) that can command thrust, roll, pitch and yaw independently; PX4 names known,
integers for INT32 parameters, values within PX4's ranges.
"""

from __future__ import annotations

import re
from pathlib import Path

import tomli_w

from sim.px4_parameters import PX4_PARAMETERS
from sim.toml_fields import REQUIRED, Fields, read_toml
from sim.vehicle_profile import (
    STANDARD_GRAVITY_M_S2,
    THRUST_MODELS,
    Allocation,
    Drag,
    Rotors,
    VehicleError,
    VehicleProfile,
)

PROFILES_DIR = Path(__file__).with_name("vehicle_profiles")
"""Where the built-in vehicle files are (package data)."""

BUILTIN_NAMES = ("paper", "x500", "sih-quadx")

_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*\Z")
_ROTOR_KEYS = {
    "quadratic": ("thrust_coefficient", "speed_min_rad_s", "speed_max_rad_s"),
    "linear": ("thrust_max_n",),
}


def load_vehicle(path: str | Path) -> VehicleProfile:
    """Read and validate a vehicle file; :class:`VehicleError` (one line) on any problem."""
    path = Path(path)
    return parse_vehicle(read_toml(path, VehicleError), str(path))


def load_builtin(name: str) -> VehicleProfile:
    """The built-in profile ``name`` from :data:`PROFILES_DIR`; its ``name`` key must match."""
    path = PROFILES_DIR / f"{name}.toml"
    vehicle = load_vehicle(path)
    if vehicle.name != name:
        raise VehicleError(f"{path}: name: {vehicle.name!r} differs from the file's {name!r}")
    return vehicle


def parse_vehicle(doc: dict, where: str) -> VehicleProfile:
    """A profile from a parsed vehicle document; ``where`` (the file) starts every message."""
    f = Fields(doc, where, VehicleError)
    name = f.string("name", REQUIRED)
    if not _NAME.match(name):
        raise f.fail("name", f"{name!r} must be letters, digits, '.', '_' or '-' (it names "
                     "output files), starting with a letter or digit")
    source = f.string("source", "")
    mass = f.number("mass_kg", REQUIRED, positive=True)
    inertia = tuple(f.numbers("inertia_kg_m2", REQUIRED, length=3, positive=True))
    gravity = f.number("gravity_m_s2", STANDARD_GRAVITY_M_S2, positive=True)
    rotors_table = f.table_of("rotors")
    allocation_table = f.table_of("allocation")
    drag_table = f.table_of("drag")
    airframe_table = f.table_of("px4_airframe")
    provenance = f.raw("provenance", {})
    if not isinstance(provenance, dict):
        raise f.fail("provenance", f"a table, found {type(provenance).__name__}")
    f.finish()
    try:
        allocation = None if allocation_table is None else _allocation(allocation_table)
        if allocation is not None and rotors_table is None:
            raise allocation_table.fail("positions_m", "an allocation needs a [rotors] table")
        rotors = None if rotors_table is None else _rotors(rotors_table, allocation)
        drag = Drag() if drag_table is None else _drag(drag_table)
        airframe = {} if airframe_table is None else _airframe(airframe_table)
        return VehicleProfile(name=name, mass_kg=mass, inertia_kg_m2=inertia,
                              gravity_m_s2=gravity, source=source, rotors=rotors, drag=drag,
                              px4_airframe=airframe, provenance=provenance)
    except VehicleError as exc:
        message = str(exc)
        if message.startswith(where):
            raise
        sep = " " if message.startswith("[") else ": "
        raise VehicleError(f"{where}{sep}{message}") from None


def _points(f: Fields, key: str) -> tuple[tuple[float, float], ...]:
    value = f.raw(key, REQUIRED)
    if not isinstance(value, list) or not value:
        raise f.fail(key, f"expected a list of [x, y] pairs, found {value!r}")
    out = []
    for p in value:
        if (not isinstance(p, list) or len(p) != 2
                or not all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in p)):
            raise f.fail(key, f"expected [x, y] pairs of numbers, found {p!r}")
        out.append((float(p[0]), float(p[1])))
    return tuple(out)


def _rotors(f: Fields, allocation: Allocation | None) -> Rotors:
    positions = _points(f, "positions_m")
    directions = tuple(int(d) if d in (1.0, -1.0) else d
                       for d in f.numbers("directions", REQUIRED))
    model = f.string("thrust_model", "quadratic", choices=THRUST_MODELS)
    values = {}
    for key in ("thrust_coefficient", "speed_min_rad_s", "speed_max_rad_s", "thrust_max_n",
                "command_min"):
        values[key] = f.number(key, REQUIRED if key in _ROTOR_KEYS[model] else None)
    rotors = Rotors(
        positions_m=positions,
        directions=directions,
        moment_ratio_m=f.number("moment_ratio_m", REQUIRED, positive=True),
        time_constant_up_s=f.number("time_constant_up_s", REQUIRED, positive=True),
        time_constant_down_s=f.number("time_constant_down_s", REQUIRED, positive=True),
        thrust_model=model,
        allocation=allocation,
        **values,
    )
    f.finish()
    return rotors


def _allocation(f: Fields) -> Allocation:
    positions = _points(f, "positions_m")
    km = f.numbers("moment_ratios_m", REQUIRED)
    ct = f.numbers("thrust_coefficients", None, positive=True)
    f.finish()
    return Allocation(positions_m=positions, moment_ratios_m=tuple(km),
                      thrust_coefficients=None if ct is None else tuple(ct))


def _drag(f: Fields) -> Drag:
    zeros = [0.0, 0.0, 0.0]
    drag = Drag(*(tuple(f.numbers(key, zeros, length=3))
                  for key in ("linear_n_per_m_s", "quadratic_n_per_m2_s2",
                              "angular_nm_per_rad_s")))
    f.finish()
    return drag


def _airframe(f: Fields) -> dict[str, float]:
    out: dict[str, float] = {}
    for key in list(f.table):
        p = PX4_PARAMETERS.get(key)
        if p is None:
            raise f.fail(key, "not a PX4 parameter this project knows (sim/px4_parameters.py)")
        value = f.number(key)
        if p.mav_type == "INT32":
            if value != int(value):
                raise f.fail(key, f"an integer parameter (INT32), found {value!r}")
            value = int(value)
        if not p.in_range(value):
            raise f.fail(key, f"{value!r} outside PX4's range [{p.minimum}, {p.maximum}] "
                         f"{p.unit}")
        out[key] = value
    f.finish()
    return out


def vehicle_document(vehicle: VehicleProfile) -> dict:
    """The profile as a TOML document (plain dict, the keys :func:`parse_vehicle` reads)."""
    doc: dict = {"name": vehicle.name, "source": vehicle.source, "mass_kg": vehicle.mass_kg,
                 "inertia_kg_m2": list(vehicle.inertia_kg_m2),
                 "gravity_m_s2": vehicle.gravity_m_s2}
    r = vehicle.rotors
    if r is not None:
        rotors = {"positions_m": [list(p) for p in r.positions_m],
                  "directions": list(r.directions), "thrust_model": r.thrust_model,
                  "moment_ratio_m": r.moment_ratio_m,
                  "time_constant_up_s": r.time_constant_up_s,
                  "time_constant_down_s": r.time_constant_down_s}
        for key in ("thrust_coefficient", "speed_min_rad_s", "speed_max_rad_s",
                    "thrust_max_n", "command_min"):
            if getattr(r, key) is not None:
                rotors[key] = getattr(r, key)
        doc["rotors"] = rotors
        a = r.allocation
        if a is not None:
            doc["allocation"] = {"positions_m": [list(p) for p in a.positions_m],
                                 "moment_ratios_m": list(a.moment_ratios_m)}
            if a.thrust_coefficients is not None:
                doc["allocation"]["thrust_coefficients"] = list(a.thrust_coefficients)
    d = vehicle.drag
    doc["drag"] = {"linear_n_per_m_s": list(d.linear_n_per_m_s),
                   "quadratic_n_per_m2_s2": list(d.quadratic_n_per_m2_s2),
                   "angular_nm_per_rad_s": list(d.angular_nm_per_rad_s)}
    if vehicle.px4_airframe:
        doc["px4_airframe"] = dict(vehicle.px4_airframe)
    if vehicle.provenance:
        doc["provenance"] = dict(vehicle.provenance)
    return doc


def vehicle_to_toml(vehicle: VehicleProfile) -> str:
    """The profile as vehicle-file text (reads back equal with :func:`load_vehicle`)."""
    return ("# rcac-companion vehicle file (format: sim/vehicle_files.py); SI units, body FRD, "
            "PX4 motor order\n" + tomli_w.dumps(vehicle_document(vehicle)))


def write_vehicle(vehicle: VehicleProfile, path: str | Path) -> Path:
    """Write the profile as a vehicle file; returns the path."""
    path = Path(path)
    path.write_text(vehicle_to_toml(vehicle), encoding="utf-8")
    return path
