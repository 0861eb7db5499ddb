"""``rcac-companion replay``: one recorded flight (MCAP or PX4 ULog) scored, RMS and plots.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``replay`` on the CLI's subparsers."""
    rp = sub.add_parser(
        "replay", help="score one recorded flight (MCAP recording or PX4 ULog): RMS, plots",
        description="Read a flight (our MCAP recording, also an unfinished .partial one, or a "
        "PX4 ULog), report RMS, max and 95th-percentile errors per axis and yaw (airborne, "
        "finite setpoint; a recording's own scoring window when it has one), per flight-mode "
        "and parameter segment, attitude, rates, thrust and torque where known; write "
        "replay.json and figures.")
    rp.add_argument("file", type=Path, help="flight log: .mcap (or .mcap.partial) or .ulg")
    rp.add_argument("--rerun", default=None, metavar="SPEC",
                    help="also show the flight in Rerun: spawn, serve[:PORT], connect:URL or "
                    "save:FILE.rrd (needs the rerun extra)")
    rp.add_argument("--out", type=Path, default=None, metavar="DIR",
                    help="folder for replay.json and figures (default: logs/replay-STEM)")
    rp.add_argument("--no-plots", action="store_true", help="skip the figures")
    rp.add_argument("--json", action="store_true", help="print the result as JSON")
    rp.set_defaults(func=cmd_replay)


def cmd_replay(args: argparse.Namespace) -> int:
    from rcac_companion.records.replay import replay

    result = replay(args.file, args.out, plots=not args.no_plots, rerun=args.rerun)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        from rcac_companion.records.tables import print_replay

        print_replay(result, result["out_dir"], len(result["plots"]))
    return 0
