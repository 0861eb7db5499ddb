"""The 18 physical P-PI gains <-> PX4 parameters.

PX4's cascade (reference/px4.md section 2), per axis, K the outer P, P and I the inner
(velocity or rate) PI in physical units (m K_vp and m K_vi outer; tau_unit K_r P_r and
tau_unit K_r I_r inner), for a constant setpoint:

    PX4: u = P (K e - y') + I int(K e - y')      = (P K + I) e - P y' + I K int(e)
    law: u = k_p1 e + k_p2 (k_p1 e - y') + k_i int(k_p1 e - y')
           = (k_p1 (1 + k_p2) + k_i) e - k_p2 y' + k_i k_p1 int(e)

(the ``int(-y')`` terms are ``-(y - y0) = e - e0``). Three mappings:

- ``one-to-one``: K = k_p1, P = k_p2, I = k_i. The law's direct term k_p1 e has no PX4
  path: most of the learned stiffness is lost.
- ``structure-aware`` (px4.md): P = k_p2, I = k_i, K = k_p1 (1 + k_p2) / k_p2, so that
  P K = k_p1 (1 + k_p2): proportional and damping parts exact, the integral-of-error
  coefficient becomes k_i K (instead of k_i k_p1), 1/k_p2 times larger.
- ``matched`` (default): P = k_p2 and K, I solved so that all three coefficients agree:
  P K + I = k_p1 (1 + k_p2) + k_i and I K = k_i k_p1, i.e. the larger root of
  k_p2 K^2 - (k_p1 (1 + k_p2) + k_i) K + k_i k_p1 = 0. For a constant setpoint the PX4
  cascade is then the learned law itself (up to PX4's limits, filters and D terms). It is the
  default because it flies closest to the learned law (docs/transfer.md); structure-aware
  went unstable where k_p2 is small (its integral term grows by 1/k_p2).

The law's numbers are SI (the ``1 +`` adds N/(m/s) to a pure number): the mapping is only
meaningful for gains in SI units, which gains files guarantee.

PX4 shares x and y (MPC_XY_*): the x/y policy is the mean of the two physical gains by
default (or ``x`` / ``y``), and the relative difference discarded is reported. The 18 gains
become 15 PX4 values, plus MC_*RATE_K = 1 which the mapping assumes and the D gains at
their minimum (the law has no D term; PX4's default rate D, acting on the measured angular
acceleration like extra inertia, grew an oscillation on the lightly damped learned roll
loop: docs/transfer.md).

Every value is checked against its PX4 range: refused by default, or with ``clamp``
brought into range *compensated*: when the inner P of a pair must move, K is rescaled so
that the stiffness P K and the integral coefficient I K stay (only the damping changes);
when K must move, P and I are rescaled the same way; what still lies outside is clamped.
Every change is reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rcac_companion.errors import Choice, RcacError
from sim.px4_parameters import PX4_PARAMETERS, px4_defaults
from sim.vehicle_profile import VehicleProfile


class Mapping(Choice):
    MATCHED = "matched"
    STRUCTURE_AWARE = "structure-aware"
    ONE_TO_ONE = "one-to-one"


XY_POLICIES = ("mean", "x", "y")


class ParameterRangeError(RcacError):
    """A mapped value lies outside its PX4 parameter's range (and clamping was not asked)."""


@dataclass(frozen=True)
class Px4Mapping:
    """Mapped PX4 parameters and what the mapping had to change.

    Attributes:
        values: PX4 name -> value (the 15 mapped gains and MC_*RATE_K).
        unclamped: the values before any clamping.
        clamped: names whose value the clamping changed (directly or to compensate).
        xy_discarded: per gain, |x - y| / mean(|x|, |y|) of the physical gains.
        mapping: which mapping; xy_policy: how x and y were combined.
        notes: clamp lines (CLAMPED ...) and other remarks, in order.
    """

    values: dict[str, float]
    unclamped: dict[str, float]
    clamped: tuple[str, ...]
    xy_discarded: dict[str, float]
    mapping: Mapping
    xy_policy: str
    notes: list[str] = field(default_factory=list)
    margin_limited: tuple[str, ...] = ()

    def report(self) -> list[str]:
        """Human-readable lines: clamps (with their compensation), the x/y difference
        discarded, notes."""
        lines = []
        for gain, diff in self.xy_discarded.items():
            if diff > 0.0:
                lines.append(f"x/y {gain}: PX4 shares x and y; {self.xy_policy} used, "
                             f"{100 * diff:.1f}% difference discarded")
        return self.notes + lines


