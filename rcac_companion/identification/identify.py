"""``identify``: logs in, a vehicle profile out (the fits of :mod:`.fits` on each log, combined,
turned into a profile by :mod:`.profile`), and the refusals.

Refused, one line each and nothing written (:class:`IdentificationError`): a log with neither
motor commands nor torque setpoints; a fixed-wing, rover, boat, VTOL or helicopter log; a log
that never leaves the ground; a rotor count other than the base profile's; a log with less
than :data:`MIN_FIT_S` of usable flight (in the air, with gyro and commands); a fit whose
quality is poor (an excited axis whose simulated rate explains less than
:data:`~.fits.MIN_VAF` of the measured, or a thrust fit whose specific force R^2 is below
:data:`MIN_THRUST_R2` while its commands moved), unless ``force``, which writes it and says so.

Several logs: each is fitted alone and every ratio is combined over the logs that identify it
(inverse-variance weighted mean; its sigma the larger of the weighted mean's and the logs'
spread).

The base profile: ``--base`` (a built-in name or a vehicle file) as it is; without it the
x500's numbers on the log's own CA_* geometry (rotor positions and turning directions; PX4
flew with them), or the x500 as it is when the log has no CA_*. The mass: ``--mass``, else
the base's (not observable, and said so).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rcac_companion.identification import fits
from rcac_companion.identification.data import (
    IdentificationData,
    IdentificationError,
    load_identification_data,
)
from rcac_companion.identification.environment_fit import EnvironmentFit, fit_environment
from rcac_companion.identification.profile import (
    FieldResult,
    base_on_log_geometry,
    build_profile,
    log_allocation,
    profile_toml,
    provenance_table,
)
from sim.vehicle_profile import VehicleError, VehicleProfile

MIN_FIT_S = 10.0
MIN_THRUST_R2 = 0.3
DEFAULT_BASE = "x500"


@dataclass
class LogFit:
    """The fits of one log."""

    data: IdentificationData
    rotation: fits.RotationFit | None
    thrust: fits.ThrustFit | None
    drag: fits.DragFit | None
    environment: EnvironmentFit
    command_delay_s: float

    def as_json(self) -> dict:
        out: dict = {"log": str(self.data.source), "kind": self.data.kind,
                     "airborne_s": self.data.airborne_s(), "notes": self.data.notes}
        r = self.rotation
        if r is not None:
            out["rotation"] = {
                "command": r.command_source, "command_rate_hz": r.command_rate_hz,
                "windows_s": r.grid.spans_s, "excitation_s": r.excitation_s,
                "time_constant_s": r.time_constant.as_json(),
                "delay_s": {"value": self.command_delay_s, "sigma": r.delay.sigma,
                            "unit": "s"},
                "lag_identified": r.lag_identified,
                "axes": {a.axis: {"effectiveness": a.effectiveness.as_json(),
                                  "damping": a.damping.as_json(), "r2": a.r2, "vaf": a.vaf,
                                  "identified": a.identified, "poor": a.poor,
                                  "reason": a.reason} for a in r.axes.values()}}
        t = self.thrust
        if t is not None:
            out["thrust"] = {
                "source": t.source, "thrust_over_mass": t.thrust_over_mass.as_json(),
                "curve_thr_mdl_fac": None if t.curve is None else t.curve.as_json(),
                "curve_identified": t.curve_identified,
                "drag_z_over_mass": t.drag_z_over_mass.as_json(),
                "drag_z_identified": t.drag_z_identified,
                "hover_command": t.hover_command.as_json(), "r2": t.r2,
                "residual_m_s2": t.residual_m_s2, "samples_s": t.samples_s}
            if self.data.hover_thrust_estimate is not None:
                out["thrust"]["px4_hover_thrust_estimate"] = float(np.median(
                    self.data.hover_thrust_estimate.values[:, 0]))
            if "THR_MDL_FAC" in self.data.parameters:
                out["thrust"]["log_thr_mdl_fac"] = self.data.parameters["THR_MDL_FAC"]
        d = self.drag
        if d is not None:
            out["drag"] = {"x_over_mass": d.x_over_mass.as_json(),
                           "y_over_mass": d.y_over_mass.as_json(), "identified": d.identified,
                           "speed_rms_m_s": d.speed_rms_m_s}
        out["environment"] = self.environment.as_json()
        return out


@dataclass
class IdentificationResult:
    """What ``identify`` found: the profile, its fields, the per-log fits, the text."""

    profile: VehicleProfile
    fields: list[FieldResult]
    logs: list[LogFit]
    text: str
    poor: list[str]
    given: dict
    not_identified: list[str] = field(default_factory=list)

    def as_json(self) -> dict:
        return {"vehicle": self.profile.name, "fields": [f.as_json() for f in self.fields],
                "not_identified": self.not_identified, "given": self.given,
                "poor": self.poor, "logs": [lf.as_json() for lf in self.logs],
                "environment": self.logs[0].environment.environment if self.logs else None}


def resolve_base(base: str | None, data: IdentificationData) -> tuple[VehicleProfile, str]:
    """The base profile (module docstring) and how it was chosen."""
    from sim.vehicles import get_vehicle

    try:
        profile = get_vehicle(base or DEFAULT_BASE)
    except VehicleError as exc:
        raise IdentificationError(str(exc)) from None
    if profile.rotors is None:
        raise IdentificationError(f"base profile {profile.name!r} has no rotors")
    if base is not None:
        return profile, f"--base {base}"
    n = data.rotor_count
    alloc = log_allocation(data.parameters, n) if n else None
    if alloc is not None:
        try:
            return base_on_log_geometry(profile, alloc), (
                f"{DEFAULT_BASE}'s numbers on the log's CA_* geometry ({n} rotors)")
        except VehicleError:
            pass
    return profile, f"{DEFAULT_BASE} (the log has no usable CA_* geometry)"


def check_log(data: IdentificationData, base: VehicleProfile) -> None:
    """The refusals that need no fit (module docstring)."""
    where = data.source
    if data.vehicle_type not in ("multirotor", "unknown"):
        raise IdentificationError(f"{where}: a {data.vehicle_type} log (vehicle_status / "
                                  "MAV_TYPE / CA_AIRFRAME): identify fits multirotors only")
    if data.motors is None and data.torque is None:
        what = ("actuator_motors or actuator_outputs, vehicle_torque_setpoint"
                if data.kind == "ulog" else "/samples/motors")
        raise IdentificationError(f"{where}: no motor commands or torque setpoints ({what}): "
                                  "nothing to fit the rotational dynamics to")
    if data.gyro is None:
        raise IdentificationError(f"{where}: no gyro (sensor_combined, "
                                  "vehicle_angular_velocity, /samples/imu)")
    if data.airborne_s() <= 0.0:
        raise IdentificationError(f"{where}: never leaves the ground (landed throughout by "
                                  "the land detector): nothing to fit")
    n = data.rotor_count
    if n is not None and n != base.rotors.count:
        raise IdentificationError(f"{where}: {n} rotors in the log, {base.rotors.count} in the "
                                  f"base profile {base.name!r}: give --base with this "
                                  "vehicle's geometry")


def fit_log(data: IdentificationData, base: VehicleProfile, seed: int = 0) -> LogFit:
    """Every fit of one log against a base profile's mixer (refusals included)."""
    check_log(data, base)
    mixer = base.rotors.normalized_mixer()
    cmd = fits.torque_command(data, mixer)
    rotation = None
    if cmd is not None:
        rotation = fits.fit_rotation(data, cmd[0], cmd[1], seed=seed)
    if rotation is None or rotation.excitation_s < MIN_FIT_S:
        have = 0.0 if rotation is None else rotation.excitation_s
        raise IdentificationError(f"{data.source}: too short to fit: {have:.1f} s in the air "
                                  f"with gyro and commands (at least {MIN_FIT_S:g} s)")
    tau = (rotation.time_constant.value if rotation.lag_identified
           else base.rotors.time_constant_up_s)
    thrust = fits.fit_thrust(data, mixer, tau, base.gravity_m_s2, seed=seed)
    drag = fits.fit_drag(data, seed=seed)
    half = 0.5 / max(cmd[0].rate_hz, 1e-9)
    command_delay = max(0.0, rotation.delay.value - half)
    env = fit_environment(data, command_delay if rotation.lag_identified else 0.0)
    return LogFit(data, rotation, thrust, drag, env, command_delay)


