"""The profile the fit writes: fitted ratios turned into a vehicle profile with the given mass
and the base profile's geometry, and its provenance (the file's ``[provenance]`` table, and
comments for a person).

From the ratios (:mod:`.fits`) and the mass m (given):

    F_max   = (F_max / m) m                 thrust of one rotor at full command [N]
    J_a     = torque_per_unit_a / b_a       torque per unit from the base's geometry, PX4's
                                            mixer (the log's CA_*) and the fitted F_max
    D_ang_a = d_a J_a                       angular damping [N m s]
    D_a     = (D_a / m) m                   linear drag [N/(m/s)]
    T_up = T_down = T                       one motor time constant (up/down not told apart)

A quadratic base keeps its top speed and takes ``k = F_max / w_max^2``. A field the log does
not excite keeps the base's value and says so; the file's ``source``, its ``[provenance]``
table and its comments carry what was fitted, from which logs and windows, with uncertainty
and fit quality, and what was given.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import tomli_w

from sim.vehicle_files import vehicle_document
from sim.vehicle_profile import Allocation, Drag, Rotors, VehicleProfile

HOVER_RANGE = (0.1, 0.8)  # MPC_THR_HOVER's range in PX4


@dataclass
class FieldResult:
    """One field of the written profile.

    Attributes:
        key: the vehicle-file key (``inertia_kg_m2[0]``, ``rotors.thrust_max_n``, ...).
        value: what is written; sigma: 1-sigma uncertainty (None unless fitted).
        status: ``identified``, ``not identified`` (kept from the base), ``given``, ``base``.
        detail: fit quality or the reason, one line.
    """

    key: str
    value: float
    sigma: float | None
    status: str
    detail: str

    def as_json(self) -> dict:
        return dict(self.__dict__)


def log_allocation(parameters: dict[str, float], count: int) -> Allocation | None:
    """PX4's allocation from a log's CA_ROTORi_PX/PY/KM/CT, or None if incomplete."""
    try:
        pos = tuple((parameters[f"CA_ROTOR{i}_PX"], parameters[f"CA_ROTOR{i}_PY"])
                    for i in range(count))
        km = tuple(parameters[f"CA_ROTOR{i}_KM"] for i in range(count))
    except KeyError:
        return None
    ct = None
    if all(f"CA_ROTOR{i}_CT" in parameters for i in range(count)):
        ct = tuple(parameters[f"CA_ROTOR{i}_CT"] for i in range(count))
    try:
        return Allocation(pos, km, ct)
    except ValueError:
        return None


def base_on_log_geometry(base: VehicleProfile, alloc: Allocation) -> VehicleProfile:
    """``base`` with its rotors moved to the log's CA_* geometry (positions, turning
    directions from the sign of KM; moment ratio, motors and limits the base's)."""
    r = base.rotors
    directions = tuple(1 if k >= 0 else -1 for k in alloc.moment_ratios_m)
    rotors = dataclasses.replace(r, positions_m=alloc.positions_m, directions=directions,
                                 allocation=alloc)
    return dataclasses.replace(base, rotors=rotors)


def _with_thrust(rotors: Rotors, f_max: float) -> Rotors:
    if rotors.thrust_model == "linear":
        return dataclasses.replace(rotors, thrust_max_n=f_max)
    return dataclasses.replace(rotors, thrust_coefficient=f_max / rotors.speed_max_rad_s ** 2)


