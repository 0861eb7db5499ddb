"""``rcac-companion identify``: a vehicle profile fitted to PX4 ULogs or the app's recordings.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

from rcac_companion.cli.common import (
    check_writable_folder,
    json_safe,
    number_type,
    path_type,
)
from rcac_companion.errors import RcacError

MAX_MASS_KG = 1000.0  # beyond any multirotor PX4 flies
MAX_LOGS = 20


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``identify`` on the CLI's subparsers."""
    p = sub.add_parser(
        "identify", help="fit a vehicle profile to flight logs (PX4 ULog or MCAP recording)",
        description="Fit thrust per command and its curve, roll/pitch/yaw effectiveness "
        "(inertia, given the mass and the base profile's geometry), the motor time constant, "
        "angular damping, linear drag and the delays to PX4 flight logs or the app's own "
        "recordings, and write a vehicle .toml that every command takes with --vehicle. "
        "Only ratios are observable: the mass comes from --mass or the base profile. A field "
        "the logs do not excite keeps the base's value and is reported as not identified.")
    p.add_argument("logs", nargs="+", type=path_type, metavar="LOG",
                   help=".ulg, .ulg.gz or .mcap (several: each fitted, the fields combined)")
    p.add_argument("--base", default=None, metavar="NAME|PATH",
                   help="base profile for the geometry and the fields not identified: paper, "
                   "x500, sih-quadx or a vehicle .toml (default: the x500's numbers on the "
                   "log's own CA_* geometry)")
    p.add_argument("--mass", type=number_type(float, 0.0, False, "a number of kilograms",
                                              "a positive mass in kg", MAX_MASS_KG, " kg"),
                   default=None, metavar="KG",
                   help="the vehicle's mass (default: the base profile's; not observable)")
    p.add_argument("--out", type=path_type, default=None, metavar="PATH",
                   help="vehicle file to write (default: logs/vehicles/identified.toml)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--plots", type=path_type, default=None, metavar="DIR",
                   help="folder for measured-against-modelled figures")
    p.add_argument("--force", action="store_true",
                   help="write the file even when the fit is poor (it says so)")
    p.set_defaults(func=cmd_identify)


def _out_path(out: Path | None) -> Path:
    if out is not None:
        return out
    from rcac_companion.paths import logs_dir

    return logs_dir() / "vehicles" / "identified.toml"


def _name(path: Path) -> str:
    stem = path.name[:-5] if path.name.endswith(".toml") else path.name
    name = re.sub(r"[^A-Za-z0-9._-]", "-", stem).lstrip("._-")
    return name or "identified"


def cmd_identify(args: argparse.Namespace) -> int:
    if len(args.logs) > MAX_LOGS:
        raise RcacError(f"at most {MAX_LOGS} logs at once, got {len(args.logs)}")
    out = _out_path(args.out)
    if out.is_dir():
        raise RcacError(f"{out}: is a folder; --out names the vehicle file")
    check_writable_folder(out.parent)
    if args.plots is not None:
        check_writable_folder(args.plots)
    from rcac_companion.identification.identify import identify

    result = identify(args.logs, base=args.base, mass_kg=args.mass, name=_name(out),
                      force=args.force)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(result.text, encoding="utf-8")
    plots = []
    if args.plots is not None:
        from rcac_companion.identification.plots import write_identification_plots

        plots = write_identification_plots(result, args.plots)
    if args.json:
        doc = result.as_json() | {"out": str(out), "plots": [str(p) for p in plots]}
        print(json.dumps(json_safe(doc), indent=2))
    else:
        _print(result, out, plots)
    return 0


def _print(result, out: Path, plots: list) -> None:
    print(f"vehicle {result.profile.name}: {out}")
    print(f"  mass {result.given['mass_kg']:g} kg ({result.given['mass_from']}); base "
          f"{result.given['base']}")
    for f in result.fields:
        sig = f" +- {f.sigma:.3g}" if f.sigma is not None else ""
        print(f"  {f.key:34s} {f.value:12.6g}{sig:12s} {f.status}")
    env = result.logs[0].environment
    print(f"  environment for validate --against: {env.environment} (loop delay "
          f"{env.loop_delay_s * 1e3:.0f} ms)")
    for line in result.poor:
        print(f"  POOR: {line}")
    if plots:
        print(f"  {len(plots)} figures in {Path(plots[0]).parent}")
