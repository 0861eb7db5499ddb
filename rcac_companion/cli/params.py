"""``rcac-companion params``: export, diff, upload, backup and restore PX4 parameters.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rcac_companion.cli.common import (
    Parser,
    add_connect,
    add_parameter_source,
    check_writable_folder,
    environment_named,
    gains_path,
    json_safe,
    parameter_source,
    path_type,
    phase_margin_type,
    run_async,
    stderr_say,
    vehicle_profile,
)
from rcac_companion.errors import RcacError


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``params`` on the CLI's subparsers."""
    params = sub.add_parser("params", help="PX4 parameters from a gains file")
    psub = params.add_subparsers(dest="params_command", required=True, parser_class=Parser)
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
    export.add_argument("--min-phase-margin", type=phase_margin_type, default=45.0, metavar="DEG",
                        help="lower each attitude P until its attitude loop has this phase "
                        "margin on the vehicle (default 45; 0: off; at most 90)")
    export.add_argument("--environment", default="default", metavar="NAME",
                        help="delays and filters for the margin check: default or px4-gps")
    export.add_argument("--out", type=path_type, default=None, metavar="PREFIX",
                        help="output path without suffix (default: logs/params/VEHICLE)")
    export.add_argument("--json", action="store_true", help="print the parameters as JSON")
    export.set_defaults(func=cmd_params_export)

    _add_param_steps(psub)


def cmd_params_export(args: argparse.Namespace) -> int:
    from rcac_companion.gains import load_gains
    from rcac_companion.paths import logs_dir
    from rcac_companion.transfer.px4_mapping import (
        Mapping,
        gains_to_px4,
        sign_warnings,
        with_phase_margin,
        write_qgc_params,
    )

    path = gains_path(args.gains)
    gains = load_gains(path)
    vehicle = vehicle_profile(args.vehicle)
    mapped = with_phase_margin(gains_to_px4(gains.values, vehicle, Mapping.parse(args.mapping),
                                            args.xy, clamp=args.clamp),
                               vehicle, environment_named(args.environment), args.min_phase_margin)
    prefix = args.out or logs_dir() / "params" / vehicle.name
    if prefix.is_dir():
        raise RcacError(f"--out {prefix}: is a folder; give a path without suffix, e.g. "
                        f"{prefix / vehicle.name}")
    check_writable_folder(prefix.parent)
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
        from rcac_companion.cli.tables import print_params

        print_params(mapped, params_file, json_file)
    return 0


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
            add_parameter_source(p)
            if name == "upload":
                p.add_argument("--backup", type=Path, default=None, metavar="FILE",
                               help="default logs/params/backup-<UTC time>.params")
        add_connect(p)
        p.add_argument("--json", action="store_true", help="print the result as JSON")
        p.set_defaults(func=cmd_params_step, params_step=name)


def cmd_params_step(args: argparse.Namespace) -> int:
    from datetime import UTC, datetime

    from rcac_companion.flight import param_commands as pc
    from rcac_companion.flight.connection import parse_connection_url
    from rcac_companion.flight.session import file_parameters
    from rcac_companion.paths import logs_dir

    if args.connect is not None:
        parse_connection_url(args.connect)
    say = stderr_say(args)
    step = args.params_step
    vehicle = vehicle_profile(args.vehicle)
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    default_backup = logs_dir() / "params" / f"backup-{stamp}.params"
    if step == "restore":
        source = file_parameters(args.backup)
        work = lambda ap: pc.restore(ap, source)  # noqa: E731
    elif step == "backup":
        out = args.out or default_backup
        check_writable_folder(out.parent)
        names = None if args.all else [n for n in _gain_upload_names()]
        work = lambda ap: pc.backup(ap, names, out, vehicle.name)  # noqa: E731
    else:
        source = parameter_source(args, vehicle)
        if step == "diff":
            work = lambda ap: pc.diff(ap, source)  # noqa: E731
        else:
            from rcac_companion.flight.session import check_values

            check_values(source, args.allow_out_of_range, say)
            backup = args.backup or default_backup
            check_writable_folder(backup.parent)
            work = lambda ap: pc.upload(ap, source, backup, vehicle.name, say)  # noqa: E731
    doc = run_async(pc.with_autopilot(args.connect, vehicle, say, work,
                                       args.connect_timeout))
    if args.json:
        print(json.dumps(json_safe(doc), indent=2))
    elif "diff" in doc:
        from rcac_companion.cli.tables import print_parameter_diff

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
