"""Which setup behind the paper's gain table? (issue 12; the findings are in docs/reproduction.md)

Each *hypothesis* is a named variant of the ``paper`` preset's learning run, made only of
documented options (hyperparameter-file fields of ``[controller]``, ``[setup]`` and
``[loops.*]``, the learn options ``--integrator``/``--step``/``--duration``, and the
mission's direction); combinations merge them. Every variant learns both missions from
zero, and is scored by its distance to the paper's table (``rcac_companion.learning.paper``):

    log ratio   = log10(learned / paper) of k_p1 and k_p2, 6 loops x 2 missions = 24 values
    distance    = mean of the squared log ratios (0: the table; 0.09: every gain 2x off)
    max         = largest |log ratio| (<= 0.3 is within a factor of 2 everywhere)

k_i is left out of the score (the paper's yaw k_i are 1e-9 and 1.7e-8: no ratio to them
means anything) but shown. A gain learned <= 0 has no logarithm: it counts as
:data:`FLOOR` (1000x too small). A diverged run scores inf.

    python benchmarks/reproduction_study.py                  # all hypotheses and combinations
    python benchmarks/reproduction_study.py --only paper best --detail  # paper vs best found
    python benchmarks/reproduction_study.py --only deg+yawstep30      # any combination A+B
    python benchmarks/reproduction_study.py --json

``best`` is the hyperparameter file ``benchmarks/reproduction_best.toml`` (what learn
accepts: ``--hyperparameters benchmarks/reproduction_best.toml``).

A learning run takes 10-100 ms (rk4 at 1 ms: about 0.5 s): the whole study (about 50
variants) takes about 20 s after the first compile.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rcac_companion.gains import LOOPS  # noqa: E402
from rcac_companion.learning.controller import InnerRates  # noqa: E402
from rcac_companion.learning.hyperparameters import (  # noqa: E402
    Hyperparameters,
    load_hyperparameters,
)
from rcac_companion.learning.learn import ClosedLoop, simulate  # noqa: E402
from rcac_companion.learning.paper import PAPER_GAINS  # noqa: E402
from rcac_companion.missions import Mission, TrajectoryKind, load_mission  # noqa: E402
from sim.vehicles import PAPER  # noqa: E402

MISSIONS = ("waypoint", "helix")
SCORED = (0, 1)  # k_p1, k_p2
FLOOR = -3.0
"""Log ratio given to a learned gain <= 0 (no logarithm): as if 1000x too small."""
J_DIAG = (0.03, 0.03, 0.05)
"""The paper's inertia [kg m^2]: an inner u in rad/s^2 is J u in N m."""
MASS_KG = 1.56
"""The paper's mass: an outer u in m/s^2 is m u in N."""
BEST = "paper-reproduction"
"""The best setup found, as a preset (variant ``best``)."""


@dataclass(frozen=True)
class Variant:
    """One reading of the paper's run, as option values (empty: the ``paper`` preset).

    Attributes:
        name, what: short name and the hypothesis in words.
        controller: ``[controller]`` fields (ControllerOptions) to set.
        setup: ``[setup]`` fields (LearningSetup) to set.
        loops: per-loop ``[loops.NAME]`` fields to set, ``((loop, field, value), ...)``.
        integrator, step_s, duration_s: the learn options.
        missions_down: fly the paper's literal missions in NED: (1, 1, 1) and r3 = w t are
            1 m and 0.1 m/s *down* (gravity along +e3 in its model), not up.
        helix_on_start: the helix moved so that it starts where the model starts (the
            paper does not say where its helix run starts; ours starts 1 m off it).
        base_file: hyperparameter file to start from instead of the ``paper`` preset.
    """

    name: str
    what: str
    controller: tuple = ()
    setup: tuple = ()
    loops: tuple = ()
    integrator: str = "dopri5"
    step_s: float = 0.01
    duration_s: float = 100.0
    missions_down: bool = False
    helix_on_start: bool = False
    base_file: str = ""

    def merged(self, other: Variant, name: str | None = None) -> Variant:
        """This variant with ``other``'s settings on top (a combination)."""
        defaults = Variant("", "")
        return Variant(
            name=name or f"{self.name}+{other.name}",
            what=f"{self.what}; {other.what}",
            controller=self.controller + other.controller,
            setup=self.setup + other.setup,
            loops=self.loops + other.loops,
            integrator=other.integrator if other.integrator != defaults.integrator
            else self.integrator,
            step_s=other.step_s if other.step_s != defaults.step_s else self.step_s,
            duration_s=other.duration_s if other.duration_s != defaults.duration_s
            else self.duration_s,
            missions_down=self.missions_down or other.missions_down,
            helix_on_start=self.helix_on_start or other.helix_on_start,
            base_file=other.base_file or self.base_file,
        )

    def hyperparameters(self, base: Hyperparameters) -> Hyperparameters:
        """The base set with this variant's fields applied."""
        loops = dict(base.loops)
        for loop, key, value in self.loops:
            for name in (LOOPS if loop == "all" else (loop,)):
                lp = loops[name]
                if key == "r_theta_times":
                    value_ = tuple(v * value for v in lp.r_theta)
                    loops[name] = dataclasses.replace(lp, r_theta=value_)
                else:
                    loops[name] = dataclasses.replace(lp, **{key: value})
        controller = dataclasses.replace(base.controller, **dict(self.controller))
        setup = dataclasses.replace(base.setup, **dict(self.setup))
        return dataclasses.replace(base, name=self.name, loops=loops, controller=controller,
                                   setup=setup)

    def mission(self, name: str) -> Mission:
        mission = load_mission(name)
        params = mission.params.copy()
        if self.missions_down:
            if mission.kind is TrajectoryKind.WAYPOINTS:
                params[4::4] *= -1.0       # d of each point
            else:
                params[5] *= -1.0          # climb_m_s: descend
        if self.helix_on_start and mission.kind is TrajectoryKind.HELIX:
            start = mission.reference(0.0)[0][0]
            params[0:3] -= start           # center_m: r(0) at the origin
        return dataclasses.replace(mission, params=params)


