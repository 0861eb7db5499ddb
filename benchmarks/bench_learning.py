"""Speed and accuracy of one 100-s learning run (issue: learn the 18 gains).

Measures, on this machine, within one invocation (compare ratios, the machine is noisy):

1. the very first run after install: a fresh process with an empty numba cache
   (compile + run), and a second fresh process that loads the cache;
2. warm runs in-process: median wall time of ``simulate`` per mission, hyperparameters and
   integrator setting (adaptive Dormand-Prince tolerances, RK4 steps), the real-time factor;
3. accuracy: largest per-gain relative difference to ``solve_ivp`` (DOP853, rtol 1e-13);
4. cost against run length with the default integrator.

    python benchmarks/bench_learning.py [--repeat N] [--json]

With ``--px4`` instead: the table of docs/learning.md "What PX4 flies" (issue 19): for x500
and sih-quadx, helix and waypoint, learned on the paper's ideal model, on the vehicle
(``learn --vehicle V --environment px4-gps``) and PX4-ready (``... --px4-ready``): the values
the mapping clamps, reverses or lowers for the margin as ``fly`` and ``validate`` apply it,
``validate --vehicle V --environment px4-gps``'s horizontal RMS of learned and baseline
(seeds 0-2; scored on the estimate as a real flight's log is, and on the truth as
``validate`` prints it), and the learning run's warm wall time (median of N). The presets are
``learn``'s: default, and px4-ready for the PX4-ready rows (``--hyperparameters H``: H for all).

    python benchmarks/bench_learning.py --px4 [--repeat N] [--hyperparameters H] [--json]

With ``--tolerance``: the accuracy behind ``learn``'s integrator tolerance on a vehicle plant
(``rcac_companion.learning.learn.VEHICLE_TOLERANCE``): for the same eight vehicle and
px4-ready runs, per Dormand-Prince rtol (atol = rtol / 100), the largest relative difference
of any learned gain from the same run at rtol 1e-11 and from scipy's DOP853 at rtol 1e-10
(``simulate_reference``), the steps and the warm wall time (median of N).

    python benchmarks/bench_learning.py --tolerance [--rtols 1e-8,1e-7,1e-6] [--repeat N]
        [--hyperparameters H] [--modes vehicle,px4-ready]
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rcac_companion.learning.hyperparameters import load_hyperparameters  # noqa: E402
from rcac_companion.learning.learn import (  # noqa: E402
    ClosedLoop,
    gains_of_state,
    simulate,
    simulate_reference,
)
from rcac_companion.missions import load_mission  # noqa: E402
from sim.vehicles import PAPER  # noqa: E402

FIRST_RUN = (
    "import time; t = time.perf_counter();"
    "from rcac_companion.learning.learn import ClosedLoop, simulate;"
    "from rcac_companion.missions import load_mission;"
    "from rcac_companion.learning.hyperparameters import load_hyperparameters;"
    "from sim.vehicles import PAPER;"
    "loop = ClosedLoop(load_mission('helix'), load_hyperparameters('default'), PAPER);"
    "r = simulate(loop, 100.0);"
    "print(time.perf_counter() - t)"
)


def fresh_process_seconds(cache_dir: str) -> float:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", FIRST_RUN], env=env, capture_output=True,
                         text=True, check=True)
    return float(out.stdout.strip())


def median_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def timed(fn, repeat: int) -> float:
    fn()  # warm
    return median_time(fn, repeat)


SETTINGS = (
    ("dopri5", {"rtol": 1e-6, "atol": 1e-8}),
    ("dopri5", {"rtol": 1e-7, "atol": 1e-9}),
    ("dopri5", {"rtol": 1e-8, "atol": 1e-10}),  # the default
    ("dopri5", {"rtol": 1e-9, "atol": 1e-11}),
    ("rk4", {"step_s": 0.002}),
    ("rk4", {"step_s": 0.005}),
    ("rk4", {"step_s": 0.01}),
    ("rk4", {"step_s": 0.02}),
)


def label(integrator: str, kw: dict) -> str:
    if integrator == "rk4":
        return f"rk4 {kw['step_s'] * 1e3:g} ms"
    return f"dopri5 rtol {kw['rtol']:.0e}"


def px4_table(repeat: int, preset: str | None, as_json: bool) -> int:
    """The issue-19 table (module docstring). ``preset`` None: as ``learn`` chooses, the
    default preset for the ideal and vehicle runs, px4-ready for the PX4-ready ones."""
    from rcac_companion.errors import RcacError
    from rcac_companion.learning.vehicle_plant import (
        LearningPlant,
        delays_of,
        with_vehicle_limits,
    )
    from rcac_companion.transfer.px4_mapping import px4_feasible_set
    from rcac_companion.tuning.search import predicted_px4
    from sim.environment import ENVIRONMENTS
    from sim.vehicles import SIH_QUADX, X500

    env = ENVIRONMENTS["px4-gps"]
    rows = []
    for vehicle in (X500, SIH_QUADX):
        feasible = px4_feasible_set(vehicle, {"default": ENVIRONMENTS["default"],
                                              "px4-gps": env})
        for mission_name in ("helix", "waypoint"):
            mission = load_mission(mission_name)
            base = load_hyperparameters(preset or "default")
            ready = load_hyperparameters(preset or "px4-ready")
            plant = LearningPlant(vehicle, delays=delays_of(env, "px4-gps"), lumped=True)
            modes = (("ideal", ClosedLoop(mission, base, PAPER)),
                     ("vehicle", ClosedLoop(mission, with_vehicle_limits(base, vehicle), vehicle,
                                            plant=plant)),
                     ("px4-ready", ClosedLoop(mission, with_vehicle_limits(ready, vehicle),
                                              vehicle, plant=plant, feasible=feasible)))
            for mode, loop in modes:
                go = functools.partial(simulate, loop, 100.0, chunks=1)
                run = go()
                if run.status != "ok":
                    rows.append({"vehicle": vehicle.name, "mission": mission_name, "mode": mode,
                                 "error": run.message})
                    continue
                wall = timed(go, repeat)
                try:
                    pred = predicted_px4(run.gains, vehicle, env, mission_name, seeds=3)
                except RcacError as exc:  # gains the mapping cannot take (e.g. k_p2 < 0)
                    rows.append({"vehicle": vehicle.name, "mission": mission_name, "mode": mode,
                                 "error": f"{exc} (warm run {1e3 * wall:.0f} ms)"})
                    continue
                rows.append({"vehicle": vehicle.name, "mission": mission_name, "mode": mode,
                             "changed": len(pred["clamped"]) + len(pred["margin"]),
                             "clamped": pred["clamped"], "margin": pred["margin"],
                             "learned_m": pred["learned_m"], "baseline_m": pred["baseline_m"],
                             "ratio": pred["ratio"], "learned_truth_m": pred["learned_truth_m"],
                             "baseline_truth_m": pred["baseline_truth_m"], "warm_s": wall,
                             "steps": int(run.t.size - 1), "rtol": run.rtol})
    if as_json:
        print(json.dumps(rows, indent=2))
        return 0
    print("| vehicle, mission | learned | values changed | learned / baseline, estimate [m] "
          "| truth [m] | warm run | steps (rtol) |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        if "error" in r:
            print(f"| {r['vehicle']}, {r['mission']} | {r['mode']} | - | {r['error']} | | |")
            continue
        lt = r["learned_truth_m"]
        bt = r["baseline_truth_m"]
        print(f"| {r['vehicle']}, {r['mission']} | {r['mode']} | {r['changed']} | "
              f"{r['learned_m']:.3f} / {r['baseline_m']:.3f} = {r['ratio']:.2f}x | "
              f"{lt:.3f} / {bt:.3f} = {lt / bt:.2f}x | {1e3 * r['warm_s']:.0f} ms | "
              f"{r['steps']} ({r['rtol']:g}) |")
    return 0


def _vehicle_loops(preset: str):
    """(vehicle, mission, mode, ClosedLoop) of the eight runs on a vehicle plant (as ``learn
    --vehicle V --environment px4-gps [--px4-ready]``)."""
    from rcac_companion.learning.vehicle_plant import (
        LearningPlant,
        delays_of,
        with_vehicle_limits,
    )
    from rcac_companion.transfer.px4_mapping import px4_feasible_set
    from sim.environment import ENVIRONMENTS
    from sim.vehicles import SIH_QUADX, X500

    env = ENVIRONMENTS["px4-gps"]
    for vehicle in (X500, SIH_QUADX):
        feasible = px4_feasible_set(vehicle, {"default": ENVIRONMENTS["default"],
                                              "px4-gps": env})
        plant = LearningPlant(vehicle, delays=delays_of(env, "px4-gps"), lumped=True)
        hp = with_vehicle_limits(load_hyperparameters(preset), vehicle)
        for mission_name in ("helix", "waypoint"):
            mission = load_mission(mission_name)
            yield vehicle.name, mission_name, "vehicle", ClosedLoop(mission, hp, vehicle,
                                                                    plant=plant)
            yield vehicle.name, mission_name, "px4-ready", ClosedLoop(
                mission, hp, vehicle, plant=plant, feasible=feasible)


def _largest_rel(gains: np.ndarray, ref: np.ndarray) -> float:
    """The largest per-gain relative difference (gains below 1e-6 in size count as 1e-6)."""
    return float(np.max(np.abs(gains - ref) / np.maximum(np.abs(ref), 1e-6)))


def tolerance_table(repeat: int, rtols: list[float], preset: str, as_json: bool,
                    modes: tuple[str, ...] = ("vehicle", "px4-ready")) -> int:
    """The accuracy against the tolerance (module docstring)."""
    rows = []
    for vehicle, mission, mode, loop in _vehicle_loops(preset):
        if mode not in modes:
            continue
        from rcac_companion.errors import DivergedError

        tight = simulate(loop, 100.0, rtol=1e-11, atol=1e-13, chunks=1)
        try:
            dop = gains_of_state(loop, simulate_reference(loop, 100.0, rtol=1e-10,
                                                          atol=1e-12).y[:, -1])
        except DivergedError as exc:  # DOP853 stopped (its evaluation budget): no reference
            print(f"{vehicle} {mission} {mode}: DOP853 {exc}", file=sys.stderr)
            dop = np.full((6, 3), np.nan)
        row = {"vehicle": vehicle, "mission": mission, "mode": mode,
               "tight_vs_dop853": _largest_rel(tight.gains, dop), "rtols": {}}
        for rtol in rtols:
            go = functools.partial(simulate, loop, 100.0, rtol=rtol, atol=rtol * 1e-2, chunks=1)
            run = go()
            row["rtols"][f"{rtol:g}"] = {
                "vs_tight": _largest_rel(run.gains, tight.gains),
                "vs_dop853": _largest_rel(run.gains, dop),
                "steps": int(run.t.size - 1), "warm_s": timed(go, repeat)}
        rows.append(row)
        if not as_json:
            print(f"{vehicle:9} {mission:8} {mode:9} tight vs DOP853 "
                  f"{row['tight_vs_dop853']:.1e}: " + "; ".join(
                      f"rtol {k} {v['vs_tight']:.1e} / {v['vs_dop853']:.1e}, {v['steps']} "
                      f"steps, {1e3 * v['warm_s']:.0f} ms" for k, v in row["rtols"].items()),
                  flush=True)
    if as_json:
        print(json.dumps(rows, indent=2))
        return 0
    print("largest relative gain difference vs rtol 1e-11 (vs DOP853 rtol 1e-10), all runs:")
    for rtol in rtols:
        k = f"{rtol:g}"
        print(f"  rtol {k}: {max(r['rtols'][k]['vs_tight'] for r in rows):.1e} "
              f"({max(r['rtols'][k]['vs_dop853'] for r in rows):.1e}), steps "
              f"{min(r['rtols'][k]['steps'] for r in rows)}-"
              f"{max(r['rtols'][k]['steps'] for r in rows)}, warm "
              f"{1e3 * max(r['rtols'][k]['warm_s'] for r in rows):.0f} ms at most")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--px4", action="store_true",
                        help="the PX4-ready table instead (module docstring)")
    parser.add_argument("--tolerance", action="store_true",
                        help="the accuracy against the integrator tolerance on a vehicle plant "
                        "instead (module docstring)")
    parser.add_argument("--rtols", default="1e-8,1e-7,3e-7,1e-6,3e-6,1e-5",
                        help="with --tolerance: the rtols to measure (comma-separated)")
    parser.add_argument("--modes", default="vehicle,px4-ready",
                        help="with --tolerance: which runs (comma-separated)")
    parser.add_argument("--hyperparameters", default=None,
                        help="the preset of every run (default: as learn chooses it, default; "
                        "px4-ready for --px4's PX4-ready rows)")
    args = parser.parse_args(argv)
    if args.px4:
        return px4_table(args.repeat, args.hyperparameters, args.json)
    if args.tolerance:
        return tolerance_table(args.repeat, [float(v) for v in args.rtols.split(",")],
                               args.hyperparameters or "default", args.json,
                               tuple(args.modes.split(",")))
    results: dict = {"machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0]}}

    with tempfile.TemporaryDirectory() as cache:
        results["first_run_s"] = fresh_process_seconds(cache)
        results["second_process_s"] = fresh_process_seconds(cache)

    results["runs"] = []
    for mission_name in ("waypoint", "helix"):
        for preset in ("default", "paper"):
            loop = ClosedLoop(load_mission(mission_name), load_hyperparameters(preset), PAPER)
            g_ref = gains_of_state(
                loop, simulate_reference(loop, 100.0, rtol=1e-13, atol=1e-13).y[:, -1])
            t_ref = median_time(
                functools.partial(simulate_reference, loop, 100.0, rtol=1e-9, atol=1e-9), 1)
            for integrator, kw in SETTINGS:
                go = functools.partial(simulate, loop, 100.0, integrator=integrator, chunks=1,
                                       **kw)
                wall = timed(go, args.repeat)
                run = go()
                rms = run.rms_last()
                results["runs"].append({
                    "mission": mission_name, "hyperparameters": preset,
                    "integrator": label(integrator, kw), "wall_s": wall,
                    "real_time_factor": 100.0 / wall, "records": int(run.t.size),
                    "max_rel_gain_error": float(np.max(np.abs(run.gains - g_ref) / np.abs(g_ref))),
                    "rms_last_20s_m": max(rms["x"], rms["y"], rms["z"]),
                    "solve_ivp_rtol1e-9_s": t_ref,
                })
    loop = ClosedLoop(load_mission("helix"), load_hyperparameters("default"), PAPER)
    results["length"] = []
    for duration in (25.0, 50.0, 100.0, 200.0, 400.0):
        wall = timed(functools.partial(simulate, loop, duration, chunks=1), args.repeat)
        results["length"].append({"duration_s": duration, "wall_s": wall,
                                  "us_per_sim_second": wall / duration * 1e6})
    cli = functools.partial(simulate, loop, 100.0)  # as `learn` calls it: 50 progress chunks
    results["default_with_progress_chunks_s"] = timed(cli, args.repeat)

    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    print(f"first run after install (fresh process, empty numba cache): "
          f"{results['first_run_s']:.2f} s; next process (cache loaded): "
          f"{results['second_process_s']:.2f} s")
    print(f"{'mission':9} {'hyper':8} {'integrator':18} {'wall':>8} {'x real time':>11} "
          f"{'records':>7} {'gain err':>9} {'RMS [m]':>8}")
    for r in results["runs"]:
        print(f"{r['mission']:9} {r['hyperparameters']:8} {r['integrator']:18} "
              f"{r['wall_s'] * 1e3:6.1f}ms {r['real_time_factor']:11.0f} {r['records']:7d} "
              f"{r['max_rel_gain_error']:9.1e} {r['rms_last_20s_m']:8.4f}")
    print("solve_ivp DOP853 rtol 1e-9, RHS called from Python (the reference path): "
          + ", ".join(f"{r['mission']}/{r['hyperparameters']} {r['solve_ivp_rtol1e-9_s']:.3f} s"
                      for r in results["runs"][:: len(SETTINGS)]))
    print("helix, default integrator, cost against run length:")
    for r in results["length"]:
        print(f"  {r['duration_s']:5.0f} s: {r['wall_s'] * 1e3:6.1f} ms "
              f"({r['us_per_sim_second']:.0f} us per simulated second)")
    print(f"helix 100 s with learn's 50 progress chunks: "
          f"{results['default_with_progress_chunks_s'] * 1e3:.1f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
