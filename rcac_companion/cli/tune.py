"""``rcac-companion tune``: a hyperparameter search over learning runs.
"""

from __future__ import annotations

import argparse
import json

from rcac_companion.cli.common import (
    MAX_BUDGET,
    MAX_SEED,
    MAX_WORKERS,
    check_writable_folder,
    number_type,
    path_type,
    seed_type,
)
from rcac_companion.errors import RcacError


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``tune`` on the CLI's subparsers."""
    tune = sub.add_parser(
        "tune", help="search CT-RCAC hyperparameters whose single learning run gives good gains",
        description="Search hyperparameters (G_f poles, R_z, R_theta) over a space file; each "
        "point is one learning run per mission. Results stream to DIR/results.jsonl.")
    tune.add_argument("--mission", default="waypoint,helix",
                      help="comma-separated missions scored together (default waypoint,helix)")
    tune.add_argument("--space", default=None, metavar="FILE",
                      help="search space TOML (default: the packaged space-default.toml)")
    tune.add_argument("--method", choices=("grid", "random", "de"), default="random",
                      help="grid, random (Latin hypercube, default) or de (differential "
                      "evolution, scipy)")
    tune.add_argument("--budget", type=number_type(int, 1, True, "a whole number", "at least 1",
                                               MAX_BUDGET), default=None, metavar="N",
                      help="points to evaluate (grid: first N; random: 100; de: 300; at most "
                      f"{MAX_BUDGET})")
    tune.add_argument("--objective", choices=("source", "transfer", "combined", "predicted-px4"),
                      default="source",
                      help="source: learning-run RMS vs thresholds; transfer: learned gains "
                      "as PX4 parameters in the target over the baseline; combined: both "
                      "(<= 1 meets the thresholds and transfers within 1.3x); predicted-px4: "
                      "validate's prediction of the real flight (learned on --vehicle with "
                      "--environment's delays, mapped as fly applies it, flown in the target "
                      "with that vehicle and environment) over the PX4 baseline's")
    tune.add_argument("--vehicle", default="sih-quadx", metavar="NAME|PATH",
                      help="predicted-px4: the vehicle profile learned on and flown "
                      "(default sih-quadx)")
    tune.add_argument("--environment", default="px4-gps", metavar="NAME",
                      help="predicted-px4: the target environment (default px4-gps)")
    tune.add_argument("--px4-ready", action="store_true",
                      help="predicted-px4: learn in PX4's feasible set (learn --px4-ready)")
    tune.add_argument("--workers", type=number_type(int, 1, True, "a whole number", "at least 1",
                                                MAX_WORKERS), default=None, metavar="K",
                      help=f"worker processes (default: all cores; at most {MAX_WORKERS})")
    tune.add_argument("--dask", default=None, metavar="ADDRESS",
                      help="send the work to a dask.distributed scheduler, e.g. tcp://host:8786")
    tune.add_argument("--seed", type=seed_type, default=0,
                      help=f"random and de seed (default 0; 0 to {MAX_SEED})")
    tune.add_argument("--out", type=path_type, default=None, metavar="DIR",
                      help="results folder (default: logs/tune-METHOD)")
    tune.add_argument("--resume", action="store_true",
                      help="continue a search in DIR, skipping finished points")
    tune.add_argument("--no-plots", action="store_true", help="skip the figures")
    tune.add_argument("--json", action="store_true", help="print the summary as JSON")
    tune.set_defaults(func=cmd_tune)


def cmd_tune(args: argparse.Namespace) -> int:
    import os

    from rcac_companion.missions import load_mission
    from rcac_companion.paths import logs_dir
    from rcac_companion.progress import progress_bar
    from rcac_companion.tuning.search import (
        Executor,
        default_space_path,
        load_space,
        search,
        write_best,
    )

    if args.px4_ready and args.objective != "predicted-px4":
        raise RcacError("--px4-ready applies to --objective predicted-px4 only (the other "
                        "objectives learn on the paper's ideal model)")
    missions = [m.strip() for m in args.mission.split(",") if m.strip()]
    if not missions:
        raise RcacError("--mission: give at least one mission")
    for m in missions:
        load_mission(m)  # fail early, with the mission's own message
    space_path = str(args.space or default_space_path())
    load_space(space_path)
    out = args.out or logs_dir() / f"tune-{args.method}"
    check_writable_folder(out)
    workers = args.workers or os.cpu_count() or 1
    executor = Executor(workers, args.dask)
    try:
        with progress_bar(f"tune ({args.method}, {executor.label})") as advance:
            def progress(fraction, best):
                advance(fraction, f"best {best:.4g}" if best < float("inf") else "")

            result = search(space_path, missions, args.method, args.budget, args.objective,
                            executor, out, resume=args.resume, seed=args.seed,
                            progress=progress, vehicle=args.vehicle,
                            environment=args.environment, px4_ready=args.px4_ready)
    finally:
        executor.close()
    best_file = write_best(result, space_path, out / "best-hyperparameters.toml")
    plots = []
    if not args.no_plots and result.results:
        from rcac_companion.tuning.plots import write_tune_plots

        plots = write_tune_plots(result, load_space(space_path), out)
    board = result.leaderboard()
    summary = {
        "method": args.method, "objective": args.objective, "missions": missions,
        "space": space_path, "executor": executor.label, "points": len(result.results),
        "evaluated": result.evaluated, "reused": result.reused, "seconds": result.seconds,
        "failed": sum(r["status"] != "ok" for r in result.results),
        "best": board[0] if board else None,
        "leaderboard": [{"index": r["index"], "score": r["score"], "values": r["values"]}
                        for r in board[:10]],
        "best_hyperparameters": str(best_file) if best_file else None,
        "results": str(out / "results.jsonl"), "plots": [str(p) for p in plots],
    }
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        from rcac_companion.cli.tables import print_tune

        print_tune(summary)
    return 0
