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
    fly.add_argument("mission", help="waypoint, helix, identify (the identification flight: "
                     "excitation, recorded, then identify) or the path of a mission .toml file")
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
    ident = fly.add_argument_group("fly identify")
    ident.add_argument("--tilt-limit", type=number_type(float, 5.0, True, "a number of degrees",
                                                        "at least 5", 45.0, " deg"),
                       default=20.0, metavar="DEG",
                       help="abort (Hold, land) above this tilt; every attitude command stays "
                       "within half of it (default 20)")
    ident.add_argument("--excitation", choices=("multistep", "chirp"), default="multistep",
                       help="roll, pitch and yaw inputs: 3-2-1-1 multi-steps and their mirror "
                       "(default) or short chirps")
    ident.add_argument("--amplitude", type=number_type(float, 0.0, False, "a number of degrees",
                                                       "positive", 15.0, " deg"),
                       default=6.0, metavar="DEG",
                       help="roll and pitch step height (default 6 deg)")
    ident.add_argument("--altitude", type=number_type(float, 1.0, True, "a number of metres",
                                                      "at least 1", 20.0, " m"),
                       default=3.0, metavar="M", help="height of the flight (default 3 m)")
    ident.add_argument("--out", type=Path, default=None, metavar="PATH",
                       help="vehicle file identify writes (default: beside the recording, "
                       "<recording>.toml)")
    ident.add_argument("--mass", type=number_type(float, 0.0, False, "a number of kilograms",
                                                  "a positive mass in kg", 1000.0, " kg"),
                       default=None, metavar="KG",
                       help="the vehicle's mass for identify (default: the base profile's)")
    ident.add_argument("--base", default=None, metavar="NAME|PATH",
                       help="identify's base profile (default: x500's numbers on the "
                       "vehicle's CA_* geometry)")
    ident.add_argument("--force", action="store_true",
                       help="write the vehicle file even when the fit is poor")
    ident.add_argument("--no-log-download", action="store_true",
                       help="do not set PX4's logging profile nor fetch its ULog after landing "
                       "(identify on the recording)")
    ident.add_argument("--no-reboot", action="store_true",
                       help="do not reboot the vehicle (disarmed, before take-off) when "
                       "SDLOG_PROFILE had to change: PX4 applies it at boot only, so the "
                       "ULog then keeps its old rates and identify uses the recording")
    add_learning_arguments(fly)
    fly.set_defaults(func=cmd_fly)


IDENTIFY_ONLY = ("out", "mass", "base", "force")


DEFAULT_R_THETA_SCALE = 100.0
DEFAULT_SWING_M = 0.1  # rcac_companion.flight.swing_monitor.SwingLimits().amplitude_m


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
    g.add_argument("--learn-hover", choices=("hold", "parameter"), default="hold",
                   help="the law's thrust scale: hold (measured in PX4's Hold after the "
                   "take-off, MPC_THR_HOVER if that fails; default) or parameter "
                   "(MPC_THR_HOVER as the vehicle has it)")
    g.add_argument("--learn-swing", type=float, default=None, metavar="M",
                   help="back an axis' horizontal outer gains off (x0.85 each time, to x0.6 "
                   "at most) when its tracking error swings at 0.2-1.5 Hz, this far and not "
                   f"dying out, during the mission; 0: never (default {DEFAULT_SWING_M:g} m)")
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
        given += ["learn_hover"] if args.learn_hover != "hold" else []
        given += ["learn_swing"] if args.learn_swing is not None else []
        if given:
            raise RcacError(f"--{given[0].replace('_', '-')} needs --learn-in-flight")
        return None
    from rcac_companion.flight.inflight_learning import InFlightLearning, start_gains
    from rcac_companion.flight.learning_supervisor import SupervisorLimits
    from rcac_companion.flight.swing_monitor import SwingLimits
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
    amplitude = DEFAULT_SWING_M if args.learn_swing is None else args.learn_swing
    swing = SwingLimits(amplitude_m=amplitude) if amplitude != 0 else None
    if swing is not None and not args.rate > 2.0 * swing.band_hz[1]:
        raise RcacError(f"--rate {args.rate:g} Hz: the swing monitor's band (up to "
                        f"{swing.band_hz[1]:g} Hz) needs a setpoint rate above "
                        f"{2.0 * swing.band_hz[1]:g} Hz (or --learn-swing 0)")
    return InFlightLearning(start, load_hyperparameters(args.learn_hyperparameters), limits,
                            learn=not args.no_adapt, upload_learned=args.upload_learned,
                            mapping=args.mapping, clamp=args.clamp,
                            min_phase_margin_deg=args.min_phase_margin,
                            r_theta_scale=args.learn_r_theta_scale,
                            measure_hover=args.learn_hover == "hold",
                            swing=swing)


