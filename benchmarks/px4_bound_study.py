"""How low can PX4's own cascade go? The best horizontal tracking any PX4 gains reach in
``validate``'s prediction of a real flight (issue 19's goal: <= 0.40x the PX4 baseline).

``learn --px4-ready`` learns gains inside PX4's feasible set and ``validate --vehicle V
--environment px4-gps`` predicts them at 0.53-0.59x the baseline (docs/learning.md). This
study asks whether the goal is reachable at all inside what PX4 will fly: it searches PX4's
horizontal parameters directly (no learning), scoring each set exactly as the issue's table
does (``tuning.search.predicted_px4``'s scoring: the target plant with the vehicle and the
``px4-gps`` environment, 60 s, seeds 0-2, horizontal RMS after 10 s of PX4's estimate against
the setpoint, mean over the seeds, divided by the baseline's on the same seeds).

Two searches per vehicle and mission:

- ``feasible``: the set ``--px4-ready`` learns in (``px4_mapping.px4_feasible_set``: PX4's
  ranges, the image of the law under the matched mapping, the 45-deg attitude phase margin
  on the vehicle in the default and px4-gps environments, the rate-damping floor), with the D
  gains at their minimum as the mapping sets them. Free: MPC_XY_P, MPC_XY_VEL_P_ACC,
  MPC_XY_VEL_I_ACC and, shared by roll and pitch, MC_ROLL_P, MC_ROLLRATE_P, MC_ROLLRATE_I.
- ``px4``: every one of those and the two D gains (MPC_XY_VEL_D_ACC, MC_ROLLRATE_D) anywhere in
  PX4's ranges, stability the only requirement (an unstable seed scores as a failure): the
  best PX4's cascade can fly here, whatever the law.

After each ``px4`` search, its best set is flown with MPC_XY_P raised past PX4's maximum of 2
(2.5, 3, 4; ``beyond``): what PX4's range costs.

z, yaw and every other parameter stay at PX4's defaults (the score is horizontal). The
search is scipy's differential evolution (seeded, deterministic; a penalty outside the set)
polished by Nelder-Mead, in log coordinates for the gains spanning decades.

    python benchmarks/px4_bound_study.py [--vehicle sih-quadx] [--mission helix]
        [--search feasible|px4|both] [--maxiter 12] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from rcac_companion.learning import px4_ready as pr  # noqa: E402
from rcac_companion.transfer.px4_mapping import (  # noqa: E402
    NO_DERIVATIVE,
    environment_named,
    px4_feasible_set,
)
from rcac_companion.transfer.target import (  # noqa: E402
    ControllerKind,
    TargetController,
    TargetScenario,
    fly_target,
)
from rcac_companion.transfer.validate import baseline_parameters  # noqa: E402
from rcac_companion.tuning.search import _mission  # noqa: E402
from sim.px4_parameters import PX4_PARAMETERS  # noqa: E402
from sim.vehicles import get_vehicle  # noqa: E402

SEEDS = (0, 1, 2)
FAILED = 10.0   # the score of an unstable or infeasible set (ratio)

# (name, lower, upper, log-scaled) of the searched values; upper bounds of unbounded or very
# wide ranges are practical ones (the score is flat or unstable beyond them)
FREE = (
    ("MPC_XY_P", 0.05, 2.0, False),
    ("MPC_XY_VEL_P_ACC", 1.2, 5.0, False),
    ("MPC_XY_VEL_I_ACC", 1e-3, 8.0, True),
    ("MC_ROLL_P", 1.0, 12.0, False),
    ("MC_ROLLRATE_P", 0.01, 0.5, True),
    ("MC_ROLLRATE_I", 1e-3, 2.0, True),
)
FREE_D = (
    ("MPC_XY_VEL_D_ACC", 0.1, 2.0, False),
    ("MC_ROLLRATE_D", 1e-5, 0.01, True),
)
BEYOND_XY_P = (2.5, 3.0, 4.0)
PITCH_OF = {"MC_ROLL_P": "MC_PITCH_P", "MC_ROLLRATE_P": "MC_PITCHRATE_P",
            "MC_ROLLRATE_I": "MC_PITCHRATE_I", "MC_ROLLRATE_D": "MC_PITCHRATE_D"}


class Study:
    """The scored search of one vehicle, mission and set."""

    def __init__(self, vehicle_name: str, mission: str, search: str) -> None:
        self.vehicle = get_vehicle(vehicle_name)
        env = environment_named("px4-gps")
        self.scenario = TargetScenario(_mission(mission), self.vehicle, env, duration_s=60.0)
        self.base = baseline_parameters(self.scenario)
        self.search = search
        self.free = FREE + (FREE_D if search == "px4" else ())
        self.feasible = (px4_feasible_set(self.vehicle, {"default": environment_named("default"),
                                                       "px4-gps": env})
                         if search == "feasible" else None)
        self.evaluations = 0
        self.baseline_m = self.rms(self.base)

    def values(self, z: np.ndarray) -> dict[str, float]:
        """PX4 values of a search point (in [0, 1] per free value)."""
        out = dict(self.base)
        if self.search == "feasible":
            for name in NO_DERIVATIVE:
                out[name] = PX4_PARAMETERS[name].minimum
        for (name, lo, hi, log), u in zip(self.free, z):
            u = min(max(float(u), 0.0), 1.0)
            v = math.exp(math.log(lo) + u * (math.log(hi) - math.log(lo))) if log else \
                lo + u * (hi - lo)
            out[name] = v
            if name in PITCH_OF:
                out[PITCH_OF[name]] = v
        return out

    def in_set(self, v: dict[str, float]) -> bool:
        """The xy and roll (= pitch) loops in ``--px4-ready``'s set (physical units)."""
        if self.feasible is None:
            return True
        rows = self.feasible.rows
        for r, (k, p, i) in ((0, ("MPC_XY_P", "MPC_XY_VEL_P_ACC", "MPC_XY_VEL_I_ACC")),
                             (2, ("MC_ROLL_P", "MC_ROLLRATE_P", "MC_ROLLRATE_I")),
                             (3, ("MC_PITCH_P", "MC_PITCHRATE_P", "MC_PITCHRATE_I"))):
            unit = rows[r, pr.R_UNIT]
            if not pr.feasible_px4.py_func(rows[r], self.feasible.kmax, v[k], v[p] * unit,
                                           v[i] * unit):
                return False
        return True

    def rms(self, values: dict[str, float]) -> float | None:
        """Mean horizontal RMS of the estimate after 10 s over SEEDS [m]; None if unstable."""
        ctrl = TargetController("candidate", ControllerKind.PX4, values)
        out = []
        for seed in SEEDS:
            run = fly_target(self.scenario, ctrl, seed)
            self.evaluations += 1
            if not run.stable:
                return None
            out.append(run.metrics(of="estimate")["horizontal"])
        return float(np.mean(out))

    def score(self, z: np.ndarray) -> float:
        v = self.values(z)
        if not self.in_set(v):
            return FAILED
        m = self.rms(v)
        return FAILED if m is None or not math.isfinite(m) else m / self.baseline_m


