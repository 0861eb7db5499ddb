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


def _number(kind: type, minimum: float, inclusive: bool, what: str, bound: str):
    """An argparse type: a finite ``kind`` above (or at, if ``inclusive``) ``minimum``;
    ``what`` and ``bound`` word the two errors."""

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
        if not (math.isfinite(value) and (value >= minimum if inclusive else value > minimum)):
            raise argparse.ArgumentTypeError(f"must be {bound}, got {text!r}")
        return value

    return parse


_positive_seconds = _number(float, 0.0, False, "a number of seconds",
                            "a positive number of seconds")
_non_negative_seconds = _number(float, 0.0, True, "a number", "a non-negative number")
_positive_int = _number(int, 1, True, "a whole number", "at least 1")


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

    val = sub.add_parser(
        "validate",
        help="compare baseline, degraded and learned gains in the realistic target plant",
        description="Fly PX4 defaults (baseline), every default gain x 0.5 (degraded), the "
        "learned gains as PX4 parameters (learned_px4) and the paper's law with the learned "
        "gains (learned_ppi) in the target plant, on the same mission and seeds.",
    )
    val.add_argument("gains", nargs="?", type=Path, default=None,
                     help="gains file (default: logs/gains.toml, as written by learn)")
    val.add_argument("--mission", default="helix", help="waypoint, helix (default) or a path")
    val.add_argument("--vehicle", default="x500", help="target vehicle: x500 (default) or paper")
    val.add_argument("--target", choices=("plant", "rotorpy"), default="plant",
                     help="plant: this project's target plant (default); rotorpy: RotorPy's "
                     "multirotor (optional extra; about 3x real time, control at 250 Hz)")
    val.add_argument("--seeds", type=_positive_int, default=5, help="seeds per controller (5)")
    val.add_argument("--duration", type=_positive_seconds, default=60.0, metavar="S",
                     help="flight length [s] (default 60)")
    val.add_argument("--settle", type=_non_negative_seconds, default=10.0, metavar="S",
                     help="score from this time on [s] (default 10)")
    val.add_argument("--feedforward", action="store_true",
                     help="send the mission's velocity as feed-forward (default: position only)")
    val.add_argument("--mapping", default="matched",
                     help="gains to PX4: matched (default), structure-aware, one-to-one")
    val.add_argument("--motor-lag", type=_positive_seconds, default=None, metavar="S",
                     help="motor time constant up [s] (down is twice it); default the vehicle's")
    val.add_argument("--delay", type=_non_negative_seconds, default=None, metavar="S",
                     help="feedback delay [s] (default 0.010)")
    val.add_argument("--gusts", type=_non_negative_seconds, default=0.0, metavar="M_S",
                     help="wind gust standard deviation [m/s] (default 0: calm)")
    val.add_argument("--out", type=Path, default=None, metavar="DIR",
                     help="folder for figures and comparison.json (default: logs/validate-MISSION)")
    val.add_argument("--no-plots", action="store_true", help="skip the figures")
    val.add_argument("--json", action="store_true", help="print the comparison as JSON")
    val.set_defaults(func=cmd_validate)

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
    tune.add_argument("--budget", type=_positive_int, default=None, metavar="N",
                      help="points to evaluate (grid: first N; random: 100; de: 300)")
    tune.add_argument("--objective", choices=("source", "transfer", "combined"),
                      default="source",
                      help="source: learning-run RMS vs thresholds; transfer: learned gains "
                      "as PX4 parameters in the target over the baseline; combined: both "
                      "(<= 1 meets the thresholds and transfers within 1.3x)")
    tune.add_argument("--workers", type=_positive_int, default=None, metavar="K",
                      help="worker processes (default: all cores)")
    tune.add_argument("--dask", default=None, metavar="ADDRESS",
                      help="send the work to a dask.distributed scheduler, e.g. tcp://host:8786")
    tune.add_argument("--seed", type=int, default=0, help="random and de seed (default 0)")
    tune.add_argument("--out", type=Path, default=None, metavar="DIR",
                      help="results folder (default: logs/tune-METHOD)")
    tune.add_argument("--resume", action="store_true",
                      help="continue a search in DIR, skipping finished points")
    tune.add_argument("--no-plots", action="store_true", help="skip the figures")
    tune.add_argument("--json", action="store_true", help="print the summary as JSON")
    tune.set_defaults(func=cmd_tune)

    params = sub.add_parser("params", help="PX4 parameters from a gains file")
    psub = params.add_subparsers(dest="params_command", required=True, parser_class=_Parser)
    export = psub.add_parser(
        "export", help="write the learned gains as PX4 parameters (.params and .json)",
        description="Map a gains file to PX4 parameters for a vehicle and write a "
        "QGroundControl .params file and a JSON file. Values outside PX4's ranges are "
        "refused unless --clamp.")
    export.add_argument("gains", nargs="?", type=Path, default=None,
                        help="gains file (default: logs/gains.toml)")
    export.add_argument("--vehicle", default="x500", help="x500 (default) or paper")
    export.add_argument("--mapping", default="matched",
                        help="matched (default), structure-aware, one-to-one")
    export.add_argument("--xy", default="mean", choices=("mean", "x", "y"),
                        help="PX4 shares x and y gains: which to use (default mean)")
    export.add_argument("--clamp", action="store_true",
                        help="bring out-of-range values into range (compensated, reported)")
    export.add_argument("--out", type=Path, default=None, metavar="PREFIX",
                        help="output path without suffix (default: logs/params/VEHICLE)")
    export.add_argument("--json", action="store_true", help="print the parameters as JSON")
    export.set_defaults(func=cmd_params_export)

    from rcac_companion.records.commands import add_records_commands

    add_records_commands(sub)  # replay, report
    return parser


