"""CT-RCAC hyperparameters of the six loops, and the controller options they were tuned with.

A hyperparameter file (TOML) gives, for each loop, G_f(s) as numerator/denominator
coefficients, R_z, and either ``r_theta`` (R_theta, scalar or three diagonal entries) or the
paper's ``p0`` column. How ``p0`` is read is stated once per file in ``p0_reading``:

- ``"r_theta"``: R_theta = p0 (this project's reading of the paper's table; see the docs);
- ``"covariance"``: P(0) = p0 I, so R_theta = 1 / p0 (the literal reading; with the paper's
  numbers it diverges within 0.03 s, see docs/learning.md).

``p0_reading = "covariance"`` with a loop that gives ``r_theta`` is refused: the reading
applies only to ``p0`` and would be recorded in the gains file's provenance although it
changed nothing there.

Sane bounds, checked on load with the file and key named: R_z, R_theta and p0 (so R_theta in
either reading) within [1e-12, 1e12] (:data:`WEIGHT_RANGE`; the presets and the default
search space use 1e-5 to 1e6); G_f of order at most 6 with every pole within 1e3 rad/s of
the origin (:data:`MAX_FILTER_ORDER`, :data:`MAX_POLE_RAD_S`; the paper's are 0.5 to 3 rad/s):
the adaptive step shrinks to about 3/|pole| (measured: a pole at 1e5 rad/s took 30,000
recorded steps per second of run, so 3e6 steps and about 2.5 GB of record for 100 s).

The ``[controller]`` table holds :class:`~rcac_companion.learning.controller.ControllerOptions`
(the law, including the inner loops' units: ``inner_angle_unit = "rad" | "deg"``,
``inner_rates = "euler" | "body"``, ``inner_torque_scale = s`` or ``[sx, sy, sz]``, and
the outer loops' ``outer_force_scale`` the same way); the
optional ``[setup]`` table holds :class:`~rcac_companion.learning.setup.LearningSetup` (the
learning run's start and RCAC reading: ``initial_euler_deg = [roll, pitch, yaw]``,
``yaw_step_deg``, ``yaw_step_s``, ``minimizer = "exact" | "printed"``,
``performance = "y-r" | "r-y"``). Both tables' defaults are this
project's run; docs/reproduction.md tests each field against the paper's gain table.

Presets shipped with the package: ``default`` (meets the learning thresholds), ``paper``
(the paper's table, p0 read as R_theta), ``paper-literal`` (p0 read as P(0)) and
``paper-reproduction`` (the closest setup to the paper's gain table that
docs/reproduction.md found).
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from rcac_companion.errors import HyperparameterError
from rcac_companion.gains import LOOPS
from rcac_companion.learning.controller import (
    INNER_ANGLE_UNITS,
    ControllerOptions,
    InnerRates,
    ThrustMode,
)
from sim.toml_fields import REQUIRED, Fields, read_toml

__all__ = ["HyperparameterError", "Hyperparameters", "LoopHyperparameters", "PRESETS",
           "controller_options", "filter_arrays", "load_hyperparameters", "preset_path"]
from rcac_companion.learning.rcac import realize_filter
from rcac_companion.learning.setup import MINIMIZERS, PERFORMANCES, LearningSetup

PRESETS = ("default", "paper", "paper-literal", "paper-reproduction", "px4-ready")
P0_READINGS = ("r_theta", "covariance")
WEIGHT_RANGE = (1e-12, 1e12)
"""Sane bounds of R_z, R_theta and p0 (module docstring)."""
MAX_FILTER_ORDER = 6
MAX_POLE_RAD_S = 1e3
"""G_f: highest order and largest |pole| [rad/s] accepted (module docstring)."""


@dataclass(frozen=True)
class LoopHyperparameters:
    """CT-RCAC settings of one loop.

    Attributes:
        gf_num, gf_den: G_f(s) coefficients, highest power of s first.
        r_z: R_z (> 0).
        r_theta: diagonal of R_theta for [k_p1, k_p2, k_i] (> 0).
    """

    gf_num: tuple[float, ...]
    gf_den: tuple[float, ...]
    r_z: float
    r_theta: tuple[float, float, float]

    def as_dict(self) -> dict:
        return {
            "gf_num": list(self.gf_num),
            "gf_den": list(self.gf_den),
            "r_z": self.r_z,
            "r_theta": list(self.r_theta),
        }


@dataclass(frozen=True)
class Hyperparameters:
    """Hyperparameters of all six loops plus the law's options.

    Attributes:
        name: preset name or file stem.
        source: preset name or file path.
        description: free text.
        p0_reading: how the file's ``p0`` entries were read (see module docstring).
        loops: per-loop settings keyed by loop name (x, y, z, roll, pitch, yaw).
        controller: options of the P-PI law.
        setup: the learning run's start and RCAC reading (``[setup]``).
        made_for: the learning these weights rely on ("px4-ready": `learn --px4-ready`'s
            projection; "" for any run).
    """

    name: str
    source: str
    description: str
    p0_reading: str
    loops: dict[str, LoopHyperparameters]
    controller: ControllerOptions
    setup: LearningSetup = LearningSetup()
    made_for: str = ""

    def as_dict(self) -> dict:
        """Plain data, with R_theta resolved, for a gains file's provenance."""
        d = {
            "name": self.name,
            "source": self.source,
            "description": self.description,
            "p0_reading": self.p0_reading,
            "loops": {k: v.as_dict() for k, v in self.loops.items()},
            "controller": self.controller.as_dict(),
        }
        if not self.setup.is_default:  # gains files of the default run read as before
            d["setup"] = self.setup.as_dict()
        if self.made_for:
            d["made_for"] = self.made_for
        return d