def torque_per_unit(vehicle: VehicleProfile) -> tuple[float, float, float]:
    """Body torque [N m] per normalized PX4 roll, pitch, yaw unit for this vehicle: what PX4
    really produces per unit, i.e. the vehicle's physical effectiveness times the mixer PX4
    builds from its own allocation settings (the profile's CA_* geometry and KM, or the
    physical ones when the profile gives none), times the full thrust of one rotor
    (:meth:`sim.vehicle_profile.Rotors.torque_per_unit_nm`)."""
    if vehicle.rotors is None:
        raise RcacError(f"vehicle {vehicle.name!r} has no rotor data: no PX4 mapping")
    return vehicle.rotors.torque_per_unit_nm()


def _combine_xy(gains: np.ndarray, policy: str) -> tuple[np.ndarray, dict[str, float]]:
    if policy not in XY_POLICIES:
        raise RcacError(f"unknown x/y policy {policy!r}; choices: {', '.join(XY_POLICIES)}")
    x, y = gains[0], gains[1]
    xy = {"mean": 0.5 * (x + y), "x": x, "y": y}[policy]
    scale = 0.5 * (np.abs(x) + np.abs(y))
    diff = np.where(scale > 0, np.abs(x - y) / np.where(scale > 0, scale, 1.0), 0.0)
    return xy, {g: float(d) for g, d in zip(("k_p1", "k_p2", "k_i"), diff)}


def _loop_to_px4(kp1: float, kp2: float, ki: float, mapping: Mapping, notes: list[str],
                 loop: str) -> tuple[float, float, float]:
    """(K, P, I) of PX4's cascade, P and I in the law's physical units."""
    if mapping is Mapping.ONE_TO_ONE:
        return kp1, kp2, ki
    if kp2 <= 0.0:
        raise RcacError(f"{loop}: the {mapping.value} mapping needs k_p2 > 0, got {kp2:g}")
    if mapping is Mapping.MATCHED:
        s = kp1 * (1.0 + kp2) + ki
        disc = s * s - 4.0 * kp2 * ki * kp1
        if disc >= 0.0 and s > 0.0:
            k = (s + math.sqrt(disc)) / (2.0 * kp2)
            return k, kp2, ki * kp1 / k
        notes.append(f"{loop}: no matched solution (discriminant {disc:.3g}); "
                     "used structure-aware")
    return kp1 * (1.0 + kp2) / kp2, kp2, ki


def _loop_from_px4(k: float, p: float, i: float, mapping: Mapping,
                   loop: str = "") -> tuple[float, float, float]:
    """Inverse of :func:`_loop_to_px4`: (k_p1, k_p2, k_i)."""
    if mapping is Mapping.ONE_TO_ONE:
        return k, p, i
    if mapping is Mapping.STRUCTURE_AWARE:
        return k * p / (1.0 + p), p, i
    # (1 + p) k_p1^2 - (p k + i) k_p1 + i k = 0; keep the root that maps forward onto k
    b = p * k + i
    disc = b * b - 4.0 * (1.0 + p) * i * k
    if disc < 0.0:
        raise RcacError(f"{loop}: PX4's (P {k:.4g}, rate P {p:.4g}, rate I {i:.4g}) has no "
                        "matched equivalent in the learned law (its integral is too large "
                        "for its stiffness); use the structure-aware or one-to-one mapping")
    best, err = None, math.inf
    root = math.sqrt(disc)
    for kp1 in ((b + root) / (2.0 * (1.0 + p)), (b - root) / (2.0 * (1.0 + p))):
        if kp1 == 0.0:
            continue
        ki = i * k / kp1
        again = _loop_to_px4(kp1, p, ki, Mapping.MATCHED, [], "")[0]
        if abs(again - k) < err:
            best, err = (kp1, p, ki), abs(again - k)
    return best