def cmd_fly(args: argparse.Namespace) -> int:
    from rcac_companion.flight.connection import parse_connection_url
    from rcac_companion.flight.display import print_flight_summary
    from rcac_companion.flight.offboard_flight import FlightPlan, Geofence
    from rcac_companion.flight.ringing import RingingLimits
    from rcac_companion.flight.session import FlyRequest, flight_stem, fly_session
    from rcac_companion.missions import load_mission
    from rcac_companion.paths import logs_dir

    if args.mission == "identify":
        learning = [o for o in ("learn_in_flight", "start_gains", "upload_learned", "no_adapt")
                    if getattr(args, o, None)]
        if learning:
            raise RcacError(f"--{learning[0].replace('_', '-')}: not for fly identify (its "
                            "flight excites the attitude; learning in flight flies a mission)")
        return cmd_fly_identify(args)
    given = [f"--{k}" for k in IDENTIFY_ONLY if getattr(args, k) not in (None, False)]
    if given:
        raise RcacError(f"{', '.join(given)}: only for fly identify")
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


def cmd_fly_identify(args: argparse.Namespace) -> int:
    """``fly identify``: the identification flight (rcac_companion.flight.
    identification_flight), then ``identify`` on its ULog when one was fetched, else on its
    recording; the vehicle file beside the recording (or ``--out``)."""
    from rcac_companion.cli.identify import _name, _print
    from rcac_companion.flight.connection import parse_connection_url
    from rcac_companion.flight.identification_flight import (
        ExcitationPlan,
        IdentificationFlight,
        identification_mission,
    )
    from rcac_companion.flight.offboard_flight import FlightPlan, Geofence
    from rcac_companion.flight.session import FlyRequest, ParameterSource, flight_stem, fly_session
    from rcac_companion.paths import logs_dir

    vehicle = vehicle_profile(args.vehicle)
    if args.connect is not None:
        parse_connection_url(args.connect)
    if args.no_record:
        raise RcacError("fly identify records the flight (the fit reads it): --no-record "
                        "is not for it")
    excitation = ExcitationPlan(attitude_deg=args.amplitude, tilt_limit_deg=args.tilt_limit,
                                kind=args.excitation, altitude_m=args.altitude)
    excitation.check()
    if excitation.move_m >= args.geofence[0]:
        raise RcacError(f"the identification's {excitation.move_m:g}-m moves do not fit in "
                        f"the geofence radius {args.geofence[0]:g} m")
    mission = identification_mission(excitation)
    plan = FlightPlan(mission, duration_s=excitation.estimated_flight_s(), settle_s=0.0,
                      rate_hz=args.rate, speed_factor=args.speed_factor,
                      max_error_m=args.max_error, geofence=Geofence(*args.geofence))
    if args.gains is not None or args.params is not None:
        source = parameter_source(args, vehicle)
    else:
        source = ParameterSource("set", "the vehicle's own gains", {})
    stem = flight_stem(logs_dir(), mission.name)
    record_path = args.record or stem.with_suffix(".mcap")
    check_writable_folder(record_path.parent)
    if record_path.exists():
        raise RcacError(f"--record {record_path}: exists (a recording is never overwritten)")
    out = args.out or record_path.with_suffix(".toml")
    if out.is_dir():
        raise RcacError(f"--out {out}: is a folder; it names the vehicle file")
    check_writable_folder(out.parent)
    say = stderr_say(args)
    log_path = None if args.no_log_download else stem.with_suffix(".ulg")

    def factory(ap, flight_plan, observers, stop, display):
        return IdentificationFlight(ap, flight_plan, excitation, observers, stop, display,
                                    log_path=log_path, reboot_for_log=not args.no_reboot)

    req = FlyRequest(plan=plan, source=source, vehicle=vehicle, connect_url=args.connect,
                     out_stem=stem, record=True, record_path=record_path, rerun=args.rerun,
                     dry_run=args.dry_run, restore_after=args.restore_after,
                     allow_out_of_range=args.allow_out_of_range, link_loss=args.link_loss,
                     health_timeout_s=args.health_timeout,
                     connect_timeout_s=args.connect_timeout,
                     sim_args=["--seed", str(args.seed)], say=say, flight_factory=factory)
    summary = run_async(fly_session(req))
    doc: dict = {"flight": summary, "identification": None}
    code = 0
    if summary["result"] == "dry-run":
        from rcac_companion.cli.tables import print_parameter_diff

        if args.json:
            print(json.dumps(json_safe(doc), indent=2))
        else:
            print_parameter_diff(summary["diff"], summary["parameters"])
        return 0
    if not args.json:
        print_identification_flight(summary)
    if summary["result"] != "completed":
        print(f"rcac-companion: error: flight aborted: {summary['reason']}; not identified",
              file=sys.stderr)
        code = EXIT_FAILURE
    else:
        code = _identify_after(args, summary, out, doc, say, _name, _print)
    if args.json:
        print(json.dumps(json_safe(doc), indent=2))
    return code


