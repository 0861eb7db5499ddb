"""``rcac-companion validate``: baseline, degraded and learned gains in the target
plant, or (``--against``) real flights predicted.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rcac_companion.cli.common import (
    MAX_DELAY_S,
    MAX_FLIGHT_S,
    MAX_GUST_M_S,
    MAX_MOTOR_LAG_S,
    MAX_SEEDS,
    MAX_VALIDATE_FLIGHT_S,
    check_delay,
    check_writable_folder,
    environment_named,
    gains_path,
    json_safe,
    non_negative_seconds,
    number_type,
    path_type,
    phase_margin_type,
    positive_seconds,
    seconds_type,
    vehicle_profile,
)
from rcac_companion.errors import RcacError


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``validate`` on the CLI's subparsers."""
    val = sub.add_parser(
        "validate",
        help="compare baseline, degraded and learned gains in the realistic target plant",
        description="Fly PX4 defaults (baseline), every default gain x 0.5 (degraded), the "
        "learned gains as PX4 parameters (learned_px4) and the paper's law with the learned "
        "gains (learned_ppi) in the target plant, on the same mission and seeds.",
    )
    val.add_argument("gains", nargs="?", type=Path, default=None,
                     help="gains file (default: logs/gains.toml, as written by learn)")
    val.add_argument("--mission", default=None,
                     help="waypoint, helix (default) or a path; with --against: the mission "
                     "the flights flew (default: an app recording's own; for a ULog the first "
                     "of helix, waypoint that its setpoints fit)")
    val.add_argument("--vehicle", default="x500", metavar="NAME|PATH",
                     help="target vehicle: x500 (default), paper, sih-quadx or a vehicle "
                     ".toml file")
    val.add_argument("--target", choices=("plant", "rotorpy"), default="plant",
                     help="plant: this project's target plant (default); rotorpy: RotorPy's "
                     "multirotor (optional extra; about 3x real time, control at 250 Hz)")
    val.add_argument("--seeds", type=number_type(int, 1, True, "a whole number", "at least 1",
                                             MAX_SEEDS), default=5,
                     help=f"seeds per controller (5; at most {MAX_SEEDS}, and 4 x seeds x "
                     f"duration at most {MAX_VALIDATE_FLIGHT_S:g} s of flight)")
    val.add_argument("--duration", type=positive_seconds, default=60.0, metavar="S",
                     help=f"flight length [s] (default 60; at most {MAX_FLIGHT_S:g})")
    val.add_argument("--settle", type=non_negative_seconds, default=10.0, metavar="S",
                     help="score from this time on [s] (default 10)")
    val.add_argument("--feedforward", action="store_true",
                     help="send the mission's velocity as feed-forward (default: position only)")
    val.add_argument("--mapping", default="matched",
                     help="gains to PX4: matched (default), structure-aware, one-to-one")
    val.add_argument("--min-phase-margin", type=phase_margin_type, default=45.0, metavar="DEG",
                     help="lower each mapped attitude P until its attitude loop has this phase "
                     "margin on the vehicle (default 45; 0: off; at most 90)")
    val.add_argument("--motor-lag", type=seconds_type(MAX_MOTOR_LAG_S), default=None, metavar="S",
                     help="motor time constant up [s] (down is twice it); default the "
                     f"vehicle's; at most {MAX_MOTOR_LAG_S:g}")
    val.add_argument("--delay", type=seconds_type(MAX_DELAY_S, positive=False), default=None,
                     metavar="S", help="feedback delay [s] (default 0.010): a whole number of "
                     f"the target's steps (1 ms; rotorpy 4 ms), at most {MAX_DELAY_S:g}")
    val.add_argument("--gusts", type=number_type(float, 0.0, True, "a number", "a non-negative "
                                             "number", MAX_GUST_M_S, " m/s"),
                     default=0.0, metavar="M_S",
                     help="wind gust standard deviation [m/s] (default 0: calm; at most "
                     f"{MAX_GUST_M_S:g})")
    val.add_argument("--out", type=path_type, default=None, metavar="DIR",
                     help="folder for figures and comparison.json (default: logs/validate-MISSION)")
    val.add_argument("--no-plots", action="store_true", help="skip the figures")
    val.add_argument("--against", nargs="+", type=Path, default=None, metavar="FILE",
                     help="predict real flights instead: the app's recordings (.mcap), PX4 "
                     "ULogs (.ulg, .ulg.gz) or .npz extracts, each flown in the target with its "
                     "own setpoints, start and parameters; real vs predicted RMS per flight (no "
                     "gains file needed; how the start is found: docs/prediction.md)")
    val.add_argument("--estimator", choices=("drawn", "recorded"), default="drawn",
                     help="with --against: the environment's estimator error drawn per seed "
                     "(default), or each flight's own (estimate minus the simulator's truth, "
                     "when the log has it)")
    val.add_argument("--environment", default=None, metavar="NAME",
                     help="sensors, estimator and delays of the target: "
                     "default, or px4-gps (PX4's EKF with GPS, as calibrated on real PX4 SITL "
                     "flights); without it the one `identify` chose for --vehicle's profile, "
                     "else default")
    val.add_argument("--record", type=path_type, default=None, metavar="DIR",
                     help="record every simulated flight to DIR/CONTROLLER-seedN.mcap, as fly "
                     "records its flights (for replay and report)")
    val.add_argument("--json", action="store_true", help="print the comparison as JSON")
    val.set_defaults(func=cmd_validate)