def _writable_folder(path: Path) -> None:
    """Check now, creating nothing, that ``path`` can become a folder we write into, so that
    a bad output path fails before the work rather than after it."""
    probe = Path(path)
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not probe.is_dir():
        raise RcacError(f"{path}: {probe} exists and is not a folder")
    import os

    if not os.access(probe, os.W_OK | os.X_OK):
        raise RcacError(f"{path}: {probe} is not writable")


def _vehicle(name: str):
    from sim.vehicles import get_vehicle

    try:
        return get_vehicle(name)
    except ValueError as exc:
        raise RcacError(str(exc)) from None


def _gains_path(path: Path | None) -> Path:
    from rcac_companion.paths import default_gains_path

    path = path if path is not None else default_gains_path()
    if not path.exists():
        hint = " (run `rcac-companion learn` first)" if path == default_gains_path() else ""
        raise RcacError(f"{path}: no such gains file{hint}")
    return path


def cmd_validate(args: argparse.Namespace) -> int:
    from rcac_companion.gains import load_gains
    from rcac_companion.missions import load_mission
    from rcac_companion.paths import logs_dir
    from rcac_companion.progress import progress_bar
    from rcac_companion.px4_mapping import Mapping
    from rcac_companion.transfer import TargetScenario
    from rcac_companion.validate import compare
    from sim.environment import TargetEnvironment
    from sim.sensors import SensorProfile
    from sim.wind import WindProfile

    gains = load_gains(_gains_path(args.gains))
    mission = load_mission(args.mission)
    mapping = Mapping.parse(args.mapping)
    vehicle = _vehicle(args.vehicle)
    if vehicle.rotors is None:
        raise RcacError(f"vehicle {vehicle.name!r} has no rotor data for the target plant")
    if args.motor_lag is not None:
        vehicle = vehicle.with_motor_lag(args.motor_lag, 2.0 * args.motor_lag)
    sensors = SensorProfile() if args.delay is None else SensorProfile(delay_s=args.delay)
    rates = {}
    fly = None
    if args.target == "rotorpy":
        from rcac_companion.rotorpy_target import fly_rotorpy, require_rotorpy

        require_rotorpy()
        if args.gusts:
            raise RcacError("--gusts is not supported with --target rotorpy")
        rates = {"rate_loop_hz": 250.0, "attitude_loop_hz": 250.0, "position_loop_hz": 50.0}
        fly = fly_rotorpy
    env = TargetEnvironment(sensors=sensors, wind=WindProfile(gust_std_m_s=args.gusts), **rates)
    if args.settle >= args.duration:
        raise RcacError(f"--settle {args.settle:g} s must be shorter than --duration "
                        f"{args.duration:g} s")
    try:
        scenario = TargetScenario(mission, vehicle, env, args.duration, args.feedforward,
                                  args.settle)
    except ValueError as exc:
        raise RcacError(f"--duration: {exc}") from None
    out = args.out or logs_dir() / f"validate-{mission.name}"
    _writable_folder(out)
    with progress_bar(f"validate {mission.name} on {vehicle.name}") as advance:
        cmp = compare(scenario, gains, args.seeds, mapping, progress=advance,
                      **({"fly": fly} if fly else {}))
    out.mkdir(parents=True, exist_ok=True)
    doc = cmp.as_json() | {"gains_file": str(args.gains or _gains_path(None)),
                           "target": args.target}
    (out / "comparison.json").write_text(json.dumps(doc, indent=2))
    plots = []
    if not args.no_plots:
        from rcac_companion.validation_plots import write_validation_plots

        plots = write_validation_plots(cmp, out)
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        from rcac_companion.report_tables import print_validation

        print_validation(cmp, out, len(plots))
    return 0


