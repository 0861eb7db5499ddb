"""The ``rcac-companion`` command: thin argument parsing over the library.

Errors the user can act on are printed as one line, ``rcac-companion: error: ...``, with a
non-zero exit status (2 for bad usage, 1 for everything else); no traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

from rcac_companion import __version__
from rcac_companion.errors import RcacError

EXIT_FAILURE, EXIT_USAGE = 1, 2


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"rcac-companion: error: {message} (see {self.prog} --help)\n")


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (math.isfinite(value) and value > 0.0):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="rcac-companion",
        description="Learn multirotor P-PI gains with CT-RCAC and carry them to PX4.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    learn = sub.add_parser(
        "learn",
        help="learn the 18 gains from zero in one run of the ideal 12-dof model",
        description="Learn the 18 P-PI gains from zero in one CT-RCAC run of the ideal "
        "12-dof model; write a gains file and the paper's figure set.",
    )
    learn.add_argument("--mission", default="helix",
                       help="waypoint, helix (default) or the path of a mission .toml file")
    learn.add_argument("--duration", type=_positive_seconds, default=None, metavar="S",
                       help="run length [s] (default: the mission's duration_s, 100 s)")
    learn.add_argument("--hyperparameters", default="default", metavar="NAME|PATH",
                       help="preset (default, paper, paper-literal) or a .toml file")
    learn.add_argument("--vehicle", default="paper",
                       help="source vehicle profile: paper (default) or x500")
    learn.add_argument("--integrator", choices=("dopri5", "rk4"), default="dopri5",
                       help="dopri5: adaptive Dormand-Prince 5(4), rtol 1e-8 (default); "
                       "rk4: fixed-step RK4")
    learn.add_argument("--step", type=_positive_seconds, default=0.01, metavar="S",
                       help="rk4 step [s] (default 0.01)")
    learn.add_argument("--out", type=Path, default=None, metavar="PATH",
                       help="gains file to write (default: logs/gains.toml)")
    learn.add_argument("--plots", type=Path, default=None, metavar="DIR",
                       help="folder for the figures (default: logs/plots/learn-MISSION)")
    learn.add_argument("--no-plots", action="store_true", help="skip the figures")
    learn.add_argument("--json", action="store_true",
                       help="print gains and summary as JSON on stdout")
    learn.set_defaults(func=cmd_learn)
    return parser


def cmd_learn(args: argparse.Namespace) -> int:
    from rcac_companion.gains import save_gains
    from rcac_companion.hyperparameters import load_hyperparameters
    from rcac_companion.learn import RMS_WINDOW_S, learn_gains
    from rcac_companion.missions import load_mission
    from rcac_companion.paths import default_gains_path, default_learning_plots_dir
    from rcac_companion.progress import progress_bar
    from sim.vehicles import get_vehicle

    mission = load_mission(args.mission)
    hp = load_hyperparameters(args.hyperparameters)
    try:
        vehicle = get_vehicle(args.vehicle)
    except ValueError as exc:
        raise RcacError(str(exc)) from None
    duration = mission.duration_s if args.duration is None else args.duration
    if args.step > duration:
        raise RcacError(f"--step {args.step:g} s is longer than the run ({duration:g} s)")

    started = time.perf_counter()
    with progress_bar(f"learning {mission.name}, {duration:g} s", enabled=True) as advance:
        run, gains = learn_gains(mission, hp, vehicle, duration, args.step, progress=advance,
                                 integrator=args.integrator)
    compute_s = time.perf_counter() - started

    out = args.out if args.out is not None else default_gains_path()
    save_gains(gains, out)
    plots: list[Path] = []
    if not args.no_plots:
        from rcac_companion.learning_plots import write_learning_plots

        plot_dir = args.plots or default_learning_plots_dir(mission.name)
        plots = write_learning_plots(run, plot_dir, title=f"learning, {mission.name}")

    rms = run.rms_last(RMS_WINDOW_S)
    summary = {
        "gains": gains.as_dict(),
        f"rms_last_{RMS_WINDOW_S:g}s": rms,
        "mission": mission.name,
        "duration_s": duration,
        "integrator": args.integrator,
        "hyperparameters": hp.name,
        "vehicle": vehicle.name,
        "gains_file": str(out),
        "plots": [str(p) for p in plots],
        "compute_s": compute_s,
    }
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        from rcac_companion.report_tables import print_learning_summary

        print_learning_summary(summary, mission.name)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``rcac-companion``; returns the exit status."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # usage errors, --help, --version
        return int(exc.code or 0)
    try:
        return args.func(args)
    except RcacError as exc:
        print(f"rcac-companion: error: {exc}", file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print("rcac-companion: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
