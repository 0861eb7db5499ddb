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


def _number(kind: type, minimum: float, inclusive: bool, what: str, bound: str,
            maximum: float | None = None, unit: str = ""):
    """An argparse type: a finite ``kind`` above (or at, if ``inclusive``) ``minimum`` and,
    if given, at most ``maximum`` (``unit`` follows it in the message); ``what`` and
    ``bound`` word the first two errors."""

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
        if not (math.isfinite(value) and (value >= minimum if inclusive else value > minimum)):
            raise argparse.ArgumentTypeError(f"must be {bound}, got {text!r}")
        if maximum is not None and value > maximum:
            top = maximum if kind is int else f"{maximum:g}"
            raise argparse.ArgumentTypeError(f"must be at most {top}{unit}, got {text!r}")
        return value

    return parse


def _seconds(maximum: float, positive: bool = True):
    """Seconds in (0, maximum] (or [0, maximum] if not ``positive``)."""
    if positive:
        return _number(float, 0.0, False, "a number of seconds", "a positive number of seconds",
                       maximum, " s")
    return _number(float, 0.0, True, "a number", "a non-negative number", maximum, " s")


# Upper bounds of the command-line numbers: each keeps a typo from starting absurd work or
# allocating absurd memory (README, "Bad input"); the libraries check the same limits.
MAX_SEED = 2**32 - 1            # numpy's legacy seeding (scipy's differential evolution)
MAX_FLIGHT_S = 3600.0           # a target flight's noise, wind and record are held in memory
MAX_SEEDS = 100                 # validate: 4 controllers x seeds flights
MAX_VALIDATE_FLIGHT_S = 14400.0  # validate: 4 x seeds x duration, every record kept (46 KB/s)
MAX_DELAY_S = 1.0               # feedback delay (its delay line is allocated per flight)
MAX_MOTOR_LAG_S = 1.0
MAX_GUST_M_S = 50.0
MAX_PHASE_MARGIN_DEG = 90.0     # a pure integrator's margin: more is not a sensible request
MAX_BUDGET = 100_000            # tune points (about an hour per 1e5 on one core, source)
MAX_WORKERS = 256
MAX_TIMEOUT_S = 3600.0          # connect and health timeouts
MAX_BOOT_S = 600.0
MAX_LATENCY_S = 10.0            # packets held in the simulated link for this long

_positive_seconds = _number(float, 0.0, False, "a number of seconds",
                            "a positive number of seconds")
_non_negative_seconds = _number(float, 0.0, True, "a number", "a non-negative number")
_positive_int = _number(int, 1, True, "a whole number", "at least 1")
_positive_number = _number(float, 0.0, False, "a number", "a positive number")
_seed = _number(int, 0, True, "a whole number", "a whole number >= 0", MAX_SEED,
                " (seeds are 32-bit)")


