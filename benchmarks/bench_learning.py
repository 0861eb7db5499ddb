"""Speed and accuracy of one 100-s learning run (issue: learn the 18 gains).

Measures, on this machine, within one invocation (compare ratios, the machine is noisy):

1. the very first run after install: a fresh process with an empty numba cache
   (compile + run), and a second fresh process that loads the cache;
2. warm runs in-process: median wall time of ``simulate`` per mission, hyperparameters and
   integrator setting (adaptive Dormand-Prince tolerances, RK4 steps), the real-time factor;
3. accuracy: largest per-gain relative difference to ``solve_ivp`` (DOP853, rtol 1e-13);
4. cost against run length with the default integrator.

    python benchmarks/bench_learning.py [--repeat N] [--json]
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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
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