def cmd_validate(args: argparse.Namespace) -> int:
    from rcac_companion.gains import load_gains
    from rcac_companion.missions import load_mission
    from rcac_companion.paths import logs_dir
    from rcac_companion.progress import progress_bar
    from rcac_companion.transfer.px4_mapping import Mapping
    from rcac_companion.transfer.target import TargetScenario
    from rcac_companion.transfer.validate import compare
    if args.against:
        return _validate_against(args)
    gains = load_gains(gains_path(args.gains))
    mission = load_mission(args.mission or "helix")
    mapping = Mapping.parse(args.mapping)
    vehicle = vehicle_profile(args.vehicle)
    if vehicle.rotors is None:
        raise RcacError(f"vehicle {vehicle.name!r} has no rotor data for the target plant")
    if args.motor_lag is not None:
        vehicle = vehicle.with_motor_lag(args.motor_lag, 2.0 * args.motor_lag)
    env, fly = target_environment(args, vehicle)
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
    check_writable_folder(out)
    if args.record is not None:
        check_writable_folder(args.record)
    with progress_bar(f"validate {mission.name} on {vehicle.name}") as advance:
        cmp = compare(scenario, gains, args.seeds, mapping, progress=advance,
                      min_phase_margin_deg=args.min_phase_margin,
                      **({"fly": fly} if fly else {}))
    out.mkdir(parents=True, exist_ok=True)
    doc = cmp.as_json() | {"gains_file": str(args.gains or gains_path(None)),
                           "target": args.target}
    if args.record is not None:
        doc["recordings"] = _record_comparison(cmp, args.record, doc)
    (out / "comparison.json").write_text(json.dumps(doc, indent=2))
    plots = []
    if not args.no_plots:
        from rcac_companion.transfer.plots import write_validation_plots

        plots = write_validation_plots(cmp, out)
    for warning in doc["mapping_warnings"]:
        print(warning, file=sys.stderr)
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        from rcac_companion.cli.tables import print_validation

        print_validation(cmp, out, len(plots))
    return 0