def log_ratios(gains: np.ndarray, mission: str) -> np.ndarray:
    """(6, 3) log10(learned / paper), :data:`FLOOR` where the learned gain is <= 0."""
    paper = np.array([PAPER_GAINS[mission][loop] for loop in LOOPS])
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(gains > 0.0, np.log10(np.abs(gains) / paper), FLOOR)
    return out


def evaluate(variant: Variant, base: Hyperparameters | None = None) -> dict:
    """Learn both missions with ``variant`` (on ``base``, default the ``paper`` preset or
    the variant's ``base_file``); gains, log ratios and the scores."""
    if base is None:
        base = load_hyperparameters(variant.base_file or "paper")
    hp = variant.hyperparameters(base)
    result = {"name": variant.name, "what": variant.what, "missions": {}}
    scored = []
    for name in MISSIONS:
        run = simulate(ClosedLoop(variant.mission(name), hp, PAPER), variant.duration_s,
                       variant.step_s, integrator=variant.integrator, chunks=1)
        if run.status != "ok" or not np.all(np.isfinite(run.gains)):
            result["missions"][name] = {"status": run.message or "non-finite gains"}
            result.update(distance=math.inf, max_abs=math.inf, worst="diverged")
            return result
        lr = log_ratios(run.gains, name)
        result["missions"][name] = {
            "gains": run.gains.tolist(), "log_ratio": lr.tolist(),
            "distance": float(np.mean(lr[:, SCORED] ** 2)),
            "rms_last_20s": run.rms_last(20.0),
        }
        scored += [(abs(lr[i, j]), f"{name} {LOOPS[i]} k_p{j + 1}", lr[i, j])
                   for i in range(6) for j in SCORED]
    values = np.array([s[2] for s in scored])
    worst = max(scored)
    result.update(distance=float(np.mean(values ** 2)), max_abs=float(worst[0]),
                  worst=f"{worst[1]} {worst[2]:+.2f}")
    return result


# ----------------------------------------------------------------------------- hypotheses
PAPER_RUN = Variant("paper", "the paper preset as learn runs it (p0 read as R_theta, SI, "
                    "start level at rest, exact minimizer, dopri5 rtol 1e-8, 100 s)")

INNER = ("roll", "pitch", "yaw")