_PAIRS = (  # (K, P, I) parameter names and the physical unit of P and I
    ("MPC_XY_P", "MPC_XY_VEL_P_ACC", "MPC_XY_VEL_I_ACC"),
    ("MPC_Z_P", "MPC_Z_VEL_P_ACC", "MPC_Z_VEL_I_ACC"),
    ("MC_ROLL_P", "MC_ROLLRATE_P", "MC_ROLLRATE_I"),
    ("MC_PITCH_P", "MC_PITCHRATE_P", "MC_PITCHRATE_I"),
    ("MC_YAW_P", "MC_YAWRATE_P", "MC_YAWRATE_I"),
)


NO_DERIVATIVE = ("MC_ROLLRATE_D", "MC_PITCHRATE_D", "MC_YAWRATE_D", "MPC_XY_VEL_D_ACC",
                 "MPC_Z_VEL_D_ACC")
"""D gains the mapping sets to their minimum (MPC_XY_VEL_D_ACC cannot go below 0.1)."""


def _units(vehicle: VehicleProfile) -> tuple[float, ...]:
    """Physical units of P and I per pair: mass [kg] outer, torque per unit [N m] inner."""
    m = vehicle.mass_kg
    return (m, m, *torque_per_unit(vehicle))


def _clamp_compensated(values: dict[str, float], changes: list[str]) -> dict[str, float]:
    v = dict(values)

    def move(name: str, new: float, why: str) -> None:
        changes.append(f"CLAMPED {name}: {v[name]:.6g} -> {new:.6g} {why}")
        v[name] = new

    for k_name, p_name, i_name in _PAIRS:
        pk, pp, pi = (PX4_PARAMETERS[n] for n in (k_name, p_name, i_name))
        p_new = pp.clamp(v[p_name])
        if p_new != v[p_name] and p_new > 0.0:
            scale = v[p_name] / p_new
            move(p_name, p_new, f"(range [{pp.minimum}, {pp.maximum}] {pp.unit})")
            move(k_name, v[k_name] * scale, f"to keep the stiffness {p_name} x {k_name}")
            move(i_name, v[i_name] / scale, f"to keep the integral {k_name} x {i_name}")
        k_new = pk.clamp(v[k_name])
        if k_new != v[k_name] and k_new > 0.0:
            scale = v[k_name] / k_new
            move(k_name, k_new, f"(range [{pk.minimum}, {pk.maximum}] {pk.unit})")
            move(p_name, v[p_name] * scale, f"to keep the stiffness {p_name} x {k_name}")
            move(i_name, v[i_name] * scale, f"to keep the integral {k_name} x {i_name}")
        for name, p in ((k_name, pk), (p_name, pp), (i_name, pi)):
            if not p.in_range(v[name]):
                move(name, p.clamp(v[name]), f"(range [{p.minimum}, {p.maximum}] {p.unit}; "
                     "no compensation left)")
    return v