def cmd_tune(args: argparse.Namespace) -> int:
    import os

    from rcac_companion.missions import load_mission
    from rcac_companion.paths import logs_dir
    from rcac_companion.progress import progress_bar
    from rcac_companion.tune import Executor, default_space_path, load_space, search, write_best

    missions = [m.strip() for m in args.mission.split(",") if m.strip()]
    if not missions:
        raise RcacError("--mission: give at least one mission")
    for m in missions:
        load_mission(m)  # fail early, with the mission's own message
    space_path = str(args.space or default_space_path())
    load_space(space_path)
    out = args.out or logs_dir() / f"tune-{args.method}"
    workers = args.workers or os.cpu_count() or 1
    executor = Executor(workers, args.dask)
    try:
        with progress_bar(f"tune ({args.method}, {executor.label})") as advance:
            def progress(fraction, best):
                advance(fraction, f"best {best:.4g}" if best < float("inf") else "")

            result = search(space_path, missions, args.method, args.budget, args.objective,
                            executor, out, resume=args.resume, seed=args.seed,
                            progress=progress)
    finally:
        executor.close()
    best_file = write_best(result, space_path, out / "best-hyperparameters.toml")
    plots = []
    if not args.no_plots and result.results:
        from rcac_companion.tune_plots import write_tune_plots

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
        from rcac_companion.report_tables import print_tune

        print_tune(summary)
    return 0


def cmd_params_export(args: argparse.Namespace) -> int:
    from rcac_companion.gains import load_gains
    from rcac_companion.paths import logs_dir
    from rcac_companion.px4_mapping import Mapping, gains_to_px4, write_qgc_params

    path = _gains_path(args.gains)
    gains = load_gains(path)
    vehicle = _vehicle(args.vehicle)
    mapped = gains_to_px4(gains.values, vehicle, Mapping.parse(args.mapping), args.xy,
                          clamp=args.clamp)
    prefix = args.out or logs_dir() / "params" / vehicle.name
    _writable_folder(prefix.parent)
    params_file = prefix.with_suffix(".params")
    json_file = prefix.with_suffix(".json")
    doc = {"vehicle": vehicle.name, "mapping": mapped.mapping.value, "xy_policy": mapped.xy_policy,
           "gains_file": str(path), "parameters": mapped.values, "report": mapped.report(),
           "clamped": list(mapped.clamped)}
    params_file.parent.mkdir(parents=True, exist_ok=True)
    # both files or neither: write next to them, then rename
    tmp_params, tmp_json = (p.with_name(f".{p.name}.tmp") for p in (params_file, json_file))
    try:
        write_qgc_params(mapped.values, tmp_params, vehicle.name,
                         f"from {path}, mapping {mapped.mapping.value}, x/y {mapped.xy_policy}")
        tmp_json.write_text(json.dumps(doc, indent=2))
        tmp_params.replace(params_file)
        tmp_json.replace(json_file)
    finally:
        tmp_params.unlink(missing_ok=True)
        tmp_json.unlink(missing_ok=True)
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        from rcac_companion.report_tables import print_params

        print_params(mapped, params_file, json_file)
    return 0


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
    from rcac_companion.learn import MAX_DURATION_S

    if duration > MAX_DURATION_S:
        raise RcacError(f"--duration {duration:g} s: at most {MAX_DURATION_S:g} s")

    out = args.out if args.out is not None else default_gains_path()
    plot_dir = None if args.no_plots else (args.plots or default_learning_plots_dir(mission.name))
    _writable_folder(out.parent)  # fail before the work, not after it
    if plot_dir is not None:
        _writable_folder(plot_dir)
    started = time.perf_counter()
    with progress_bar(f"learning {mission.name}, {duration:g} s", enabled=True) as advance:
        run, gains = learn_gains(mission, hp, vehicle, duration, args.step, progress=advance,
                                 integrator=args.integrator)
    compute_s = time.perf_counter() - started

    plots: list[Path] = []
    if plot_dir is not None:
        from rcac_companion.learning_plots import write_learning_plots

        plots = write_learning_plots(run, plot_dir, title=f"learning, {mission.name}")
    save_gains(gains, out)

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
    except BrokenPipeError:  # e.g. piped into head
        return EXIT_FAILURE
    except OSError as exc:  # an output path that cannot be written, a disk that is full
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        print(f"rcac-companion: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_FAILURE
    except MemoryError:
        print("rcac-companion: error: out of memory (a shorter run or fewer seeds will fit)",
              file=sys.stderr)
        return EXIT_FAILURE
    except KeyboardInterrupt:
        print("rcac-companion: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
