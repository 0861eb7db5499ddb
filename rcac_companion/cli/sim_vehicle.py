"""``rcac-companion sim-vehicle``: the simulated PX4 vehicle on MAVLink/UDP.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from rcac_companion.cli.common import (
    MAX_BOOT_S,
    MAX_LATENCY_S,
    MAX_SEED,
    non_negative_seconds,
    number_type,
    positive_seconds,
    seconds_type,
    seed_type,
    speed_factor_type,
    triple_type,
    vehicle_profile,
)
from rcac_companion.errors import RcacError


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``sim-vehicle`` on the CLI's subparsers."""
    sv = sub.add_parser(
        "sim-vehicle", help="run the simulated PX4 vehicle (for QGroundControl, MAVProxy, "
        "pymavlink, MAVSDK)",
        description="A simulated PX4 v1.15 vehicle on MAVLink/UDP, as PX4 SITL: it sends to "
        "14550 (ground station) and 14540 (API/offboard) on 127.0.0.1 from 18570 and 14580, "
        "shifted by --instance, and answers whoever talks to it.")
    sv.add_argument("--speed-factor", type=speed_factor_type, default=1.0, metavar="F",
                    help="vehicle seconds per wall second (default 1, in [0.01, 100])")
    sv.add_argument("--vehicle", default="x500", metavar="NAME|PATH",
                    help="x500 (default), paper, sih-quadx or a vehicle .toml file")
    sv.add_argument("--seed", type=seed_type, default=0,
                    help=f"noise, wind and packet-loss seed (default 0; 0 to {MAX_SEED})")
    sv.add_argument("--instance", type=number_type(int, 0, True, "a whole number", "at least 0",
                                               100), default=0, metavar="N",
                    help="shift every port by N, as PX4 SITL instances do (default 0; at most "
                    "100)")
    sv.add_argument("--bind", default="127.0.0.1", metavar="ADDR",
                    help="address to bind (default 127.0.0.1; 0.0.0.0 to accept other hosts)")
    sv.add_argument("--remote", default="127.0.0.1", metavar="ADDR",
                    help="where to send until someone talks to us (default 127.0.0.1)")
    sv.add_argument("--boot-time", type=seconds_type(MAX_BOOT_S, positive=False), default=5.0,
                    metavar="S", help="vehicle time until GPS and estimator are healthy "
                    f"(default 5 s; at most {MAX_BOOT_S:g})")
    sv.add_argument("--start", type=triple_type, default=(-0.5, -0.3, 1.5), metavar="N,E,D",
                    help="where it stands in PX4's local frame (default -0.5,-0.3,1.5)")
    faults = sv.add_argument_group("faults")
    faults.add_argument("--packet-loss", type=number_type(float, 0.0, True, "a number",
                                                      "a number >= 0", 0.99),
                        default=0.0, metavar="P",
                        help="drop each packet, both ways, with probability P (at most 0.99)")
    faults.add_argument("--latency", type=seconds_type(MAX_LATENCY_S, positive=False), default=0.0,
                        metavar="S", help="delay each packet, both ways, by S (vehicle time; "
                        f"at most {MAX_LATENCY_S:g})")
    faults.add_argument("--cut-link-at", type=non_negative_seconds, default=None,
                        metavar="S", help="cut both links at vehicle time S")
    faults.add_argument("--cut-link-for", type=positive_seconds, default=math.inf,
                        metavar="S", help="for S seconds (default: for good)")
    faults.add_argument("--refuse-param", action="append", default=[], metavar="NAME",
                        help="refuse PARAM_SET of NAME (the old value is echoed); repeatable")
    faults.add_argument("--glitch-at", type=non_negative_seconds, default=None, metavar="S",
                        help="add an estimate glitch at vehicle time S")
    faults.add_argument("--glitch-offset", type=triple_type, default=(3.0, 0.0, 0.0),
                        metavar="N,E,D", help="its position offset (default 3,0,0 m)")
    faults.add_argument("--glitch-duration", type=positive_seconds, default=2.0, metavar="S",
                        help="its length (default 2 s)")
    # tests of a slow first start (a cold compile): the physics takes this much longer
    sv.add_argument("--prepare-delay", type=seconds_type(MAX_BOOT_S, positive=False),
                    default=0.0, help=argparse.SUPPRESS)
    sv.add_argument("--stats", type=Path, default=None, metavar="FILE",
                    help="write the run's statistics (JSON) here on exit")
    sv.add_argument("--log-dir", type=Path, default=None, metavar="DIR",
                    help="where the vehicle's logger writes its ULogs (DIR/YYYY-MM-DD/"
                    "HH_MM_SS.ulg; SDLOG_MODE 0: arming to disarming) and serves them over "
                    "MAVLink's log protocol (default: a temporary folder, removed on exit)")
    sv.set_defaults(func=cmd_sim_vehicle)


def cmd_sim_vehicle(args: argparse.Namespace) -> int:
    from sim.mavlink_link import LinkFaults
    from sim.mavlink_vehicle import Glitch, SimVehicleConfig, run_vehicle

    vehicle = vehicle_profile(args.vehicle)
    try:
        faults = LinkFaults(args.packet_loss, args.latency, args.cut_link_at, args.cut_link_for)
        glitch = (None if args.glitch_at is None else
                  Glitch(args.glitch_at, args.glitch_duration, args.glitch_offset))
        config = SimVehicleConfig(vehicle, seed=args.seed, speed_factor=args.speed_factor,
                                  instance=args.instance, bind_address=args.bind,
                                  remote_address=args.remote, boot_s=args.boot_time,
                                  start_ned_m=args.start, faults=faults,
                                  refuse_parameters=tuple(args.refuse_param), glitch=glitch,
                                  stats_path=args.stats, log_dir=args.log_dir)
    except ValueError as exc:
        raise RcacError(str(exc)) from None
    if args.log_dir is not None:
        try:
            args.log_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise RcacError(f"--log-dir {args.log_dir}: cannot be used as a folder "
                            f"({exc.strerror or exc})") from None
    unknown = [n for n in args.refuse_param if n not in _px4_names()]
    if unknown:
        raise RcacError(f"--refuse-param: unknown parameter(s) {', '.join(unknown)}")
    run_vehicle(config, announce=lambda line: print(line, flush=True),
                prepare_delay_s=args.prepare_delay)
    return 0


def _px4_names():
    from sim.px4_parameters import PX4_PARAMETERS

    return PX4_PARAMETERS