def gains_to_px4(gains, vehicle: VehicleProfile, mapping: Mapping = Mapping.MATCHED,
                 xy_policy: str = "mean", clamp: bool = False) -> Px4Mapping:
    """Map (6, 3) SI gains to PX4 parameters for ``vehicle``.

    Raises:
        ParameterRangeError: a value is outside its PX4 range and ``clamp`` is False (the
            message lists every such value).
    """
    g = np.asarray(gains, dtype=float).reshape(6, 3)
    if not np.all(np.isfinite(g)):
        raise RcacError("gains must be finite")
    xy, discarded = _combine_xy(g, xy_policy)
    loops = (("xy", xy), ("z", g[2]), ("roll", g[3]), ("pitch", g[4]), ("yaw", g[5]))
    notes: list[str] = []
    raw: dict[str, float] = {}
    for (name, row), names, unit in zip(loops, _PAIRS, _units(vehicle)):
        k, p, i = _loop_to_px4(*row, mapping, notes, name)
        raw[names[0]], raw[names[1]], raw[names[2]] = float(k), float(p / unit), float(i / unit)
    for rate in ("MC_ROLLRATE_K", "MC_PITCHRATE_K", "MC_YAWRATE_K"):
        raw[rate] = 1.0
    # The law has no D term: PX4's D (on measured angular or linear acceleration) acts like
    # extra inertia and, on a lightly damped learned loop, grew an oscillation (docs).
    for name in NO_DERIVATIVE:
        raw[name] = PX4_PARAMETERS[name].minimum
    bad = [f"{n} = {v:.6g} outside [{PX4_PARAMETERS[n].minimum}, {PX4_PARAMETERS[n].maximum}] "
           f"{PX4_PARAMETERS[n].unit}" for n, v in raw.items() if not PX4_PARAMETERS[n].in_range(v)]
    changes: list[str] = []
    if bad and not clamp:
        raise ParameterRangeError(
            f"{len(bad)} mapped value(s) outside PX4 ranges (use --clamp to bring them into "
            f"range, compensated and reported): " + "; ".join(bad))
    values = _clamp_compensated(raw, changes) if bad else dict(raw)
    clamped = tuple(n for n in values if values[n] != raw[n])
    notes.append("D terms set to their PX4 minimum (the learned law has none): "
                 + ", ".join(f"{n} = {values[n]:g}" for n in NO_DERIVATIVE))
    notes.append(f"yaw: PX4 runs MC_YAW_P / MC_YAW_WEIGHT on a de-weighted error; the "
                 f"effective small-angle yaw gain is MC_YAW_P = {values['MC_YAW_P']:.4g}")
    return Px4Mapping(values, raw, clamped, discarded, mapping, xy_policy, changes + notes)


def sign_warnings(mapped: Px4Mapping) -> list[str]:
    """One WARNING line per mapped value whose sign the clamping reversed, saying what that
    does to the loop. PX4's gain ranges hold no negative values, so a negative learned value
    can only be clamped to a positive one (e.g. MPC_Z_VEL_I_ACC -0.0144 -> 0.2, PX4's
    minimum). Warned, not refused: PX4 cannot store the learned sign at all, the reversed
    integral is the direction that removes a constant offset, and validate flies (and
    scores) exactly the clamped values."""
    lines = []
    for name, value in mapped.values.items():
        before = mapped.unclamped.get(name, value)
        if not before * value < 0.0:
            continue
        p = PX4_PARAMETERS[name]
        integral = name.endswith(("_I", "_I_ACC"))
        what = ("integral action" if integral else "proportional (damping) action"
                if name.endswith(("RATE_P", "_VEL_P_ACC")) else "outer-loop stiffness")
        line = (f"WARNING {name}: --clamp reversed its sign, {before:.6g} -> {value:.6g} "
                f"(PX4's range [{p.minimum}, {p.maximum}] {p.unit} holds no value of the "
                f"learned sign): the {what} of this loop now acts against the learned law's.")
        if integral:
            line += (" The learned law's negative integral slowly pushed the loop away from a "
                     "constant offset (a slow unstable pole); PX4's positive one pulls it out "
                     f"(e.g. a hover-thrust error) at {value:g}"
                     + (", the weakest PX4 allows." if value == p.minimum else "."))
        lines.append(line + " The flown loop is not the learned one; `rcac-companion "
                     "validate` flies these clamped values.")
    return lines


DEFAULT_PHASE_MARGIN_DEG = 45.0


