"""``rcac-companion report``: several flights compared side by side, RMS table and bar charts.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``report`` on the CLI's subparsers."""
    rep = sub.add_parser(
        "report", help="compare flights side by side: RMS table and bar charts",
        description="Score several flights (MCAP or ULog) as replay does and compare the RMS "
        "of each position component, yaw, thrust and each torque component in a table and "
        "the paper's two bar charts.")
    rep.add_argument("files", nargs="+", type=Path, help="flight logs (.mcap, .ulg)")
    rep.add_argument("--labels", default=None, metavar="A,B,C",
                     help="names of the flights, one per file (default: file names)")
    rep.add_argument("--out", type=Path, default=None, metavar="DIR",
                     help="folder for report.json and figures (default: logs/report)")
    rep.add_argument("--no-plots", action="store_true", help="skip the figures")
    rep.add_argument("--json", action="store_true", help="print the report as JSON")
    rep.set_defaults(func=cmd_report)


def cmd_report(args: argparse.Namespace) -> int:
    from rcac_companion.records.report import report

    doc = report(args.files, args.labels, args.out, plots=not args.no_plots)
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        from rcac_companion.records.tables import print_report

        print_report(doc, doc["out_dir"], len(doc["plots"]))
    return 0