def build_profile(base: VehicleProfile, name: str, mass_kg: float, mass_given: bool,
                  ratios: dict, allocation: Allocation | None, source: str
                  ) -> tuple[VehicleProfile, list[FieldResult]]:
    """The identified profile and its fields (module docstring). ``ratios`` holds the
    combined estimates: ``thrust_over_mass``, ``time_constant``, ``effectiveness`` and
    ``damping`` per axis, ``drag_over_mass`` per axis, ``hover_command``, each
    ``(value, sigma, identified, detail)`` or None."""
    fields: list[FieldResult] = []
    r = base.rotors
    if allocation is not None:
        r = dataclasses.replace(r, allocation=allocation)
    fields.append(FieldResult("mass_kg", mass_kg, None, "given" if mass_given else "base",
                              "--mass" if mass_given else f"from the base profile "
                              f"{base.name!r}: not observable, give --mass"))
    tm = ratios.get("thrust_over_mass")
    if tm and tm[2]:
        f_max = tm[0] * mass_kg
        r = _with_thrust(r, f_max)
        key = "rotors.thrust_max_n" if r.thrust_model == "linear" else (
            "rotors.thrust_coefficient")
        val = f_max if r.thrust_model == "linear" else r.thrust_coefficient
        fields.append(FieldResult(key, val, tm[1] * mass_kg * (val / f_max), "identified",
                                  f"F_max {f_max:.3f} N per rotor; {tm[3]}"))
    else:
        fields.append(FieldResult("rotors.thrust", r.max_thrust_per_rotor_n, None,
                                  "not identified", tm[3] if tm else "no accelerometer"))
    tc = ratios.get("time_constant")
    if tc and tc[2]:
        r = dataclasses.replace(r, time_constant_up_s=tc[0], time_constant_down_s=tc[0])
        fields.append(FieldResult("rotors.time_constant_up_s/down_s", tc[0], tc[1],
                                  "identified", tc[3]))
    else:
        fields.append(FieldResult("rotors.time_constant_up_s", r.time_constant_up_s, None,
                                  "not identified", tc[3] if tc else "no rotational fit"))
    probe = dataclasses.replace(base, mass_kg=mass_kg, rotors=r)
    tpu = probe.rotors.torque_per_unit_nm()
    inertia = list(base.inertia_kg_m2)
    damping = list(base.drag.angular_nm_per_rad_s)
    for a, axis in enumerate(("roll", "pitch", "yaw")):
        eff = ratios.get(f"effectiveness_{axis}")
        if eff and eff[2] and tpu[a] > 0:
            inertia[a] = tpu[a] / eff[0]
            rel = math.hypot(eff[1] / eff[0], (tm[1] / tm[0]) if tm and tm[2] else 0.0)
            fields.append(FieldResult(f"inertia_kg_m2[{a}]", inertia[a], inertia[a] * rel,
                                      "identified", f"{axis} effectiveness {eff[0]:.4g} +- "
                                      f"{eff[1]:.2g} rad/s^2 per unit, torque per unit "
                                      f"{tpu[a]:.4g} N m; {eff[3]}"))
            dmp = ratios.get(f"damping_{axis}")
            if dmp and dmp[2] and dmp[0] > 0:
                damping[a] = dmp[0] * inertia[a]
                fields.append(FieldResult(f"drag.angular_nm_per_rad_s[{a}]", damping[a],
                                          dmp[1] * inertia[a], "identified",
                                          f"damping over inertia {dmp[0]:.3g} +- "
                                          f"{dmp[1]:.2g} 1/s"))
            else:
                fields.append(FieldResult(f"drag.angular_nm_per_rad_s[{a}]", damping[a], None,
                                          "not identified", dmp[3] if dmp else ""))
        else:
            fields.append(FieldResult(f"inertia_kg_m2[{a}]", inertia[a], None,
                                      "not identified", eff[3] if eff else "no command"))
            fields.append(FieldResult(f"drag.angular_nm_per_rad_s[{a}]", damping[a], None,
                                      "not identified", "its axis is not identified"))
    linear = list(base.drag.linear_n_per_m_s)
    quadratic = list(base.drag.quadratic_n_per_m2_s2)
    for a, axis in enumerate("xyz"):
        dr = ratios.get(f"drag_over_mass_{axis}")
        if dr and dr[2]:
            linear[a] = dr[0] * mass_kg
            quadratic[a] = 0.0
            fields.append(FieldResult(f"drag.linear_n_per_m_s[{a}]", linear[a],
                                      dr[1] * mass_kg, "identified",
                                      f"{dr[3]}; quadratic drag set to 0 (absorbed)"))
        else:
            fields.append(FieldResult(f"drag.linear_n_per_m_s[{a}]", linear[a], None,
                                      "not identified", dr[3] if dr else "no velocity"))
    airframe = dict(base.px4_airframe)
    hv = ratios.get("hover_command")
    if hv and hv[2]:
        hover = min(max(hv[0], HOVER_RANGE[0]), HOVER_RANGE[1])
        airframe["MPC_THR_HOVER"] = round(hover, 4)
        fields.append(FieldResult("px4_airframe.MPC_THR_HOVER", airframe["MPC_THR_HOVER"],
                                  hv[1], "identified", hv[3] + (
                                      "" if hover == hv[0] else
                                      f" (clamped into PX4's range from {hv[0]:.3f})")))
    drag = Drag(tuple(linear), tuple(quadratic), tuple(damping))
    profile = VehicleProfile(name=name, mass_kg=mass_kg, inertia_kg_m2=tuple(inertia),
                             gravity_m_s2=base.gravity_m_s2, source=source, rotors=r,
                             drag=drag, px4_airframe=airframe)
    return profile, fields


def provenance_table(header: list[str], fields: list[FieldResult], **facts) -> dict:
    """The profile's ``[provenance]`` table (plain TOML data): ``facts`` (logs, windows, what
    was given, ...), the header lines, and per field its value, 1-sigma uncertainty (where
    fitted), status and quality."""
    table = {"tool": "rcac-companion identify", **{k: v for k, v in facts.items()
                                                   if v is not None}}
    table["notes"] = list(header)
    table["fields"] = {f.key: {"value": f.value, "status": f.status, "quality": f.detail,
                               **({"sigma": f.sigma} if f.sigma is not None else {})}
                       for f in fields}
    return table


def profile_toml(profile: VehicleProfile, header: list[str], fields: list[FieldResult]) -> str:
    """The vehicle file's text: the header and one comment line per field for a person, then
    the profile in :mod:`sim.vehicle_files`' format, its ``[provenance]`` table included (the
    same facts as data)."""
    lines = ["# rcac-companion vehicle file (format: sim/vehicle_files.py); SI units, body FRD, "
             "PX4 motor order", "# written by rcac-companion identify"]
    lines += [f"# {h}" for h in header]
    lines.append("#")
    lines.append("# field: value +- sigma (status; quality)")
    for f in fields:
        sig = f" +- {f.sigma:.3g}" if f.sigma is not None else ""
        lines.append(f"#   {f.key}: {f.value:.6g}{sig} ({f.status}; {f.detail})")
    return "\n".join(lines) + "\n" + tomli_w.dumps(vehicle_document(profile))