def _identify_after(args, summary: dict, out: Path, doc: dict, say, name_of, print_result
                    ) -> int:
    """identify on the fetched ULog, else the recording; the file written, the result in
    ``doc``; an identification that refuses is one line and EXIT_FAILURE."""
    from rcac_companion.identification.identify import identify

    ulog = (summary.get("identification") or {}).get("ulog") or {}
    use_ulog = bool(ulog.get("path")) and ulog.get("profile_in_effect", False)
    log = Path(ulog["path"]) if use_ulog else Path(summary["recording"])
    why = ("the autopilot's ULog" if use_ulog else "the flight recording" + (
        " (the ULog was logged without the identification profile)" if ulog.get("path")
        else ""))
    say(f"identify on {log}: {why}")
    try:
        result = identify([log], base=args.base, mass_kg=args.mass, name=name_of(out),
                          force=args.force)
    except RcacError as exc:
        print(f"rcac-companion: error: identify {log}: {exc}", file=sys.stderr)
        doc["identification"] = {"log": str(log), "error": str(exc)}
        return EXIT_FAILURE
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(result.text, encoding="utf-8")
    doc["identification"] = result.as_json() | {"out": str(out), "log": str(log)}
    if not args.json:
        print_result(result, out, [])
    return 0



def print_identification_flight(summary: dict) -> None:
    """The identification flight in a few lines: result, flight time and tilt, the windows,
    what arrived, the stream rates and the log."""
    rep = summary.get("identification") or {}
    print(f"fly identify ({summary['parameters']}) on {summary['vehicle']}: "
          f"{summary['result']}" + (f" - {summary['reason']}" if summary.get("reason") else ""))
    if rep.get("flight_time_s") is not None:
        print(f"  {rep['flight_time_s']:.1f} s in the air (estimated "
              f"{rep['estimated_flight_time_s']:.1f} s); max tilt {rep['max_tilt_deg']:.1f} deg "
              f"(limit {rep['tilt_limit_deg']:g})")
    windows = rep.get("windows") or []
    if windows:
        print("  windows: " + ", ".join(f"{w['name']} {w['end_s'] - w['start_s']:.1f} s"
                                       for w in windows))
    samples = rep.get("samples") or {}
    if samples:
        print(f"  received: IMU {samples['imu']['rate_hz']:.0f} Hz, motor outputs "
              f"{samples['motors']['rate_hz']:.0f} Hz; hover thrust "
              + (f"{rep['hover_thrust']:.3f} ({rep['hover_from']})"
                 if rep.get("hover_thrust") is not None else "not measured"))
    rates = rep.get("stream_rates") or {}
    if rates:
        up = [n for n, r in rates.items() if r["result"] == 0]
        back = [n for n, r in rates.items() if r["restored"] == 0]
        print(f"  stream rates: {len(up)} of {len(rates)} raised, {len(back)} put back to the "
              "defaults" + (f" ({rep['stream_rates_note']})" if rep.get("stream_rates_note")
                            else ""))
    ulog = rep.get("ulog") or {}
    if ulog.get("path"):
        prof = ulog.get("profile") or {}
        print(f"  autopilot log: {ulog['path']} ({ulog.get('size_bytes', 0) / 1e6:.1f} MB; "
              f"SDLOG_PROFILE {prof.get('before')} -> {prof.get('after')}"
              + (", rebooted" if ulog.get("rebooted") else "")
              + (", put back" if ulog.get("profile_restored") else "") + ")")
    elif ulog.get("note"):
        print(f"  autopilot log: {ulog['note']}")
    print(f"  recording: {summary.get('recording')}; parameter backup: "
          f"{summary.get('params_backup')}")