def target_environment(args: argparse.Namespace, vehicle):
    """(environment, fly function or None for our plant) of ``--target``, ``--delay`` and
    ``--gusts``; a delay between two of the target's steps is refused."""
    from sim.environment import TargetEnvironment
    from sim.sensors import SensorProfile
    from sim.wind import WindProfile

    sensors = SensorProfile() if args.delay is None else SensorProfile(delay_s=args.delay)
    env = TargetEnvironment(sensors=sensors, wind=WindProfile(gust_std_m_s=args.gusts))
    if getattr(args, "environment", None) is not None:  # a named one, --delay/--gusts over it
        import dataclasses

        env = environment_named(args.environment)
        if args.delay is not None:
            env = dataclasses.replace(env, sensors=dataclasses.replace(env.sensors,
                                                                       delay_s=args.delay))
        env = dataclasses.replace(env, wind=WindProfile(gust_std_m_s=args.gusts))
    fly = None
    if args.target == "rotorpy":
        from rcac_companion.transfer.rotorpy_target import (
            ROTORPY_DEFAULT_DELAY_S,
            ROTORPY_RATES_HZ,
            fly_rotorpy,
            require_rotorpy,
            rotorpy_environment,
        )

        require_rotorpy()
        if vehicle.rotors.thrust_model != "quadratic":
            raise RcacError(f"--target rotorpy: RotorPy's rotors are quadratic in speed; vehicle "
                            f"{vehicle.name!r} has a {vehicle.rotors.thrust_model} thrust model")
        if args.gusts:
            raise RcacError("--gusts is not supported with --target rotorpy")
        if args.delay is None:
            print(f"note: --target rotorpy holds the feedback in whole 4 ms control "
                  f"ticks: delay {ROTORPY_DEFAULT_DELAY_S * 1e3:g} ms (the plant's "
                  f"default is 10 ms); --delay sets it", file=sys.stderr)
        else:
            check_delay(args.delay, 1.0 / ROTORPY_RATES_HZ["rate_loop_hz"], args.target)
        env = rotorpy_environment(env, args.delay)
        fly = fly_rotorpy
    elif args.delay is not None:
        check_delay(args.delay, 1.0 / env.physics_hz, args.target)
    return env, fly

def against_environment(asked: str | None, vehicle) -> str:
    """The environment to predict real flights in: ``asked``, else the one ``identify`` chose
    for this profile (its ``[provenance]``: from the log's own estimator accuracy and delays;
    said on stderr), else ``default``."""
    from sim.environment import ENVIRONMENTS

    if asked is not None:
        return asked
    chosen = vehicle.provenance.get("environment")
    if isinstance(chosen, str) and chosen in ENVIRONMENTS:
        print(f"environment {chosen}: the one identify chose for {vehicle.name} (its "
              "provenance); --environment overrides it", file=sys.stderr)
        return chosen
    return "default"


def _validate_against(args: argparse.Namespace) -> int:
    """``validate --against``: each real flight's mission and start found (the app's
    recordings carry them; a ULog's setpoints are fitted to ``--mission``, or to each
    built-in mission in turn), then predicted in the target model."""
    from rcac_companion.missions import load_mission
    from rcac_companion.progress import progress_bar
    from rcac_companion.transfer.real_flights import compare_flights

    vehicle = vehicle_profile(args.vehicle)
    if vehicle.rotors is None:
        raise RcacError(f"vehicle {vehicle.name!r} has no rotor data for the target plant")
    args.environment = against_environment(args.environment, vehicle)
    env = environment_named(args.environment)
    mission = load_mission(args.mission) if args.mission is not None else None
    for path in args.against:
        if not path.is_file():
            raise RcacError(f"--against {path}: no such file")
    with progress_bar(f"predicting {len(args.against)} real flight(s) on {vehicle.name}") as adv:
        doc = compare_flights(args.against, vehicle, env, args.seeds, progress=adv,
                              estimator=args.estimator, mission=mission)
    doc["environment"] = args.environment
    if args.json:
        print(json.dumps(json_safe(doc), indent=2))
    else:
        from rich.console import Console

        from rcac_companion.cli.tables import print_against

        print_against(doc)
        console = Console()  # prose wraps at the console's width, as the tables fit it
        for f in doc["flights"]:
            console.print(f"{f['label']}: {f['start']['text']}", markup=False, highlight=False)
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