SINGLE = [
    PAPER_RUN,
    # start and yaw reference: something common to both missions for the inner loops
    *[Variant(f"inityaw{a}", f"initial yaw {a} deg off the (zero) reference",
              setup=(("initial_euler_deg", (0.0, 0.0, float(a))),)) for a in (10, 30, 60, 90)],
    Variant("inityaw-30", "initial yaw -30 deg off the reference",
            setup=(("initial_euler_deg", (0.0, 0.0, -30.0)),)),
    Variant("tilt3", "initial roll and pitch 3 deg",
            setup=(("initial_euler_deg", (3.0, 3.0, 0.0)),)),
    *[Variant(f"yawstep{a}", f"yaw reference of its own: a {a}-deg step at t = 0",
              setup=(("yaw_step_deg", float(a)),)) for a in (10, 12, 15, 18, 20, 30, 60, 120)],
    Variant("yawstep30@50", "yaw reference step of 30 deg at t = 50 s",
            setup=(("yaw_step_deg", 30.0), ("yaw_step_s", 50.0))),
    # units and scaling of the inner loop (and, for comparison, the outer)
    Variant("deg", "inner errors and rates in degrees",
            controller=(("inner_angle_unit", "deg"),)),
    Variant("body-rates", "body rates, not Euler angle rates, in the inner regressor",
            controller=(("inner_rates", InnerRates.BODY),)),
    Variant("torque-x2", "inner torque = 2 u (a free scale: no unit of the paper's is 2x ours)",
            controller=(("inner_torque_scale", (2.0,) * 3),)),
    Variant("torque-x3", "inner torque = 3 u", controller=(("inner_torque_scale", (3.0,) * 3),)),
    Variant("torque-x10", "inner torque = 10 u",
            controller=(("inner_torque_scale", (10.0,) * 3),)),
    Variant("torque-x0.3", "inner torque = 0.3 u",
            controller=(("inner_torque_scale", (0.3,) * 3),)),
    Variant("u=ang-accel", "inner u is an angular acceleration (torque = J u)",
            controller=(("inner_torque_scale", J_DIAG),)),
    Variant("u=J^-1-torque", "torque = u / J (u is J^2 x an angular acceleration)",
            controller=(("inner_torque_scale", tuple(1.0 / j for j in J_DIAG)),)),
    Variant("u=accel-outer", "outer u is an acceleration (F_d = m u)",
            controller=(("outer_force_scale", (MASS_KG,) * 3),)),
    # run length
    Variant("30s", "30-s run", duration_s=30.0),
    Variant("50s", "50-s run", duration_s=50.0),
    Variant("200s", "200-s run", duration_s=200.0),
    # solver
    Variant("ode4-50ms", "fixed-step RK4 (ode4) at 50 ms", integrator="rk4", step_s=0.05),
    Variant("ode4-10ms", "fixed-step RK4 (ode4) at 10 ms", integrator="rk4", step_s=0.01),
    Variant("ode4-1ms", "fixed-step RK4 (ode4) at 1 ms", integrator="rk4", step_s=0.001),
    Variant("ode45", "variable-step ode45 at MATLAB defaults (RelTol 1e-3, max step 2 s)",
            integrator="ode45"),
    # the reading of the RCAC table and formula
    Variant("printed", "the printed minimizer theta = P b, b' = 2 Phi_f' R_z (z - u_f)",
            setup=(("minimizer", "printed"),)),
    Variant("z=r-y", "RCAC performance z = r - y (the loops' e) with the exact minimizer",
            setup=(("performance", "r-y"),)),
    Variant("printed,z=r-y", "the printed minimizer with z = r - y",
            setup=(("minimizer", "printed"), ("performance", "r-y"))),
    Variant("inner-p0-literal", "inner loops' P(0) read literally (R_theta = 1e-3)",
            loops=tuple((lp, "r_theta", (1e-3,) * 3) for lp in INNER)),
    Variant("outer-p0-literal", "outer loops' P(0) read literally (R_theta 1e-3, z 1e-5)",
            loops=(("x", "r_theta", (1e-3,) * 3), ("y", "r_theta", (1e-3,) * 3),
                   ("z", "r_theta", (1e-5,) * 3))),
    Variant("inner-rtheta-x0.1", "inner R_theta 0.1x the table (1e2)",
            loops=tuple((lp, "r_theta", (1e2,) * 3) for lp in INNER)),
    Variant("inner-rtheta-x10", "inner R_theta 10x the table (1e4)",
            loops=tuple((lp, "r_theta", (1e4,) * 3) for lp in INNER)),
    Variant("inner-rz-x0.1", "inner R_z 0.1x the table (1e3)",
            loops=tuple((lp, "r_z", 1e3) for lp in INNER)),
    Variant("inner-gf-2nd", "inner G_f of relative degree 2, 1/(s+2)^2",
            loops=tuple((lp, "gf_den", (1.0, 4.0, 4.0)) for lp in INNER)),
    Variant("z-gf-all", "the z row's G_f 1/((s+1.5)(s+3)) for every loop",
            loops=tuple((lp, "gf_den", (1.0, 4.5, 4.5)) for lp in LOOPS)),
    # direction of the missions and gravity
    Variant("down", "the paper's literal missions in NED: (1, 1, 1) and r3 = w t go down",
            missions_down=True),
    Variant("helix-on-start", "the helix starts where the model starts (no 1-m initial error)",
            helix_on_start=True),
    # diagnostic, not a reading of the paper (it has no limits): less tilt, less excitation
    Variant("tilt-limit-10", "diagnostic: desired tilt limited to 10 deg",
            controller=(("max_tilt_deg", 10.0),)),
    Variant("best", "the paper-reproduction preset: printed,z=r-y + yawstep15", base_file=BEST),
]

