"""``rcac-companion fly``: upload gains and fly a mission in offboard mode.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rcac_companion.cli.common import (
    EXIT_FAILURE,
    MAX_FLIGHT_S,
    MAX_SEED,
    MAX_TIMEOUT_S,
    add_connect,
    add_parameter_source,
    check_writable_folder,
    gains_path,
    geofence_type,
    json_safe,
    non_negative_seconds,
    number_type,
    parameter_source,
    positive_number,
    run_async,
    seconds_type,
    seed_type,
    speed_factor_type,
    stderr_say,
    timeout_type,
    vehicle_profile,
)
from rcac_companion.errors import RcacError


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``fly`` on the CLI's subparsers."""
    fly = sub.add_parser(
        "fly", help="upload the gains and fly a mission in offboard mode (simulated vehicle "
        "unless --connect)",
        description="Connect to the vehicle (a simulated PX4 started here unless --connect), "
        "back up and upload the mapped gains with read-back and rollback, take off, fly the "
        "mission in offboard mode, land; every flight recorded to MCAP.")
    fly.add_argument("mission", help="waypoint, helix or the path of a mission .toml file")
    add_parameter_source(fly)
    add_connect(fly)
    fly.add_argument("--speed-factor", type=speed_factor_type, default=1.0, metavar="F",
                     help="vehicle seconds per wall second (the simulated vehicle runs at it; "
                     "give PX4 SITL's own); default 1, in [0.01, 100]")
    fly.add_argument("--feedforward", action="store_true",
                     help="send the reference velocity with the position (as validate "
                     "--feedforward); default position only")
    fly.add_argument("--duration", type=seconds_type(MAX_FLIGHT_S), default=60.0, metavar="S",
                     help=f"mission length [s] (default 60, as validate; at most {MAX_FLIGHT_S:g})")
    fly.add_argument("--settle", type=non_negative_seconds, default=10.0, metavar="S",
                     help="score the tracking error from this mission time on (default 10)")
    fly.add_argument("--rate", type=number_type(float, 1.0, True, "a number", "at least 1", 200.0,
                                            " Hz"), default=50.0, metavar="HZ",
                     help="setpoint rate (default 50 Hz, in [1, 200])")
    fly.add_argument("--max-error", type=positive_number, default=2.0, metavar="M",
                     help="abort when the tracking error exceeds this (default 2 m)")
    fly.add_argument("--max-tilt", type=number_type(float, 0.0, True, "a number",
                                                    "a non-negative number", 89.0, " deg"),
                     default=35.0, metavar="DEG",
                     help="abort when the attitude tilts more than this (default 35 deg; 0: "
                     "off); a mission needing within 10 deg of it is refused before take-off")
    fly.add_argument("--no-ringing-abort", action="store_true",
                     help="only say when the attitude rings (window std, rate RMS and swings "
                     "of roll or pitch past their limits, or the tilt limit), do not abort; "
                     "by default ringing aborts: the backed-up gains are put back in the air "
                     "(verified), then Hold and land")
    fly.add_argument("--geofence", type=geofence_type, default=(30.0, 20.0), metavar="R,H",
                     help="abort outside this cylinder about home: radius, height [m] "
                     "(default 30,20); a mission that leaves it is refused before take-off")
    fly.add_argument("--link-loss", choices=("land", "hold", "keep"), default="land",
                     help="what PX4 does if the link is lost, set for the flight and restored "
                     "after: land (NAV_DLL_ACT 3, default), hold (1), keep the vehicle's")
    fly.add_argument("--health-timeout", type=timeout_type, default=90.0, metavar="S",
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
    fly.add_argument("--seed", type=seed_type, default=0,
                     help=f"the simulated vehicle's noise seed (default 0; 0 to {MAX_SEED})")
    fly.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_learning_arguments(fly)
    fly.set_defaults(func=cmd_fly)


DEFAULT_R_THETA_SCALE = 100.0


def add_learning_arguments(fly: argparse.ArgumentParser) -> None:
    """``--learn-in-flight`` and its options (rcac_companion.flight.inflight_learning)."""
    g = fly.add_argument_group("learning in flight")
    g.add_argument("--learn-in-flight", action="store_true",
                   help="the companion flies the outer P-PI law itself (attitude and thrust "
                   "setpoints at --rate) and adapts its 9 gains with CT-RCAC during the "
                   "mission, under a supervisor that sends the vehicle to Hold on any breach")
    g.add_argument("--start-gains", default=None, metavar="FILE|baseline",
                   help="where the learning starts: a gains file learned for this vehicle, or "
                   "baseline (PX4's default gains in the law's terms); default: the --gains "
                   "file (the last learn's), or baseline with --params")
    g.add_argument("--learn-hyperparameters", default="default", metavar="NAME|PATH",
                   help="CT-RCAC hyperparameters of the x, y, z loops (default: the default "
                   "preset)")
    g.add_argument("--learn-r-theta-scale", type=positive_number, default=DEFAULT_R_THETA_SCALE,
                   metavar="X", help="R_theta of the flight = X times the hyperparameters' "
                   f"(the prior's weight on the start gains; default {DEFAULT_R_THETA_SCALE:g})")
    g.add_argument("--no-adapt", action="store_true",
                   help="with --learn-in-flight: fly the law with the start gains, no adaptation")
    g.add_argument("--upload-learned", action="store_true",
                   help="after a completed learning flight: map the learned gains (--mapping, "
                   "--clamp) and upload them verified; nothing after an aborted one")
    g.add_argument("--learn-watchdog", type=positive_number, default=0.3, metavar="S",
                   help="supervisor: most flight time between two setpoints, and the oldest "
                   "position estimate a setpoint may use (default 0.3 s)")
    g.add_argument("--learn-max-error", type=positive_number, default=1.0, metavar="M",
                   help="supervisor: tracking error bound (default 1 m)")
    g.add_argument("--learn-max-tilt", type=positive_number, default=30.0, metavar="DEG",
                   help="supervisor: measured tilt bound, and the commanded tilt limit "
                   "(default 30 deg)")


def learning_request(args: argparse.Namespace, vehicle, source):
    """The ``FlyRequest.learning`` of ``--learn-in-flight`` (None without it)."""
    opts = ("start_gains", "upload_learned", "no_adapt")
    if not args.learn_in_flight:
        given = [o for o in opts if getattr(args, o)]
        if given:
            raise RcacError(f"--{given[0].replace('_', '-')} needs --learn-in-flight")
        return None
    from rcac_companion.flight.inflight_learning import InFlightLearning, start_gains
    from rcac_companion.flight.learning_supervisor import SupervisorLimits
    from rcac_companion.learning.hyperparameters import load_hyperparameters

    if args.upload_learned and args.restore_after:
        raise RcacError("--upload-learned and --restore-after contradict each other")
    if args.upload_learned and args.no_adapt:
        raise RcacError("--upload-learned with --no-adapt: nothing is learned")
    spec = args.start_gains
    if spec is None:
        spec = source.path if source.kind == "gains" else "baseline"
    start = start_gains(spec, vehicle)
    limits = SupervisorLimits(max_gap_s=args.learn_watchdog,
                              max_estimate_age_s=args.learn_watchdog,
                              max_error_m=args.learn_max_error,
                              max_tilt_deg=min(args.learn_max_tilt, 89.0))
    return InFlightLearning(start, load_hyperparameters(args.learn_hyperparameters), limits,
                            learn=not args.no_adapt, upload_learned=args.upload_learned,
                            mapping=args.mapping, clamp=args.clamp,
                            min_phase_margin_deg=args.min_phase_margin,
                            r_theta_scale=args.learn_r_theta_scale)


def cmd_fly(args: argparse.Namespace) -> int:
    from rcac_companion.flight.connection import parse_connection_url
    from rcac_companion.flight.display import print_flight_summary
    from rcac_companion.flight.offboard_flight import FlightPlan, Geofence
    from rcac_companion.flight.ringing import RingingLimits
    from rcac_companion.flight.session import FlyRequest, flight_stem, fly_session
    from rcac_companion.missions import load_mission
    from rcac_companion.paths import logs_dir

    mission = load_mission(args.mission)
    vehicle = vehicle_profile(args.vehicle)
    if args.connect is not None:
        parse_connection_url(args.connect)  # a bad URL is one line, before anything else
    source = parameter_source(args, vehicle)
    learning = learning_request(args, vehicle, source)
    plan = FlightPlan(mission, duration_s=args.duration, settle_s=args.settle,
                      rate_hz=args.rate, feedforward=args.feedforward,
                      speed_factor=args.speed_factor, max_error_m=args.max_error,
                      geofence=Geofence(*args.geofence))
    stem = flight_stem(logs_dir(), mission.name)
    record_path = None if args.no_record else (args.record or stem.with_suffix(".mcap"))
    if record_path is not None:
        check_writable_folder(record_path.parent)
        if record_path.exists():
            raise RcacError(f"--record {record_path}: exists (a recording is never "
                            "overwritten)")
    check_writable_folder(stem.parent)
    if args.rerun:
        from rcac_companion.records.rerun_sinks import import_rerun, parse_rerun_spec

        parse_rerun_spec(args.rerun)
        import_rerun()  # not installed: one line now, not after the upload
    say = stderr_say(args)
    if args.gains is None and args.params is None:
        say(f"gains: {gains_path(None)} (the last learn)")
    for note in source.notes:
        if note.startswith(("CLAMPED", "MARGIN", "WARNING")):
            say(note)
    req = FlyRequest(plan=plan, source=source, vehicle=vehicle, connect_url=args.connect,
                     out_stem=stem, record=record_path is not None, record_path=record_path,
                     rerun=args.rerun, dry_run=args.dry_run, restore_after=args.restore_after,
                     allow_out_of_range=args.allow_out_of_range,
                     link_loss=args.link_loss, health_timeout_s=args.health_timeout,
                     connect_timeout_s=args.connect_timeout,
                     sim_args=["--seed", str(args.seed)], say=say,
                     ringing=RingingLimits(max_tilt_deg=args.max_tilt,
                                           abort=not args.no_ringing_abort),
                     learning=learning)
    summary = run_async(fly_session(req))
    if args.json:
        print(json.dumps(json_safe(summary), indent=2))
    elif summary["result"] == "dry-run":
        from rcac_companion.cli.tables import print_parameter_diff

        print_parameter_diff(summary["diff"], summary["parameters"])
    else:
        print_flight_summary(summary)
    if summary["result"] == "aborted":
        print(f"rcac-companion: error: flight aborted: {summary['reason']}", file=sys.stderr)
        return EXIT_FAILURE
    return 0