def _combine(items: list[tuple[float, float, bool, str]]) -> tuple[float, float, bool, str]:
    """Inverse-variance mean of the identified items (see the module docstring)."""
    ok = [i for i in items if i[2] and math.isfinite(i[0]) and math.isfinite(i[1])]
    if not ok:
        return items[0] if items else (math.nan, math.nan, False, "")
    if len(ok) == 1:
        return ok[0]
    v = np.array([i[0] for i in ok])
    s = np.maximum(np.array([i[1] for i in ok]), 1e-12)
    w = 1.0 / s ** 2
    mean = float(np.sum(w * v) / np.sum(w))
    sigma = max(float(1.0 / math.sqrt(np.sum(w))), float(np.std(v) / math.sqrt(len(v))))
    return mean, sigma, True, f"{len(ok)} logs combined; " + ok[0][3]


def _ratios(logs: list[LogFit], base: VehicleProfile) -> dict:
    keys: dict[str, list] = {}

    def add(key, value, sigma, ok, detail):
        keys.setdefault(key, []).append((float(value), float(sigma), bool(ok), detail))

    for lf in logs:
        r, t, d = lf.rotation, lf.thrust, lf.drag
        name = Path(lf.data.source).name
        if r is not None:
            add("time_constant", r.time_constant.value, r.time_constant.sigma,
                r.lag_identified, f"{name}: shared by the axes, delay "
                f"{lf.command_delay_s * 1e3:.1f} ms")
            for a in r.axes.values():
                q = f"{name}: R2 {a.r2:.2f}, rate VAF {a.vaf:.3f}"
                add(f"effectiveness_{a.axis}", a.effectiveness.value, a.effectiveness.sigma,
                    a.identified, q if a.identified else a.reason)
                dm = a.damping
                add(f"damping_{a.axis}", dm.value, dm.sigma,
                    a.identified and dm.value > 0 and dm.relative < 0.3,
                    "" if a.identified and dm.value > 0 and dm.relative < 0.3 else
                    f"damping {dm.value:.3g} +- {dm.sigma:.2g} 1/s: not sure to 30 %")
        if t is not None:
            q = f"{name}: specific force R2 {t.r2:.2f}, residual {t.residual_m_s2:.2f} m/s^2"
            add("thrust_over_mass", t.thrust_over_mass.value, t.thrust_over_mass.sigma,
                t.thrust_over_mass.relative < 0.05, q)
            add("hover_command", t.hover_command.value, t.hover_command.sigma,
                t.thrust_over_mass.relative < 0.05, f"{name}: m g / (n F_max)")
            add("drag_over_mass_z", t.drag_z_over_mass.value, t.drag_z_over_mass.sigma,
                t.drag_z_identified, f"{name}: vertical" if t.drag_z_identified else
                f"{name}: vertical speed not varied enough")
        if d is not None:
            for a, axis in enumerate("xy"):
                est = (d.x_over_mass, d.y_over_mass)[a]
                add(f"drag_over_mass_{axis}", est.value, est.sigma, d.identified[a],
                    f"{name}: speed RMS {d.speed_rms_m_s[a]:.2f} m/s" if d.identified[a] else
                    f"{name}: {d.speed_rms_m_s[a]:.2f} m/s RMS speed, not enough to fit")
    return {k: _combine(v) for k, v in keys.items()}


