"""What every command shares: argument types with their bounds, the one-line error
convention, output-folder checks, vehicle and gains-file lookup.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from rcac_companion.errors import RcacError

EXIT_FAILURE, EXIT_USAGE = 1, 2


class Parser(argparse.ArgumentParser):
    """argparse with one-line errors."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(EXIT_USAGE, f"rcac-companion: error: {message} (see {self.prog} --help)\n")


def number_type(kind: type, minimum: float, inclusive: bool, what: str, bound: str,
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


def seconds_type(maximum: float, positive: bool = True):
    """Seconds in (0, maximum] (or [0, maximum] if not ``positive``)."""
    if positive:
        return number_type(float, 0.0, False, "a number of seconds", "a positive number of seconds",
                       maximum, " s")
    return number_type(float, 0.0, True, "a number", "a non-negative number", maximum, " s")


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


positive_seconds = number_type(float, 0.0, False, "a number of seconds",
                            "a positive number of seconds")


non_negative_seconds = number_type(float, 0.0, True, "a number", "a non-negative number")


positive_int = number_type(int, 1, True, "a whole number", "at least 1")


positive_number = number_type(float, 0.0, False, "a number", "a positive number")


seed_type = number_type(int, 0, True, "a whole number", "a whole number >= 0", MAX_SEED,
                " (seeds are 32-bit)")


def path_type(text: str) -> Path:
    """An argparse type: a path that is not empty (``""`` would mean the current folder)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path names no file or folder")
    return Path(text)


def check_writable_folder(path: Path) -> None:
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


def vehicle_profile(name_or_path: str):
    """The profile of ``--vehicle``: a built-in name (paper, x500, sih-quadx) or the path of a
    vehicle file; an unknown name or a bad file is one line (VehicleError, a ValueError)."""
    from sim.vehicles import get_vehicle

    try:
        return get_vehicle(name_or_path)
    except ValueError as exc:
        raise RcacError(str(exc)) from None


def gains_path(path: Path | None) -> Path:
    from rcac_companion.paths import default_gains_path

    path = path if path is not None else default_gains_path()
    if not path.exists():
        hint = " (run `rcac-companion learn` first)" if path == default_gains_path() else ""
        raise RcacError(f"{path}: no such gains file{hint}")
    return path


def check_delay(delay_s: float, step_s: float, target: str) -> None:
    """The target holds the feedback in a line of whole steps (``step_s``: the physics step,
    or RotorPy's control tick): refuse a delay between two of them rather than round it
    (0.0004 s was flown as no delay at all)."""
    steps = delay_s / step_s
    if abs(steps - round(steps)) > 1e-6:
        below, above = math.floor(steps) * step_s, math.ceil(steps) * step_s
        raise RcacError(f"--delay {delay_s:g} s is not a whole number of the {target} "
                        f"target's {step_s * 1e3:g} ms steps (it would be flown as "
                        f"{round(steps) * step_s:g} s); give {below:g} or {above:g}")


def environment_named(name: str, delay: float | None = None, motor_lag=None):
    from sim.environment import ENVIRONMENTS

    if name not in ENVIRONMENTS:
        raise RcacError(f"unknown environment {name!r}; choices: {', '.join(ENVIRONMENTS)}")
    return ENVIRONMENTS[name]


# ---------------------------------------------------------------------- flight commands
fraction_type = number_type(float, 0.0, True, "a number", "a number >= 0")


phase_margin_type = number_type(float, 0.0, True, "a number of degrees", "a number >= 0",
                        MAX_PHASE_MARGIN_DEG, " deg")


timeout_type = seconds_type(MAX_TIMEOUT_S)


speed_factor_type = number_type(float, 0.01, True, "a number", "at least 0.01", 100.0)


def geofence_type(text: str):
    parts = text.split(",")
    try:
        r, h = (float(x) for x in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected RADIUS,HEIGHT in metres, "
                                         "e.g. 30,20") from None
    if not (r > 0 and h > 0 and math.isfinite(r) and math.isfinite(h)):
        raise argparse.ArgumentTypeError(f"{text!r}: radius and height must be positive")
    return r, h


def triple_type(text: str):
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        v = ()
    if len(v) != 3 or not all(math.isfinite(x) for x in v):
        raise argparse.ArgumentTypeError(f"{text!r}: expected N,E,D in metres")
    return v


def add_parameter_source(p: argparse.ArgumentParser) -> None:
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
    p.add_argument("--min-phase-margin", type=phase_margin_type, default=45.0, metavar="DEG",
                   help="lower each mapped attitude P until its attitude loop has this phase "
                   "margin on the vehicle profile (default 45; 0: off; at most 90); a "
                   "parameter set below 30 deg is flown only with a warning")


def add_connect(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", default=None, metavar="URL",
                   help="MAVSDK URL of the vehicle, e.g. udpin://0.0.0.0:14540 (PX4 SITL), "
                   "serial:///dev/ttyAMA0:921600; default: a simulated vehicle started here")
    p.add_argument("--connect-timeout", type=timeout_type, default=20.0, metavar="S",
                   help="wait this long for the autopilot to answer (default 20 s; at most "
                   f"{MAX_TIMEOUT_S:g})")


def stderr_say(args: argparse.Namespace):
    def say(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    return say


def parameter_source(args: argparse.Namespace, vehicle):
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
    return gains_parameters(gains_path(args.gains), vehicle, args.clamp, args.mapping,
                            min_phase_margin_deg=args.min_phase_margin)


def run_async(coro):
    import asyncio

    try:
        return asyncio.run(coro)
    except KeyboardInterrupt:
        raise RcacError("interrupted a second time: stopped at once; check the vehicle "
                        "(it is in PX4's Hold or Land mode, not offboard)") from None


def json_safe(doc):
    """NaN and infinities as null, numpy numbers as floats (JSON has neither)."""
    if isinstance(doc, dict):
        return {k: json_safe(v) for k, v in doc.items()}
    if isinstance(doc, list | tuple):
        return [json_safe(v) for v in doc]
    if isinstance(doc, float) or hasattr(doc, "item"):
        v = float(doc)
        return v if math.isfinite(v) else None
    return doc