def with_phase_margin(mapped: Px4Mapping, vehicle: VehicleProfile, environment=None,
                      min_phase_margin_deg: float = DEFAULT_PHASE_MARGIN_DEG) -> Px4Mapping:
    """The mapping with each attitude P lowered where its attitude loop would have less than
    ``min_phase_margin_deg`` of phase margin on ``vehicle`` in ``environment`` (default: the
    target's default), as :func:`rcac_companion.transfer.loop_margins.enforce_phase_margin` does; 0
    turns the check off. Every change is a MARGIN line of the report."""
    import dataclasses

    from rcac_companion.transfer.loop_margins import enforce_phase_margin
    from sim.environment import TargetEnvironment

    if not min_phase_margin_deg > 0.0:
        return mapped
    values, notes = enforce_phase_margin(mapped.values, vehicle,
                                         environment or TargetEnvironment(),
                                         min_phase_margin_deg)
    changed = tuple(n for n in values if values[n] != mapped.values[n])
    return dataclasses.replace(mapped, values=values, notes=notes + mapped.notes,
                               margin_limited=changed)


def px4_to_gains(values: dict[str, float], vehicle: VehicleProfile,
                 mapping: Mapping = Mapping.MATCHED) -> np.ndarray:
    """Inverse of :func:`gains_to_px4` (x = y): (6, 3) SI gains from PX4 parameters.

    Rate gains are taken in PX4's parallel form, K_r P_r and K_r I_r."""
    out = np.empty((6, 3))
    rows = []
    for names, unit, loop in zip(_PAIRS, _units(vehicle), ("xy", "z", "roll", "pitch", "yaw")):
        k_rate = values.get(names[1].removesuffix("_P") + "_K", 1.0) \
            if names[1].startswith("MC_") else 1.0
        rows.append(_loop_from_px4(values[names[0]], unit * k_rate * values[names[1]],
                                   unit * k_rate * values[names[2]], mapping, loop))
    out[0] = out[1] = rows[0]
    out[2:] = rows[1:]
    return out


def px4_physical(values: dict[str, float], vehicle: VehicleProfile) -> dict[str, float]:
    """PX4's own gains in physical units: velocity P [N s/m], I [N/m] per axis pair;
    rate P [N m s/rad], I [N m/rad] per axis; position and attitude P [1/s] unchanged."""
    out = {}
    for names, unit in zip(_PAIRS, _units(vehicle)):
        k_rate = values.get(names[1].removesuffix("_P") + "_K", 1.0) \
            if names[1].startswith("MC_") else 1.0
        out[names[0]] = values[names[0]]
        out[names[1]] = unit * k_rate * values[names[1]]
        out[names[2]] = unit * k_rate * values[names[2]]
    return out


def write_qgc_params(values: dict[str, float], path, vehicle_name: str, comment: str = "",
                     types: dict[str, str] | None = None) -> None:
    """QGroundControl ``.params`` file (tab-separated: vehicle id, component id, name, value,
    MAV_PARAM_TYPE: 9 REAL32, 6 INT32). Types come from ``types`` or the PX4 table (REAL32 if
    unknown); REAL32 values are written as the float32 PX4 stores."""
    lines = [
        "# Onboard parameters for Vehicle 1",
        "#",
        "# Stack: PX4 Pro",
        "# Vehicle: Multi-Rotor",
        f"# Written by rcac-companion for vehicle profile {vehicle_name!r}",
    ]
    if comment:
        lines += [f"# {c}" for c in comment.splitlines()]
    lines += ["#", "# Vehicle-Id Component-Id Name Value Type"]
    for name in sorted(values):
        kind = (types or {}).get(name) or (PX4_PARAMETERS[name].mav_type
                                           if name in PX4_PARAMETERS else "REAL32")
        if kind == "INT32":
            lines.append(f"1\t1\t{name}\t{int(values[name])}\t6")
        else:
            lines.append(f"1\t1\t{name}\t{float(np.float32(values[name]))!r}\t9")
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


QGC_TYPES = {"9": "REAL32", "6": "INT32"}