def _read_loop(f: Fields, p0_reading: str) -> LoopHyperparameters:
    num = f.numbers("gf_num", REQUIRED)
    den = f.numbers("gf_den", REQUIRED)
    try:
        realize_filter(num, den)
    except ValueError as exc:
        raise f.error(f"{f.where}: {exc}") from None
    _check_filter(f, den)
    r_z = f.number("r_z", REQUIRED, positive=True)
    _check_weights(f, "r_z", [r_z])
    raw_rt, raw_p0 = f.raw("r_theta"), f.raw("p0")
    if (raw_rt is None) == (raw_p0 is None):
        raise f.error(f"{f.where}: give exactly one of r_theta and p0")
    key = "r_theta" if raw_rt is not None else "p0"
    if key == "r_theta" and p0_reading == "covariance":
        raise f.fail("r_theta", 'p0_reading = "covariance" reads only p0 (P(0) = p0 I, '
                     "R_theta = 1/p0), so it would have no effect on this r_theta; give p0 "
                     'here, or remove p0_reading (or set it to "r_theta")')
    value = f.table[key]
    if isinstance(value, list):
        values = f.numbers(key, length=3, positive=True)
    else:
        values = [f.number(key, positive=True)] * 3
    _check_weights(f, key, values)
    if key == "p0" and p0_reading == "covariance":
        values = [1.0 / v for v in values]
    f.finish()
    return LoopHyperparameters(tuple(num), tuple(den), r_z, tuple(values))


def _check_weights(f: Fields, key: str, values: list[float]) -> None:
    lo, hi = WEIGHT_RANGE
    for v in values:
        if not lo <= v <= hi:
            raise f.fail(key, f"{v:g} is outside the sane range [{lo:g}, {hi:g}]")


def _check_filter(f: Fields, den: list[float]) -> None:
    coeffs = np.trim_zeros(np.asarray(den, dtype=float), "f")
    if coeffs.size - 1 > MAX_FILTER_ORDER:
        raise f.fail("gf_den", f"order {coeffs.size - 1} is above {MAX_FILTER_ORDER}")
    fastest = float(np.max(np.abs(np.roots(coeffs)))) if coeffs.size > 1 else 0.0
    if fastest > MAX_POLE_RAD_S:
        raise f.fail("gf_den", f"a pole at {fastest:.4g} rad/s is faster than "
                     f"{MAX_POLE_RAD_S:g} rad/s (the learning run's step would shrink to "
                     f"about {3.0 / fastest:.2g} s)")


def _read_controller(f: Fields | None) -> ControllerOptions:
    if f is None:
        return ControllerOptions()
    kwargs = dict(
        gravity_feedforward=f.boolean("gravity_feedforward", True),
        velocity_feedforward=f.boolean("velocity_feedforward", False),
        thrust_mode=ThrustMode(f.string("thrust_mode", "magnitude",
                                        choices=tuple(m.value for m in ThrustMode))),
        max_thrust_n=f.number("max_thrust_n"),
        max_tilt_deg=f.number("max_tilt_deg"),
        max_torque_nm=f.numbers("max_torque_nm", length=3),
        inner_angle_unit=f.string("inner_angle_unit", "rad", choices=tuple(INNER_ANGLE_UNITS)),
        inner_rates=InnerRates(f.string("inner_rates", "euler",
                                        choices=tuple(m.value for m in InnerRates))),
        inner_torque_scale=_three(f, "inner_torque_scale", 1.0),
        outer_force_scale=_three(f, "outer_force_scale", 1.0),
    )
    f.finish()
    if kwargs["max_torque_nm"] is not None:
        kwargs["max_torque_nm"] = tuple(kwargs["max_torque_nm"])
    try:
        return ControllerOptions(**kwargs)
    except ValueError as exc:
        raise f.error(f"{f.where}: {exc}") from None