def _path(text: str) -> Path:
    """An argparse type: a path that is not empty (``""`` would mean the current folder)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path names no file or folder")
    return Path(text)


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
    learn.add_argument("--vehicle", default="paper", metavar="NAME|PATH",
                       help="source vehicle profile: paper (default), x500, sih-quadx or a "
                       "vehicle .toml file")
    learn.add_argument("--integrator", choices=("dopri5", "rk4"), default="dopri5",
                       help="dopri5: adaptive Dormand-Prince 5(4), rtol 1e-8 (default); "
                       "rk4: fixed-step RK4")
    learn.add_argument("--step", type=_positive_seconds, default=0.01, metavar="S",
                       help="rk4 step [s] (default 0.01); an rk4 run of more than 1e+07 "
                       "steps is refused")
    learn.add_argument("--out", type=_path, default=None, metavar="PATH",
                       help="gains file to write (default: logs/gains.toml)")
    learn.add_argument("--plots", type=_path, default=None, metavar="DIR",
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
    val.add_argument("--vehicle", default="x500", metavar="NAME|PATH",
                     help="target vehicle: x500 (default), paper, sih-quadx or a vehicle "
                     ".toml file")
    val.add_argument("--target", choices=("plant", "rotorpy"), default="plant",
                     help="plant: this project's target plant (default); rotorpy: RotorPy's "
                     "multirotor (optional extra; about 3x real time, control at 250 Hz)")
    val.add_argument("--seeds", type=_number(int, 1, True, "a whole number", "at least 1",
                                             MAX_SEEDS), default=5,
                     help=f"seeds per controller (5; at most {MAX_SEEDS}, and 4 x seeds x "
                     f"duration at most {MAX_VALIDATE_FLIGHT_S:g} s of flight)")
    val.add_argument("--duration", type=_positive_seconds, default=60.0, metavar="S",
                     help=f"flight length [s] (default 60; at most {MAX_FLIGHT_S:g})")
    val.add_argument("--settle", type=_non_negative_seconds, default=10.0, metavar="S",
                     help="score from this time on [s] (default 10)")
    val.add_argument("--feedforward", action="store_true",
                     help="send the mission's velocity as feed-forward (default: position only)")
    val.add_argument("--mapping", default="matched",
                     help="gains to PX4: matched (default), structure-aware, one-to-one")
    val.add_argument("--min-phase-margin", type=_phase_margin, default=45.0, metavar="DEG",
                     help="lower each mapped attitude P until its attitude loop has this phase "
                     "margin on the vehicle (default 45; 0: off; at most 90)")
    val.add_argument("--motor-lag", type=_seconds(MAX_MOTOR_LAG_S), default=None, metavar="S",
                     help="motor time constant up [s] (down is twice it); default the "
                     f"vehicle's; at most {MAX_MOTOR_LAG_S:g}")
    val.add_argument("--delay", type=_seconds(MAX_DELAY_S, positive=False), default=None,
                     metavar="S", help="feedback delay [s] (default 0.010): a whole number of "
                     f"the target's steps (1 ms; rotorpy 4 ms), at most {MAX_DELAY_S:g}")
    val.add_argument("--gusts", type=_number(float, 0.0, True, "a number", "a non-negative "
                                             "number", MAX_GUST_M_S, " m/s"),
                     default=0.0, metavar="M_S",
                     help="wind gust standard deviation [m/s] (default 0: calm; at most "
                     f"{MAX_GUST_M_S:g})")
    val.add_argument("--out", type=_path, default=None, metavar="DIR",
                     help="folder for figures and comparison.json (default: logs/validate-MISSION)")
    val.add_argument("--no-plots", action="store_true", help="skip the figures")
    val.add_argument("--against", nargs="+", type=Path, default=None, metavar="FILE",
                     help="predict real flights instead: PX4 ULogs (.ulg, .ulg.gz) or .npz "
                     "extracts, each flown in the target with its own setpoints, start and "
                     "parameters; real vs predicted RMS per flight (no gains file needed)")
    val.add_argument("--estimator", choices=("drawn", "recorded"), default="drawn",
                     help="with --against: the environment's estimator error drawn per seed "
                     "(default), or each flight's own (estimate minus the simulator's truth, "
                     "when the log has it)")
    val.add_argument("--environment", default="default", metavar="NAME",
                     help="sensors, estimator and delays of the target: default, or px4-gps "
                     "(PX4's EKF with GPS, as calibrated on real PX4 SITL flights)")
    val.add_argument("--record", type=_path, default=None, metavar="DIR",
                     help="record every simulated flight to DIR/CONTROLLER-seedN.mcap, as fly "
                     "records its flights (for replay and report)")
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
    tune.add_argument("--budget", type=_number(int, 1, True, "a whole number", "at least 1",
                                               MAX_BUDGET), default=None, metavar="N",
                      help="points to evaluate (grid: first N; random: 100; de: 300; at most "
                      f"{MAX_BUDGET})")
    tune.add_argument("--objective", choices=("source", "transfer", "combined"),
                      default="source",
                      help="source: learning-run RMS vs thresholds; transfer: learned gains "
                      "as PX4 parameters in the target over the baseline; combined: both "
                      "(<= 1 meets the thresholds and transfers within 1.3x)")
    tune.add_argument("--workers", type=_number(int, 1, True, "a whole number", "at least 1",
                                                MAX_WORKERS), default=None, metavar="K",
                      help=f"worker processes (default: all cores; at most {MAX_WORKERS})")
    tune.add_argument("--dask", default=None, metavar="ADDRESS",
                      help="send the work to a dask.distributed scheduler, e.g. tcp://host:8786")
    tune.add_argument("--seed", type=_seed, default=0,
                      help=f"random and de seed (default 0; 0 to {MAX_SEED})")
    tune.add_argument("--out", type=_path, default=None, metavar="DIR",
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
    export.add_argument("--vehicle", default="x500", metavar="NAME|PATH",
                        help="x500 (default), paper, sih-quadx or a vehicle .toml file")
    export.add_argument("--mapping", default="matched",
                        help="matched (default), structure-aware, one-to-one")
    export.add_argument("--xy", default="mean", choices=("mean", "x", "y"),
                        help="PX4 shares x and y gains: which to use (default mean)")
    export.add_argument("--clamp", action="store_true",
                        help="bring out-of-range values into range (compensated, reported)")
    export.add_argument("--min-phase-margin", type=_phase_margin, default=45.0, metavar="DEG",
                        help="lower each attitude P until its attitude loop has this phase "
                        "margin on the vehicle (default 45; 0: off; at most 90)")
    export.add_argument("--environment", default="default", metavar="NAME",
                        help="delays and filters for the margin check: default or px4-gps")
    export.add_argument("--out", type=_path, default=None, metavar="PREFIX",
                        help="output path without suffix (default: logs/params/VEHICLE)")
    export.add_argument("--json", action="store_true", help="print the parameters as JSON")
    export.set_defaults(func=cmd_params_export)

    _add_param_steps(psub)
    _add_fly(sub)
    _add_sim_vehicle(sub)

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


def _vehicle(name_or_path: str):
    """The profile of ``--vehicle``: a built-in name (paper, x500, sih-quadx) or the path of a
    vehicle file; an unknown name or a bad file is one line (VehicleError, a ValueError)."""
    from sim.vehicles import get_vehicle

    try:
        return get_vehicle(name_or_path)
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

    if args.against:
        return _validate_against(args)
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
        if vehicle.rotors.thrust_model != "quadratic":
            raise RcacError(f"--target rotorpy: RotorPy's rotors are quadratic in speed; vehicle "
                            f"{vehicle.name!r} has a {vehicle.rotors.thrust_model} thrust model")
        if args.gusts:
            raise RcacError("--gusts is not supported with --target rotorpy")
        rates = {"rate_loop_hz": 250.0, "attitude_loop_hz": 250.0, "position_loop_hz": 50.0}
        fly = fly_rotorpy
    env = TargetEnvironment(sensors=sensors, wind=WindProfile(gust_std_m_s=args.gusts), **rates)
    if args.delay is not None:
        _check_delay(args.delay, 1.0 / (env.rate_loop_hz if fly else env.physics_hz),
                     args.target)
    if args.settle >= args.duration:
        raise RcacError(f"--settle {args.settle:g} s must be shorter than --duration "
                        f"{args.duration:g} s")
    try:
        scenario = TargetScenario(mission, vehicle, env, args.duration, args.feedforward,
                                  args.settle)
    except ValueError as exc:
        raise RcacError(f"--duration: {exc}") from None
    total = 4 * args.seeds * args.duration
    if total > MAX_VALIDATE_FLIGHT_S:
        raise RcacError(f"--seeds {args.seeds} x --duration {args.duration:g} s: the 4 "
                        f"controllers would fly {total:g} s in all (about "
                        f"{total * 46e3 / 1e9:.2g} GB of records held in memory); at most "
                        f"{MAX_VALIDATE_FLIGHT_S:g} s, e.g. --seeds {args.seeds} --duration "
                        f"{MAX_VALIDATE_FLIGHT_S / (4 * args.seeds):g}")
    out = args.out or logs_dir() / f"validate-{mission.name}"
    _writable_folder(out)
    if args.record is not None:
        _writable_folder(args.record)
    with progress_bar(f"validate {mission.name} on {vehicle.name}") as advance:
        cmp = compare(scenario, gains, args.seeds, mapping, progress=advance,
                      min_phase_margin_deg=args.min_phase_margin,
                      **({"fly": fly} if fly else {}))
    out.mkdir(parents=True, exist_ok=True)
    doc = cmp.as_json() | {"gains_file": str(args.gains or _gains_path(None)),
                           "target": args.target}
    if args.record is not None:
        doc["recordings"] = _record_comparison(cmp, args.record, doc)
    (out / "comparison.json").write_text(json.dumps(doc, indent=2))
    plots = []
    if not args.no_plots:
        from rcac_companion.validation_plots import write_validation_plots

        plots = write_validation_plots(cmp, out)
    for warning in doc["mapping_warnings"]:
        print(warning, file=sys.stderr)
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        from rcac_companion.report_tables import print_validation

        print_validation(cmp, out, len(plots))
    return 0


def _check_delay(delay_s: float, step_s: float, target: str) -> None:
    """The target holds the feedback in a line of whole steps (``step_s``: the physics step,
    or RotorPy's control tick): refuse a delay between two of them rather than round it
    (0.0004 s was flown as no delay at all)."""
    steps = delay_s / step_s
    if abs(steps - round(steps)) > 1e-6:
        below, above = math.floor(steps) * step_s, math.ceil(steps) * step_s
        raise RcacError(f"--delay {delay_s:g} s is not a whole number of the {target} "
                        f"target's {step_s * 1e3:g} ms steps (it would be flown as "
                        f"{round(steps) * step_s:g} s); give {below:g} or {above:g}")


def _environment(name: str, delay: float | None = None, motor_lag=None):
    from sim.environment import ENVIRONMENTS

    if name not in ENVIRONMENTS:
        raise RcacError(f"unknown environment {name!r}; choices: {', '.join(ENVIRONMENTS)}")
    return ENVIRONMENTS[name]


def _validate_against(args: argparse.Namespace) -> int:
    from rcac_companion.progress import progress_bar
    from rcac_companion.real_flights import compare_flights

    vehicle = _vehicle(args.vehicle)
    if vehicle.rotors is None:
        raise RcacError(f"vehicle {vehicle.name!r} has no rotor data for the target plant")
    env = _environment(args.environment)
    for path in args.against:
        if not path.is_file():
            raise RcacError(f"--against {path}: no such file")
    with progress_bar(f"predicting {len(args.against)} real flight(s) on {vehicle.name}") as adv:
        doc = compare_flights(args.against, vehicle, env, args.seeds, progress=adv,
                              estimator=args.estimator)
    doc["environment"] = args.environment
    if args.json:
        print(json.dumps(_json_safe(doc), indent=2))
    else:
        from rcac_companion.report_tables import print_against

        print_against(doc)
    return 0


def _record_comparison(cmp, folder: Path, doc: dict) -> list[str]:
    """Every run of a comparison as a flight recording (MCAP), named CONTROLLER-seedN."""
    from rcac_companion.records.recorder import record_target_run

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for label, runs in cmp.runs.items():
        ctrl = cmp.controllers.get(label)
        for run in runs:
            meta = {"controller": label, "vehicle": doc["vehicle"], "mission": doc["mission"],
                    "feedforward": doc["feedforward"], "target": doc["target"],
                    "gains_file": doc["gains_file"]}
            if ctrl is not None and ctrl.px4_parameters:
                meta["px4_parameters"] = ctrl.px4_parameters
            path = folder / f"{label}-seed{run.seed}.mcap"
            paths.append(str(record_target_run(run, path, mission_name=doc["mission"],
                                               metadata=meta)))
    return paths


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
    _writable_folder(out)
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
    from rcac_companion.px4_mapping import (
        Mapping,
        gains_to_px4,
        sign_warnings,
        with_phase_margin,
        write_qgc_params,
    )

    path = _gains_path(args.gains)
    gains = load_gains(path)
    vehicle = _vehicle(args.vehicle)
    mapped = with_phase_margin(gains_to_px4(gains.values, vehicle, Mapping.parse(args.mapping),
                                            args.xy, clamp=args.clamp),
                               vehicle, _environment(args.environment), args.min_phase_margin)
    prefix = args.out or logs_dir() / "params" / vehicle.name
    if prefix.is_dir():
        raise RcacError(f"--out {prefix}: is a folder; give a path without suffix, e.g. "
                        f"{prefix / vehicle.name}")
    _writable_folder(prefix.parent)
    params_file = prefix.with_suffix(".params")
    json_file = prefix.with_suffix(".json")
    warnings = sign_warnings(mapped)
    doc = {"vehicle": vehicle.name, "mapping": mapped.mapping.value, "xy_policy": mapped.xy_policy,
           "gains_file": str(path), "parameters": mapped.values, "report": mapped.report(),
           "clamped": list(mapped.clamped), "warnings": warnings}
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
    for line in warnings:
        print(line, file=sys.stderr, flush=True)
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
    from rcac_companion.learn import MAX_DURATION_S, check_step

    if duration > MAX_DURATION_S:
        raise RcacError(f"--duration {duration:g} s: at most {MAX_DURATION_S:g} s")
    try:
        check_step(duration, args.step, args.integrator)
    except ValueError as exc:
        raise RcacError(f"--step: {exc}") from None

    out = args.out if args.out is not None else default_gains_path()
    if out.is_dir():
        raise RcacError(f"--out {out}: is a folder; give the gains file to write, e.g. "
                        f"{out / 'gains.toml'}")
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


# ---------------------------------------------------------------------- flight commands
_fraction = _number(float, 0.0, True, "a number", "a number >= 0")
_phase_margin = _number(float, 0.0, True, "a number of degrees", "a number >= 0",
                        MAX_PHASE_MARGIN_DEG, " deg")
_timeout = _seconds(MAX_TIMEOUT_S)
_speed_factor = _number(float, 0.01, True, "a number", "at least 0.01", 100.0)


def _geofence(text: str):
    parts = text.split(",")
    try:
        r, h = (float(x) for x in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected RADIUS,HEIGHT in metres, "
                                         "e.g. 30,20") from None
    if not (r > 0 and h > 0 and math.isfinite(r) and math.isfinite(h)):
        raise argparse.ArgumentTypeError(f"{text!r}: radius and height must be positive")
    return r, h


def _triple(text: str):
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        v = ()
    if len(v) != 3 or not all(math.isfinite(x) for x in v):
        raise argparse.ArgumentTypeError(f"{text!r}: expected N,E,D in metres")
    return v


def _add_parameter_source(p: argparse.ArgumentParser) -> None:
    group = p.add_mutually_exclusive_group()
    group.add_argument("--gains", type=Path, default=None, metavar="FILE",
                       help="gains file to map and upload (default: logs/gains.toml, as "
                       "learn writes it)")
    group.add_argument("--params", default=None, metavar="baseline|degraded|FILE",
                       help="a PX4 parameter set instead: baseline (PX4 v1.15 defaults), "
                       "degraded (every default gain x 0.5), or a .params / .json file")
    p.add_argument("--vehicle", default="x500", metavar="NAME|PATH",
                   help="vehicle profile for the mapping (and the simulated vehicle): x500 "
                   "(default), paper, sih-quadx or a vehicle .toml file")
    p.add_argument("--clamp", action="store_true",
                   help="bring mapped values outside PX4's ranges into range, compensated "
                   "(as validate does); without it they are refused")
    p.add_argument("--allow-out-of-range", action="store_true",
                   help="send values outside PX4's ranges as they are, each one reported "
                   "(PX4 stores them; e.g. the degraded set's MPC_XY_VEL_P_ACC 0.9)")
    p.add_argument("--mapping", default="matched",
                   help="gains to PX4: matched (default), structure-aware, one-to-one")
    p.add_argument("--min-phase-margin", type=_phase_margin, default=45.0, metavar="DEG",
                   help="lower each mapped attitude P until its attitude loop has this phase "
                   "margin on the vehicle profile (default 45; 0: off; at most 90); a "
                   "parameter set below 30 deg is flown only with a warning")


def _add_connect(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", default=None, metavar="URL",
                   help="MAVSDK URL of the vehicle, e.g. udpin://0.0.0.0:14540 (PX4 SITL), "
                   "serial:///dev/ttyAMA0:921600; default: a simulated vehicle started here")
    p.add_argument("--connect-timeout", type=_timeout, default=20.0, metavar="S",
                   help="wait this long for the autopilot to answer (default 20 s; at most "
                   f"{MAX_TIMEOUT_S:g})")


def _add_fly(sub) -> None:
    fly = sub.add_parser(
        "fly", help="upload the gains and fly a mission in offboard mode (simulated vehicle "
        "unless --connect)",
        description="Connect to the vehicle (a simulated PX4 started here unless --connect), "
        "back up and upload the mapped gains with read-back and rollback, take off, fly the "
        "mission in offboard mode, land; every flight recorded to MCAP.")
    fly.add_argument("mission", help="waypoint, helix or the path of a mission .toml file")
    _add_parameter_source(fly)
    _add_connect(fly)
    fly.add_argument("--speed-factor", type=_speed_factor, default=1.0, metavar="F",
                     help="vehicle seconds per wall second (the simulated vehicle runs at it; "
                     "give PX4 SITL's own); default 1, in [0.01, 100]")
    fly.add_argument("--feedforward", action="store_true",
                     help="send the reference velocity with the position (as validate "
                     "--feedforward); default position only")
    fly.add_argument("--duration", type=_seconds(MAX_FLIGHT_S), default=60.0, metavar="S",
                     help=f"mission length [s] (default 60, as validate; at most {MAX_FLIGHT_S:g})")
    fly.add_argument("--settle", type=_non_negative_seconds, default=10.0, metavar="S",
                     help="score the tracking error from this mission time on (default 10)")
    fly.add_argument("--rate", type=_number(float, 1.0, True, "a number", "at least 1", 200.0,
                                            " Hz"), default=50.0, metavar="HZ",
                     help="setpoint rate (default 50 Hz, in [1, 200])")
    fly.add_argument("--max-error", type=_positive_number, default=2.0, metavar="M",
                     help="abort when the tracking error exceeds this (default 2 m)")
    fly.add_argument("--geofence", type=_geofence, default=(30.0, 20.0), metavar="R,H",
                     help="abort outside this cylinder about home: radius, height [m] "
                     "(default 30,20); a mission that leaves it is refused before take-off")
    fly.add_argument("--link-loss", choices=("land", "hold", "keep"), default="land",
                     help="what PX4 does if the link is lost, set for the flight and restored "
                     "after: land (NAV_DLL_ACT 3, default), hold (1), keep the vehicle's")
    fly.add_argument("--health-timeout", type=_timeout, default=90.0, metavar="S",
                     help="wait this long for a healthy, armable vehicle (default 90 s; at most "
                     f"{MAX_TIMEOUT_S:g})")
    fly.add_argument("--dry-run", action="store_true",
                     help="connect, print the parameter diff, upload nothing, do not fly")
    fly.add_argument("--restore-after", action="store_true",
                     help="put the backed-up gains back after landing")
    fly.add_argument("--record", type=Path, default=None, metavar="PATH",
                     help="recording file (default logs/flights/<UTC time>-<mission>.mcap)")
    fly.add_argument("--no-record", action="store_true", help="do not record the flight")
    fly.add_argument("--rerun", default=None, metavar="SPEC",
                     help="live view: spawn, serve[:PORT], connect:URL or save:FILE.rrd")
    fly.add_argument("--seed", type=_seed, default=0,
                     help=f"the simulated vehicle's noise seed (default 0; 0 to {MAX_SEED})")
    fly.add_argument("--json", action="store_true", help="print the summary as JSON")
    fly.set_defaults(func=cmd_fly)


def _add_sim_vehicle(sub) -> None:
    sv = sub.add_parser(
        "sim-vehicle", help="run the simulated PX4 vehicle (for QGroundControl, MAVProxy, "
        "pymavlink, MAVSDK)",
        description="A simulated PX4 v1.15 vehicle on MAVLink/UDP, as PX4 SITL: it sends to "
        "14550 (ground station) and 14540 (API/offboard) on 127.0.0.1 from 18570 and 14580, "
        "shifted by --instance, and answers whoever talks to it.")
    sv.add_argument("--speed-factor", type=_speed_factor, default=1.0, metavar="F",
                    help="vehicle seconds per wall second (default 1, in [0.01, 100])")
    sv.add_argument("--vehicle", default="x500", metavar="NAME|PATH",
                    help="x500 (default), paper, sih-quadx or a vehicle .toml file")
    sv.add_argument("--seed", type=_seed, default=0,
                    help=f"noise, wind and packet-loss seed (default 0; 0 to {MAX_SEED})")
    sv.add_argument("--instance", type=_number(int, 0, True, "a whole number", "at least 0",
                                               100), default=0, metavar="N",
                    help="shift every port by N, as PX4 SITL instances do (default 0; at most "
                    "100)")
    sv.add_argument("--bind", default="127.0.0.1", metavar="ADDR",
                    help="address to bind (default 127.0.0.1; 0.0.0.0 to accept other hosts)")
    sv.add_argument("--remote", default="127.0.0.1", metavar="ADDR",
                    help="where to send until someone talks to us (default 127.0.0.1)")
    sv.add_argument("--boot-time", type=_seconds(MAX_BOOT_S, positive=False), default=5.0,
                    metavar="S", help="vehicle time until GPS and estimator are healthy "
                    f"(default 5 s; at most {MAX_BOOT_S:g})")
    sv.add_argument("--start", type=_triple, default=(-0.5, -0.3, 1.5), metavar="N,E,D",
                    help="where it stands in PX4's local frame (default -0.5,-0.3,1.5)")
    faults = sv.add_argument_group("faults")
    faults.add_argument("--packet-loss", type=_number(float, 0.0, True, "a number",
                                                      "a number >= 0", 0.99),
                        default=0.0, metavar="P",
                        help="drop each packet, both ways, with probability P (at most 0.99)")
    faults.add_argument("--latency", type=_seconds(MAX_LATENCY_S, positive=False), default=0.0,
                        metavar="S", help="delay each packet, both ways, by S (vehicle time; "
                        f"at most {MAX_LATENCY_S:g})")
    faults.add_argument("--cut-link-at", type=_non_negative_seconds, default=None,
                        metavar="S", help="cut both links at vehicle time S")
    faults.add_argument("--cut-link-for", type=_positive_seconds, default=math.inf,
                        metavar="S", help="for S seconds (default: for good)")
    faults.add_argument("--refuse-param", action="append", default=[], metavar="NAME",
                        help="refuse PARAM_SET of NAME (the old value is echoed); repeatable")
    faults.add_argument("--glitch-at", type=_non_negative_seconds, default=None, metavar="S",
                        help="add an estimate glitch at vehicle time S")
    faults.add_argument("--glitch-offset", type=_triple, default=(3.0, 0.0, 0.0),
                        metavar="N,E,D", help="its position offset (default 3,0,0 m)")
    faults.add_argument("--glitch-duration", type=_positive_seconds, default=2.0, metavar="S",
                        help="its length (default 2 s)")
    sv.add_argument("--stats", type=Path, default=None, metavar="FILE",
                    help="write the run's statistics (JSON) here on exit")
    sv.set_defaults(func=cmd_sim_vehicle)


def _add_param_steps(psub) -> None:
    for name, helptext in (
            ("diff", "compare the vehicle's parameters with a gains file or parameter set"),
            ("upload", "back up, upload with read-back, roll back on failure"),
            ("backup", "save the vehicle's parameters to a QGroundControl .params file"),
            ("restore", "write a .params backup back to the vehicle, verified")):
        p = psub.add_parser(name, help=helptext, description=helptext[0].upper() + helptext[1:])
        if name == "restore":
            p.add_argument("backup", type=Path, help="the .params file (a fly backup)")
            p.add_argument("--vehicle", default="x500", metavar="NAME|PATH",
                           help="simulated vehicle profile when no --connect: x500 (default), "
                           "paper, sih-quadx or a vehicle .toml file")
        elif name == "backup":
            p.add_argument("--all", action="store_true",
                           help="every parameter the vehicle has (default: the gains)")
            p.add_argument("--out", type=Path, default=None, metavar="FILE",
                           help="default logs/params/backup-<UTC time>.params")
            p.add_argument("--vehicle", default="x500", metavar="NAME|PATH",
                           help="simulated vehicle profile when no --connect: x500 (default), "
                           "paper, sih-quadx or a vehicle .toml file")
        else:
            _add_parameter_source(p)
            if name == "upload":
                p.add_argument("--backup", type=Path, default=None, metavar="FILE",
                               help="default logs/params/backup-<UTC time>.params")
        _add_connect(p)
        p.add_argument("--json", action="store_true", help="print the result as JSON")
        p.set_defaults(func=cmd_params_step, params_step=name)


def _say(args: argparse.Namespace):
    def say(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    return say


def _parameter_source(args: argparse.Namespace, vehicle):
    from rcac_companion.flight.session import (
        PARAMETER_SETS,
        file_parameters,
        gains_parameters,
        named_parameters,
    )

    if args.params is not None:
        if args.params in PARAMETER_SETS:
            return named_parameters(args.params, vehicle)
        path = Path(args.params)
        if not path.is_file():
            raise RcacError(f"--params {args.params}: not baseline, degraded or a file")
        return file_parameters(path)
    return gains_parameters(_gains_path(args.gains), vehicle, args.clamp, args.mapping,
                            min_phase_margin_deg=args.min_phase_margin)


def _run_async(coro):
    import asyncio

    try:
        return asyncio.run(coro)
    except KeyboardInterrupt:
        raise RcacError("interrupted a second time: stopped at once; check the vehicle "
                        "(it is in PX4's Hold or Land mode, not offboard)") from None


def cmd_fly(args: argparse.Namespace) -> int:
    from rcac_companion.flight.connection import parse_connection_url
    from rcac_companion.flight.display import print_flight_summary
    from rcac_companion.flight.offboard_flight import FlightPlan, Geofence
    from rcac_companion.flight.session import FlyRequest, flight_stem, fly_session
    from rcac_companion.missions import load_mission
    from rcac_companion.paths import logs_dir

    mission = load_mission(args.mission)
    vehicle = _vehicle(args.vehicle)
    if args.connect is not None:
        parse_connection_url(args.connect)  # a bad URL is one line, before anything else
    source = _parameter_source(args, vehicle)
    plan = FlightPlan(mission, duration_s=args.duration, settle_s=args.settle,
                      rate_hz=args.rate, feedforward=args.feedforward,
                      speed_factor=args.speed_factor, max_error_m=args.max_error,
                      geofence=Geofence(*args.geofence))
    stem = flight_stem(logs_dir(), mission.name)
    record_path = None if args.no_record else (args.record or stem.with_suffix(".mcap"))
    if record_path is not None:
        _writable_folder(record_path.parent)
        if record_path.exists():
            raise RcacError(f"--record {record_path}: exists (a recording is never "
                            "overwritten)")
    _writable_folder(stem.parent)
    if args.rerun:
        from rcac_companion.records.live import import_rerun, parse_rerun_spec

        parse_rerun_spec(args.rerun)
        import_rerun()  # not installed: one line now, not after the upload
    say = _say(args)
    if args.gains is None and args.params is None:
        say(f"gains: {_gains_path(None)} (the last learn)")
    for note in source.notes:
        if note.startswith(("CLAMPED", "MARGIN", "WARNING")):
            say(note)
    req = FlyRequest(plan=plan, source=source, vehicle=vehicle, connect_url=args.connect,
                     out_stem=stem, record=record_path is not None, record_path=record_path,
                     rerun=args.rerun, dry_run=args.dry_run, restore_after=args.restore_after,
                     allow_out_of_range=args.allow_out_of_range,
                     link_loss=args.link_loss, health_timeout_s=args.health_timeout,
                     connect_timeout_s=args.connect_timeout,
                     sim_args=["--seed", str(args.seed)], say=say)
    summary = _run_async(fly_session(req))
    if args.json:
        print(json.dumps(_json_safe(summary), indent=2))
    elif summary["result"] == "dry-run":
        from rcac_companion.report_tables import print_parameter_diff

        print_parameter_diff(summary["diff"], summary["parameters"])
    else:
        print_flight_summary(summary)
    if summary["result"] == "aborted":
        print(f"rcac-companion: error: flight aborted: {summary['reason']}", file=sys.stderr)
        return EXIT_FAILURE
    return 0


def _json_safe(doc):
    """NaN and infinities as null, numpy numbers as floats (JSON has neither)."""
    if isinstance(doc, dict):
        return {k: _json_safe(v) for k, v in doc.items()}
    if isinstance(doc, list | tuple):
        return [_json_safe(v) for v in doc]
    if isinstance(doc, float) or hasattr(doc, "item"):
        v = float(doc)
        return v if math.isfinite(v) else None
    return doc


def cmd_sim_vehicle(args: argparse.Namespace) -> int:
    from sim.mavlink_link import LinkFaults
    from sim.mavlink_vehicle import Glitch, SimVehicleConfig, run_vehicle

    vehicle = _vehicle(args.vehicle)
    try:
        faults = LinkFaults(args.packet_loss, args.latency, args.cut_link_at, args.cut_link_for)
        glitch = (None if args.glitch_at is None else
                  Glitch(args.glitch_at, args.glitch_duration, args.glitch_offset))
        config = SimVehicleConfig(vehicle, seed=args.seed, speed_factor=args.speed_factor,
                                  instance=args.instance, bind_address=args.bind,
                                  remote_address=args.remote, boot_s=args.boot_time,
                                  start_ned_m=args.start, faults=faults,
                                  refuse_parameters=tuple(args.refuse_param), glitch=glitch,
                                  stats_path=args.stats)
    except ValueError as exc:
        raise RcacError(str(exc)) from None
    unknown = [n for n in args.refuse_param if n not in _px4_names()]
    if unknown:
        raise RcacError(f"--refuse-param: unknown parameter(s) {', '.join(unknown)}")
    run_vehicle(config, announce=lambda line: print(line, flush=True))
    return 0


def _px4_names():
    from sim.px4_parameters import PX4_PARAMETERS

    return PX4_PARAMETERS


def cmd_params_step(args: argparse.Namespace) -> int:
    from datetime import UTC, datetime

    from rcac_companion.flight import param_commands as pc
    from rcac_companion.flight.connection import parse_connection_url
    from rcac_companion.flight.session import file_parameters
    from rcac_companion.paths import logs_dir

    if args.connect is not None:
        parse_connection_url(args.connect)
    say = _say(args)
    step = args.params_step
    vehicle = _vehicle(args.vehicle)
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    default_backup = logs_dir() / "params" / f"backup-{stamp}.params"
    if step == "restore":
        source = file_parameters(args.backup)
        work = lambda ap: pc.restore(ap, source)  # noqa: E731
    elif step == "backup":
        out = args.out or default_backup
        _writable_folder(out.parent)
        names = None if args.all else [n for n in _gain_upload_names()]
        work = lambda ap: pc.backup(ap, names, out, vehicle.name)  # noqa: E731
    else:
        source = _parameter_source(args, vehicle)
        if step == "diff":
            work = lambda ap: pc.diff(ap, source)  # noqa: E731
        else:
            from rcac_companion.flight.session import check_values

            check_values(source, args.allow_out_of_range, say)
            backup = args.backup or default_backup
            _writable_folder(backup.parent)
            work = lambda ap: pc.upload(ap, source, backup, vehicle.name, say)  # noqa: E731
    doc = _run_async(pc.with_autopilot(args.connect, vehicle.name, say, work,
                                       args.connect_timeout))
    if args.json:
        print(json.dumps(_json_safe(doc), indent=2))
    elif "diff" in doc:
        from rcac_companion.report_tables import print_parameter_diff

        print_parameter_diff(doc["diff"], doc.get("parameters", ""))
    for key in ("params_backup", "restored", "uploaded"):
        if key in doc and not args.json:
            value = doc[key]
            print(f"{key.replace('_', ' ')}: "
                  f"{value if isinstance(value, str) else len(value)}")
    return 0


def _gain_upload_names() -> list[str]:
    from sim.px4_parameters import GAIN_PARAMETERS

    return [*GAIN_PARAMETERS, "MC_ROLLRATE_K", "MC_PITCHRATE_K", "MC_YAWRATE_K"]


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