def read_qgc_params_typed(path) -> tuple[dict[str, float], dict[str, str]]:
    """Read a QGroundControl ``.params`` file: ``(name -> value, name -> "REAL32"|"INT32")``.
    Malformed lines, non-finite values and other types are refused naming the line."""
    values, types = {}, {}
    try:
        with open(path, encoding="utf-8") as f:
            lines = f.readlines()
    except UnicodeDecodeError:
        raise RcacError(f"{path}: not a text .params file (not UTF-8)") from None
    except OSError as exc:
        raise RcacError(f"{path}: cannot read: {exc.strerror}") from None
    for n, line in enumerate(lines, 1):
        if not line.strip() or line.startswith("#"):
            continue
        parts = line.rstrip("\r\n").split("\t")
        if len(parts) != 5:
            raise RcacError(f"{path}:{n}: expected 5 tab-separated fields (vehicle, component, "
                            "name, value, type)")
        name, text, kind = parts[2], parts[3], parts[4]
        if kind not in QGC_TYPES:
            raise RcacError(f"{path}:{n}: {name}: type {kind} is not 9 (REAL32) or 6 (INT32)")
        try:
            value = float(text)
        except ValueError:
            raise RcacError(f"{path}:{n}: {name}: {text!r} is not a number") from None
        if not math.isfinite(value):
            raise RcacError(f"{path}:{n}: {name} = {text}: not finite")
        values[name], types[name] = value, QGC_TYPES[kind]
    if not values:
        raise RcacError(f"{path}: no parameters in the file")
    return values, types


def read_qgc_params(path) -> dict[str, float]:
    """Read a QGroundControl ``.params`` file back (comments skipped)."""
    return read_qgc_params_typed(path)[0]


PM_TABLE_SLACK_DEG = 1.0
"""The learning's margin tables hold this much more phase margin than the mapping's margin
step asks for, so that the table's grid and interpolation never leave a loop just under it."""
PM_GRID = (24, 12)
"""Points of the margin tables: rate P (log-spaced over PX4's range) x rate I (linear)."""


MIN_RATE_DAMPING = 0.5
"""--px4-ready keeps the roll and pitch rate P at least this fraction of PX4's default: with
the rate P at PX4's minimum (0.01) the attitude loop of sih-quadx crossed over at 0.28 Hz with
its 45-deg margin intact, below the position loop's needs, and the helix flew 9x the
baseline's error (docs/learning.md)."""