def poor_fits(logs: list[LogFit]) -> list[str]:
    """Why the fit is poor, one line each (empty: not poor)."""
    out = []
    for lf in logs:
        name = Path(lf.data.source).name
        if lf.rotation is not None:
            for a in lf.rotation.axes.values():
                if a.poor:
                    out.append(f"{name}: {a.axis} rate VAF {a.vaf:.2f} < {fits.MIN_VAF}")
        t = lf.thrust
        if t is not None and t.r2 < MIN_THRUST_R2 and t.thrust_over_mass.relative < 0.05 and (
                t.curve is not None or t.drag_z_identified):
            out.append(f"{name}: specific force R2 {t.r2:.2f} < {MIN_THRUST_R2}")
    return out


def identify(paths: list[Path], base: str | None = None, mass_kg: float | None = None,
             name: str = "identified", force: bool = False, seed: int = 0
             ) -> IdentificationResult:
    """Fit a profile to the logs (module docstring).

    Raises:
        IdentificationError: one line, for every refusal.
    """
    datas = [load_identification_data(Path(p)) for p in paths]
    return identify_data(datas, base, mass_kg, name, force, seed)


def identify_data(datas: list[IdentificationData], base: str | VehicleProfile | None = None,
                  mass_kg: float | None = None, name: str = "identified", force: bool = False,
                  seed: int = 0) -> IdentificationResult:
    """:func:`identify` on logs already read (``base`` may also be a profile)."""
    paths = [d.source for d in datas]
    if isinstance(base, VehicleProfile):
        base_profile, base_how = base, f"profile {base.name!r}"
    else:
        base_profile, base_how = resolve_base(base, datas[0])
    if base_profile.rotors is None:
        raise IdentificationError(f"base profile {base_profile.name!r} has no rotors")
    logs = [fit_log(d, base_profile, seed=seed) for d in datas]
    poor = poor_fits(logs)
    if poor and not force:
        raise IdentificationError("the fit is poor (" + "; ".join(poor) + "): no vehicle file "
                                  "written (--force writes it, marked as poor)")
    mass = base_profile.mass_kg if mass_kg is None else float(mass_kg)
    ratios = _ratios(logs, base_profile)
    n = base_profile.rotors.count
    alloc = log_allocation(datas[0].parameters, n)
    windows = "; ".join(f"{Path(lf.data.source).name} " + ", ".join(
        f"{a:.1f}-{b:.1f} s" for a, b in lf.rotation.grid.spans_s) for lf in logs)
    source = (f"identified by rcac-companion identify from {', '.join(Path(p).name for p in paths)}"
              f" (windows {windows}); base {base_how}; mass {mass:g} kg "
              f"{'given (--mass)' if mass_kg is not None else 'from the base (not observed)'}"
              + ("; POOR FIT written with --force: " + "; ".join(poor) if poor else ""))
    try:
        profile, fields = build_profile(base_profile, name, mass, mass_kg is not None, ratios,
                                        alloc, source)
    except VehicleError as exc:
        raise IdentificationError(f"the fitted numbers make no valid profile ({exc})") from None
    env = logs[0].environment
    header = [f"logs: {', '.join(str(p) for p in paths)}", f"windows: {windows}",
              f"base: {base_how}",
              f"mass: {mass:g} kg " + ("(--mass)" if mass_kg is not None else
                                       "(from the base: not observable from a flight)"),
              "observable: ratios only (thrust/mass, torque per unit/inertia, damping/inertia, "
              "drag/mass); inertia from the base's geometry and the given mass",
              f"environment for validate --against: --environment {env.environment} "
              f"(loop delay {env.loop_delay_s * 1e3:.0f} ms, gyro filter "
              f"{env.gyro_cutoff_hz or 'unknown'} Hz)"]
    header += [f"  {note}" for note in env.notes]
    if poor:
        header.insert(0, "POOR FIT, written with --force: " + "; ".join(poor))
    profile = dataclasses.replace(profile, provenance=provenance_table(
        header, fields, logs=[str(p) for p in paths],
        windows_s={Path(lf.data.source).name: [list(w) for w in lf.rotation.grid.spans_s]
                   for lf in logs},
        base=base_how, mass_kg=mass, mass_from="--mass" if mass_kg is not None else "base",
        environment=env.environment, poor_fit=poor or None, forced=bool(poor)))
    text = profile_toml(profile, header, fields)
    given = {"mass_kg": mass, "mass_from": "--mass" if mass_kg is not None else "base",
             "base": base_how}
    not_identified = [f.key for f in fields if f.status == "not identified"]
    return IdentificationResult(profile, fields, logs, text, poor, given, not_identified)