def run_study(vehicle: str, mission: str, search: str, maxiter: int, popsize: int) -> dict:
    from scipy.optimize import differential_evolution, minimize

    t0 = time.perf_counter()
    study = Study(vehicle, mission, search)
    n = len(study.free)
    de = differential_evolution(study.score, [(0.0, 1.0)] * n, maxiter=maxiter,
                                popsize=popsize, seed=0, tol=1e-3, polish=False)
    nm = minimize(study.score, de.x, method="Nelder-Mead",
                  options={"maxfev": 60 * n, "xatol": 1e-3, "fatol": 1e-4})
    best = nm.x if nm.fun <= de.fun else de.x
    ratio = float(min(nm.fun, de.fun))
    v = study.values(best)
    beyond = {}
    if search == "px4":  # outside PX4's range: scored as the search scores, no range check
        for xy_p in BEYOND_XY_P:
            m = study.rms(v | {"MPC_XY_P": xy_p})
            beyond[xy_p] = None if m is None else m / study.baseline_m
    return {"vehicle": vehicle, "mission": mission, "search": search,
            "baseline_m": study.baseline_m, "best_m": ratio * study.baseline_m,
            "ratio": ratio, "values": {name: round(v[name], 5) for name, *_ in study.free},
            "beyond": beyond, "flights": study.evaluations,
            "seconds": time.perf_counter() - t0}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vehicle", action="append", help="sih-quadx, x500 or a profile path "
                    "(repeatable; default both)")
    ap.add_argument("--mission", action="append", help="helix, waypoint (default both)")
    ap.add_argument("--search", choices=("feasible", "px4", "both"), default="both")
    ap.add_argument("--maxiter", type=int, default=12)
    ap.add_argument("--popsize", type=int, default=8)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    searches = ("feasible", "px4") if args.search == "both" else (args.search,)
    results = []
    for vehicle in args.vehicle or ("sih-quadx", "x500"):
        for mission in args.mission or ("helix", "waypoint"):
            for search in searches:
                r = run_study(vehicle, mission, search, args.maxiter, args.popsize)
                results.append(r)
                if not args.json:
                    vals = ", ".join(f"{k} {v:g}" for k, v in r["values"].items())
                    print(f"{vehicle:10s} {mission:8s} {search:8s} best {r['best_m']:.3f} / "
                          f"baseline {r['baseline_m']:.3f} m = {r['ratio']:.3f}x  "
                          f"({r['flights']} flights, {r['seconds']:.0f} s)\n    {vals}",
                          flush=True)
                    if r["beyond"]:
                        print("    beyond PX4's range: " + ", ".join(
                            f"MPC_XY_P {k:g} -> " + ("unstable" if x is None else f"{x:.3f}x")
                            for k, x in r["beyond"].items()), flush=True)
    if args.json:
        print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