def px4_feasible_set(vehicle: VehicleProfile, environments=None,
                     min_phase_margin_deg: float = DEFAULT_PHASE_MARGIN_DEG,
                     min_rate_damping: float = MIN_RATE_DAMPING):
    """The PX4-feasible set of the 18 gains on ``vehicle`` for ``learn --px4-ready``
    (:class:`rcac_companion.learning.px4_ready.Px4FeasibleSet`): PX4's ranges of the 15
    mapped values through the matched mapping, the sign of every integral gain (PX4's
    ranges hold no negative one), and, for roll and pitch, the attitude loops' phase margin
    on the vehicle with its motor lag in every one of ``environments`` (name -> environment;
    default: the target's default, as ``fly`` enforces it), as :func:`with_phase_margin`
    enforces it (0: no margin), and the roll and pitch rate P at least ``min_rate_damping``
    times PX4's default for the airframe (the cascade's separation; 0: PX4's minimum).

    Raises:
        RcacError: the vehicle has no rotors (no torque per unit, no motor lag), or PX4's
            ranges leave a loop no feasible gain (one line naming the loop).
    """
    from rcac_companion.learning import px4_ready as pr
    from rcac_companion.transfer.loop_margins import attitude_gain_limits
    from sim.environment import TargetEnvironment

    if vehicle.rotors is None:
        raise RcacError(f"vehicle {vehicle.name!r} has no actuator dynamics (no [rotors] "
                        "table): --px4-ready needs its torque per PX4 unit and motor lag")
    if environments is None:
        environments = {"default": TargetEnvironment()}
    rows = np.zeros((5, pr.ROW_SIZE))
    tables = []
    notes = []
    for r, (names, unit, pair) in enumerate(zip(_PAIRS, _units(vehicle), pr.PAIRS)):
        pk, pp, pi = (PX4_PARAMETERS[n] for n in names)
        row = rows[r]
        inset = 1.0 + pr.INSET
        row[pr.R_K0] = pk.minimum * inset
        row[pr.R_K1] = pk.maximum / inset
        p0 = pp.minimum if pp.minimum > 0.0 else 1e-6 * pp.maximum
        if pair in ("roll", "pitch") and min_rate_damping > 0.0:
            p0 = max(p0, min_rate_damping * px4_defaults(vehicle.px4_airframe)[names[1]])
        row[pr.R_P0] = unit * p0 * inset
        row[pr.R_P1] = unit * pp.maximum / inset
        row[pr.R_I0] = unit * pi.minimum * inset
        row[pr.R_I1] = math.inf if pi.maximum is None else unit * pi.maximum / inset
        row[pr.R_UNIT] = unit
        row[pr.R_TABLE] = -1.0
        if pair in ("roll", "pitch") and min_phase_margin_deg > 0.0:
            gp = np.geomspace(row[pr.R_P0] / unit, row[pr.R_P1] / unit, PM_GRID[0])
            i_hi = row[pr.R_K1] * pr.image_factor.py_func(row[pr.R_P1]) / unit
            if math.isfinite(row[pr.R_I1]):
                i_hi = min(i_hi, row[pr.R_I1] / unit)
            i_hi = max(i_hi, 1e-9)
            gi = np.linspace(0.0, i_hi, PM_GRID[1])
            d_min = PX4_PARAMETERS[names[1].removesuffix("_P") + "_D"].minimum
            table = np.full((PM_GRID[0], PM_GRID[1]), np.inf)
            for env in environments.values():
                table = np.minimum(table, attitude_gain_limits(
                    pair, vehicle, env, gp, gi, min_phase_margin_deg + PM_TABLE_SLACK_DEG,
                    rate_d=d_min))
            row[pr.R_TABLE] = len(tables)
            row[pr.R_GP0], row[pr.R_GP1], row[pr.R_GI1] = gp[0], gp[-1], i_hi
            tables.append(table)
    kmax = np.ascontiguousarray(np.log(np.array(tables)) if tables else np.zeros((1, 1, 1)))
    # an anchor per loop: a feasible point of the largest damping, K midway up its range
    lo, hi = 1.0 + 2.0 * pr.INSET, 1.0 - 2.0 * pr.INSET
    for r, (names, pair) in enumerate(zip(_PAIRS, pr.PAIRS)):
        row = rows[r]
        best = None
        for p in np.geomspace(row[pr.R_P1] * hi, row[pr.R_P0] * lo, 48):
            g = pr.image_factor.py_func(p) * (1.0 - 3.0 * pr.INSET)
            i = row[pr.R_I0] * lo
            k_up = min(row[pr.R_K1], pr.margin_limit.py_func(row, kmax, p, i)) * hi
            k = max(row[pr.R_K0] * lo, i / g if g > 0 else math.inf)
            k = max(k, min(k_up, 0.5 * (row[pr.R_K0] + row[pr.R_K1])))
            if k <= k_up and pr.feasible_px4.py_func(row, kmax, k, p, i):
                best = (k, p, i)
                break
        if best is None:
            raise RcacError(
                f"--px4-ready: PX4's ranges leave the {pair} loop no feasible gain on "
                f"{vehicle.name} ({names[0]} in [{PX4_PARAMETERS[names[0]].minimum}, "
                f"{PX4_PARAMETERS[names[0]].maximum}], {names[1]} in "
                f"[{PX4_PARAMETERS[names[1]].minimum}, {PX4_PARAMETERS[names[1]].maximum}], "
                f"{names[2]} >= {PX4_PARAMETERS[names[2]].minimum}"
                + (f", a {min_phase_margin_deg:g} deg attitude phase margin"
                   if row[pr.R_TABLE] >= 0 else "") + ")")
        row[pr.R_AK], row[pr.R_AP], row[pr.R_AI] = best
    notes.append("matched mapping; ranges of PX4 " + "v1.15 (sim.px4_parameters), taken "
                 f"{pr.INSET:g} inside; attitude phase margin {min_phase_margin_deg:g} deg "
                 f"(+{PM_TABLE_SLACK_DEG:g}) in {', '.join(environments)}")
    return pr.Px4FeasibleSet(rows, kmax, vehicle.name, min_phase_margin_deg,
                             tuple(environments), tuple(notes))