def _three(f: Fields, key: str, default: float) -> tuple[float, float, float]:
    """A number (the same for the three axes) or a list of three numbers."""
    value = f.raw(key)
    if value is None:
        return (default,) * 3
    if isinstance(value, list):
        return tuple(f.numbers(key, length=3, positive=True))
    return (f.number(key, positive=True),) * 3


def _read_setup(f: Fields | None) -> LearningSetup:
    if f is None:
        return LearningSetup()
    angles = f.numbers("initial_euler_deg", [0.0, 0.0, 0.0], length=3)
    kwargs = dict(
        initial_euler_deg=tuple(angles),
        yaw_step_deg=f.number("yaw_step_deg", 0.0),
        yaw_step_s=f.number("yaw_step_s", 0.0),
        minimizer=f.string("minimizer", "exact", choices=tuple(MINIMIZERS)),
        performance=f.string("performance", "y-r", choices=tuple(PERFORMANCES)),
    )
    f.finish()
    try:
        return LearningSetup(**kwargs)
    except ValueError as exc:
        raise f.error(f"{f.where}: {exc}") from None


def controller_options(table: dict, where: str) -> ControllerOptions:
    """:class:`ControllerOptions` from a plain table (a hyperparameter file's
    ``[controller]``, or the same table in a gains file's provenance)."""
    return _read_controller(Fields(table, where, HyperparameterError))


def preset_path(name: str) -> Path:
    """Path of a packaged preset."""
    return Path(str(resources.files("rcac_companion") / "presets" / f"{name}.toml"))


def load_hyperparameters(name_or_path: str) -> Hyperparameters:
    """Load a preset by name (one of :data:`PRESETS`) or a TOML file."""
    if name_or_path in PRESETS:
        path, source = preset_path(name_or_path), name_or_path
    else:
        path = Path(name_or_path)
        if path.suffix != ".toml" and not path.exists():
            raise HyperparameterError(
                f"unknown hyperparameters {name_or_path!r}: give one of {', '.join(PRESETS)} "
                "or the path of a .toml file"
            )
        source = str(path)
    top = Fields(read_toml(path, HyperparameterError), str(path), HyperparameterError)
    name = top.string("name", path.stem)
    description = top.string("description", "")
    p0_reading = top.string("p0_reading", "r_theta", choices=P0_READINGS)
    made_for = top.string("made_for", "", choices=("", "px4-ready"))
    loops_f = top.table_of("loops", REQUIRED)
    controller = _read_controller(top.table_of("controller"))
    setup = _read_setup(top.table_of("setup"))
    top.finish()
    loops = {}
    for loop in LOOPS:
        loops[loop] = _read_loop(loops_f.table_of(loop, REQUIRED), p0_reading)
    loops_f.finish()
    return Hyperparameters(name, source, description, p0_reading, loops, controller, setup,
                           made_for)


def filter_arrays(hp: Hyperparameters) -> tuple[np.ndarray, ...]:
    """Stacked filter realizations and weights for the compiled closed loop.

    Returns ``(fa, fb, fc, orders, r_z, r_theta)`` with shapes (6, nf, nf), (6, nf), (6, nf),
    (6,), (6,), (6, 3), zero-padded to the largest filter order nf.
    """
    reals = [realize_filter(hp.loops[k].gf_num, hp.loops[k].gf_den) for k in LOOPS]
    nf = max(r.order for r in reals)
    fa = np.zeros((6, nf, nf))
    fb = np.zeros((6, nf))
    fc = np.zeros((6, nf))
    for i, r in enumerate(reals):
        fa[i, :r.order, :r.order] = r.a
        fb[i, :r.order] = r.b
        fc[i, :r.order] = r.c
    orders = np.array([r.order for r in reals], dtype=np.int64)
    r_z = np.array([hp.loops[k].r_z for k in LOOPS])
    r_theta = np.array([hp.loops[k].r_theta for k in LOOPS])
    return fa, fb, fc, orders, r_z, r_theta