BY_NAME = {v.name: v for v in SINGLE}


def combine(*names: str) -> Variant:
    out = BY_NAME[names[0]]
    for name in names[1:]:
        out = out.merged(BY_NAME[name])
    return out


COMBINATIONS = [
    # the yaw reference and start on the paper's reading of the RCAC
    ("yawstep30", "down"),
    ("yawstep30", "body-rates"),
    ("yawstep30", "deg"),
    ("yawstep30", "torque-x2"),
    ("inityaw90", "down"),
    ("deg", "body-rates"),
    # on the printed minimizer with z = r - y: the yaw excitation ...
    *[("printed,z=r-y", yaw) for yaw in ("inityaw10", "inityaw30", "inityaw90", "yawstep10",
                                        "yawstep12", "yawstep15", "yawstep18", "yawstep20",
                                        "yawstep30", "yawstep60")],
    # ... and every other hypothesis on top of the best
    *[("printed,z=r-y", "yawstep15", other) for other in (
        "down", "helix-on-start", "body-rates", "deg", "torque-x2", "u=accel-outer", "50s",
        "200s", "ode4-50ms", "ode4-10ms", "ode45", "inner-p0-literal", "inner-rtheta-x0.1",
        "inner-rtheta-x10")],
]


def all_variants() -> list[Variant]:
    return SINGLE + [combine(*names) for names in COMBINATIONS]


def print_table(results: list[dict]) -> None:
    print(f"{'hypothesis':<44} {'distance':>8} {'waypoint':>8} {'helix':>8} {'max':>6}  worst")
    for r in results:
        d = r["missions"]
        wp = d.get("waypoint", {}).get("distance", math.inf)
        hx = d.get("helix", {}).get("distance", math.inf)
        print(f"{r['name']:<44} {r['distance']:8.3f} {wp:8.3f} {hx:8.3f} {r['max_abs']:6.2f}  "
              f"{r['worst']}")


def print_detail(r: dict) -> None:
    print(f"\n{r['name']}: {r['what']}")
    for name, m in r["missions"].items():
        if "gains" not in m:
            print(f"  {name}: {m['status']}")
            continue
        print(f"  {name:<8} {'learned [k_p1, k_p2, k_i]':<34} {'paper':<30} log10 ratio")
        for i, loop in enumerate(LOOPS):
            g, p, lr = m["gains"][i], PAPER_GAINS[name][loop], m["log_ratio"][i]
            print(f"  {loop:<8} {g[0]:9.4g} {g[1]:9.4g} {g[2]:10.3g}     "
                  f"{p[0]:8.4g} {p[1]:8.4g} {p[2]:9.3g}   {lr[0]:+6.2f} {lr[1]:+6.2f} "
                  f"({lr[2]:+6.2f})")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", metavar="NAME",
                    help="variants to run: hypothesis names or combinations as A+B")
    ap.add_argument("--detail", action="store_true", help="print the 36 log ratios of each")
    ap.add_argument("--json", action="store_true", help="print the results as JSON")
    args = ap.parse_args(argv)
    variants = all_variants()
    if args.only:
        variants = [_named(name) for name in args.only]
    started = time.perf_counter()
    results = [evaluate(v) for v in variants]
    if args.json:
        print(json.dumps({"results": results, "compute_s": time.perf_counter() - started},
                         indent=1))
        return 0
    print_table(results)
    ranked = sorted(results, key=lambda r: r["distance"])
    within = [r["name"] for r in results if r["max_abs"] <= 0.3]
    print(f"\nclosest: {ranked[0]['name']} (distance {ranked[0]['distance']:.3f}, max "
          f"{ranked[0]['max_abs']:.2f}); within 2x everywhere: {', '.join(within) or 'none'}")
    if args.detail:
        for r in results:
            print_detail(r)
    print(f"\n{len(results)} variants x 2 missions in {time.perf_counter() - started:.1f} s")
    return 0


def _named(name: str) -> Variant:
    if name in BY_NAME:
        return BY_NAME[name]
    try:
        return combine(*name.split("+"))
    except KeyError:
        raise SystemExit(f"unknown variant {name!r}; choices: {', '.join(BY_NAME)}, "
                         "or A+B combinations of them") from None


if __name__ == "__main__":
    sys.exit(main())