def learning_setup(hp, vehicle, plant_kind: str = "vehicle", environment: str | None = None,
                   px4_ready: bool = False, min_phase_margin_deg: float = 45.0,
                   lags: str = "lumped"):
    """``(hyperparameters, plant, feasible set)`` of learn's options: the ideal model for a
    profile without rotors (``plant`` None), the vehicle's actuators, limits and the
    environment's lags for one with them (``lags``: ``lumped`` into the rotor lag, or
    ``separate`` states), and for ``px4_ready`` the PX4-feasible set whose
    margin holds in the default environment (as ``fly`` checks it) and in ``environment``.
    A mode that needs actuator dynamics the profile lacks is one line (RcacError)."""
    from rcac_companion.learning.vehicle_plant import (
        LearningPlant,
        delays_of,
        with_vehicle_limits,
    )

    has_rotors = vehicle.rotors is not None
    needs = [flag for flag, on in (("--px4-ready", px4_ready),
                                   (f"--environment {environment}", environment is not None))
             if on]
    if needs and not has_rotors:
        raise RcacError(f"vehicle {vehicle.name!r} has no actuator dynamics (no [rotors] "
                        f"table: motor time constant, thrust curve, saturation), which "
                        f"{' and '.join(needs)} need: give --vehicle x500, sih-quadx or your "
                        "own profile (rcac-companion identify)")
    if px4_ready and plant_kind != "vehicle":
        raise RcacError("--px4-ready learns on the vehicle: it cannot be combined with "
                        "--plant ideal")
    delays = None
    envs = {}
    if environment is not None:
        env = environment_named(environment)
        delays = delays_of(env, environment)
        envs[environment] = env
    if not has_rotors or (plant_kind == "ideal" and delays is None):
        return hp, None, None
    plant = LearningPlant(vehicle, actuators=plant_kind == "vehicle", delays=delays,
                          lumped=lags == "lumped")
    if plant.actuators:
        hp = with_vehicle_limits(hp, vehicle)
    feasible = None
    if px4_ready:
        feasible = px4_feasible_set(vehicle, {"default": environment_named("default")} | envs,
                                    min_phase_margin_deg)
    return hp, plant, feasible


def px4_ready_check(gains, vehicle, feasible, environment: str | None) -> dict:
    """What the mapping, as ``fly`` and ``validate`` apply it, still changes in a --px4-ready
    run's gains (goal: nothing): values out of range, and the margin step in the default and
    the given environment."""
    changed: list[str] = []
    try:
        mapped = gains_to_px4(gains, vehicle)
    except ParameterRangeError as exc:
        return {"in_feasible_set": feasible.contains(gains), "changed": [str(exc)]}
    for name in dict.fromkeys(["default", environment or "default"]):
        after = with_phase_margin(mapped, vehicle, environment_named(name),
                                  feasible.min_phase_margin_deg)
        changed += [f"{n} ({name} environment margin step): {mapped.values[n]:.6g} -> "
                    f"{after.values[n]:.6g}" for n in after.margin_limited]
    return {"in_feasible_set": feasible.contains(gains), "changed": changed,
            "parameters": mapped.values}


def mapping_changes(gains, vehicle, environment=None) -> list[str]:
    """The PX4 names whose value the mapping, as ``fly --clamp`` and ``validate`` apply it
    (clamped into range with compensation, signs reversed, the attitude margin step in
    ``environment``, default the target's), changes from the learned law's equivalent."""
    mapped = with_phase_margin(gains_to_px4(gains, vehicle, clamp=True), vehicle, environment)
    return list(dict.fromkeys([*mapped.clamped, *mapped.margin_limited]))


def environment_named(name: str):
    """A named target environment (:data:`sim.environment.ENVIRONMENTS`); one line if unknown."""
    from sim.environment import ENVIRONMENTS

    if name not in ENVIRONMENTS:
        raise RcacError(f"unknown environment {name!r}; choices: {', '.join(ENVIRONMENTS)}")
    return ENVIRONMENTS[name]
