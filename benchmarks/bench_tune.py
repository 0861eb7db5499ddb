"""Speed of `tune` and a comparison of its methods (issue: find the hyperparameters).

    python benchmarks/bench_tune.py [--points 1000] [--compare-budget 200] [--json]

1. 1000 points (random, source objective, waypoint + helix, one 100-s learning run per
   mission each) serially, on 2 worker processes, and on a Dask LocalCluster of 2 worker
   processes on 127.0.0.1; the scaling 1 -> 2 workers and the overhead per point of Dask;
2. grid vs random (Latin hypercube) vs differential evolution at the same budget on the
   default space: best score and how many points met the thresholds (score <= 1).
Every run writes to a fresh temporary folder (nothing is reused).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rcac_companion.tuning.search import Executor, default_space_path, search  # noqa: E402

MISSIONS = ["waypoint", "helix"]


def timed_search(executor, method, budget, chunk_size=16, seed=0):
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        result = search(str(default_space_path()), MISSIONS, method, budget, "source",
                        executor, Path(tmp), seed=seed, chunk_size=chunk_size)
        return time.perf_counter() - t, result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1000)
    ap.add_argument("--compare-budget", type=int, default=None,
                    help="points per method (default: the full grid of the default space)")
    ap.add_argument("--skip-speed", action="store_true", help="only compare the methods")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    out: dict = {}
    # warm the compile cache so that no variant pays the first compile
    timed_search(Executor(1), "random", 2)
    if args.compare_budget is None:
        from rcac_companion.tuning.search import grid_points, load_space

        args.compare_budget = len(grid_points(load_space(default_space_path())))
    if not args.skip_speed:
        speed(args, out)
    compare_methods(args, out)
    report(args, out)
    return 0


def speed(args, out) -> None:
    serial = Executor(1)
    out["serial_s"], res = timed_search(serial, "random", args.points)
    out["failed"] = sum(r["status"] != "ok" for r in res.results)
    pool = Executor(2)
    try:
        timed_search(pool, "random", 4)  # start the workers
        out["two_workers_s"], _ = timed_search(pool, "random", args.points)
    finally:
        pool.close()
    try:
        from distributed import LocalCluster

        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                          dashboard_address=None) as cluster:
            dask_exec = Executor(1, cluster.scheduler_address)
            try:
                timed_search(dask_exec, "random", 4)
                out["dask_two_workers_s"], _ = timed_search(dask_exec, "random", args.points)
            finally:
                dask_exec.close()
    except ImportError:
        out["dask_two_workers_s"] = None



def compare_methods(args, out) -> None:
    out["methods"] = {}
    pool = Executor(2)
    try:
        for method in ("grid", "random", "de"):
            seconds, res = timed_search(pool, method, args.compare_budget)
            ok = [r for r in res.results if r["status"] == "ok"]
            out["methods"][method] = {
                "points": len(res.results), "seconds": seconds,
                "best": res.best["score"] if res.best else None,
                "meeting_thresholds": sum(r["score"] <= 1.0 for r in ok),
                "failed": len(res.results) - len(ok),
            }
    finally:
        pool.close()


def report(args, out) -> None:
    if args.json:
        print(json.dumps(out, indent=2))
        return
    n = args.points
    if "serial_s" in out:
        speed_report(out, n)
    print(f"methods at a budget of {args.compare_budget} points (2 workers):")
    for method, m in out["methods"].items():
        print(f"  {method:6}: best {m['best']:.3f}, {m['meeting_thresholds']} points meet the "
              f"thresholds, {m['failed']} failed, {m['seconds']:.1f} s ({m['points']} points)")


def speed_report(out, n) -> None:
    print(f"{n} points (random, source objective, waypoint + helix), this machine:")
    print(f"  serial:             {out['serial_s']:6.1f} s ({out['serial_s'] / n * 1e3:.1f} ms per "
          f"point, {out['failed']} failed)")
    print(f"  2 worker processes: {out['two_workers_s']:6.1f} s (speed-up "
          f"{out['serial_s'] / out['two_workers_s']:.2f}x)")
    if out["dask_two_workers_s"] is not None:
        extra = (out["dask_two_workers_s"] - out["two_workers_s"]) / n * 1e3
        print(f"  Dask, 2 workers:    {out['dask_two_workers_s']:6.1f} s ({extra:+.2f} ms per "
              "point against worker processes)")


if __name__ == "__main__":
    sys.exit(main())
