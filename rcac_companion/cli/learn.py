"""``rcac-companion learn``: the 18 gains from zero in one CT-RCAC run.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from rcac_companion.cli.common import (
    check_writable_folder,
    path_type,
    phase_margin_type,
    positive_seconds,
)
from rcac_companion.errors import DivergedError, RcacError


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``learn`` on the CLI's subparsers."""
    learn = sub.add_parser(
        "learn",
        help="learn the 18 gains from zero in one run of the ideal 12-dof model",
        description="Learn the 18 P-PI gains from zero in one CT-RCAC run of the ideal "
        "12-dof model; write a gains file and the paper's figure set.",
    )
    learn.add_argument("--mission", default="helix",
                       help="waypoint, helix (default) or the path of a mission .toml file")
    learn.add_argument("--duration", type=positive_seconds, default=None, metavar="S",
                       help="run length [s] (default: the mission's duration_s, 100 s)")
    learn.add_argument("--hyperparameters", default=None, metavar="NAME|PATH",
                       help="preset (default, paper, paper-literal, paper-reproduction, "
                       "px4-ready) or a .toml file (default: default; px4-ready with "
                       "--px4-ready, tuned for the flight PX4 will fly: docs/learning.md)")
    learn.add_argument("--vehicle", default=None, metavar="NAME|PATH",
                       help="vehicle profile: paper, x500, sih-quadx or a vehicle .toml file; "
                       "given, the run learns on it: its actuators (motor lag, thrust curve, "
                       "saturation), drag, thrust and PX4's 45-deg tilt limit "
                       "(docs/learning.md); not given: the paper's ideal model and vehicle")
    learn.add_argument("--plant", choices=("ideal", "vehicle"), default=None,
                       help="ideal: the rigid body of --vehicle only (mass, inertia); vehicle: "
                       "with its actuators (default when --vehicle is given)")
    learn.add_argument("--environment", default=None, metavar="NAME",
                       help="feedback delays of a target environment as validate has them "
                       "(default, px4-gps): lags on the measured signals and the command delay "
                       "(default: none, the true state)")
    learn.add_argument("--lags", choices=("lumped", "separate"), default="lumped",
                       help="with --environment on a vehicle: the feedback lags added to the "
                       "rotors' lag (default; 1.5-3x faster) or as lags of their own on the "
                       "measured position, velocity, angles and rates")
    learn.add_argument("--px4-ready", action="store_true",
                       help="learn inside PX4's feasible set for --vehicle: every mapped value "
                       "within PX4's range (no clamp, no sign reversed) and the attitude loops' "
                       "phase margin held with the motor lag (no margin step)")
    learn.add_argument("--min-phase-margin", type=phase_margin_type, default=45.0,
                       metavar="DEG", help="with --px4-ready: the attitude loops' phase margin "
                       "to hold (default 45, as fly and validate enforce it; 0: none)")
    learn.add_argument("--integrator", choices=("dopri5", "rk4", "ode45"), default="dopri5",
                       help="dopri5: adaptive Dormand-Prince 5(4), rtol 1e-8 (default; on a "
                       "vehicle plant rtol 1e-6, gains within 1e-3 of rtol 1e-11); "
                       "rk4: fixed-step RK4 (MATLAB's ode4); ode45: Dormand-Prince at "
                       "MATLAB's defaults (RelTol 1e-3, AbsTol 1e-6, max step duration/50)")
    learn.add_argument("--step", type=positive_seconds, default=0.01, metavar="S",
                       help="rk4 step [s] (default 0.01); an rk4 run of more than 1e+07 "
                       "steps is refused")
    learn.add_argument("--out", type=path_type, default=None, metavar="PATH",
                       help="gains file to write (default: logs/gains.toml)")
    learn.add_argument("--plots", type=path_type, default=None, metavar="DIR",
                       help="folder for the figures (default: logs/plots/learn-MISSION)")
    learn.add_argument("--no-plots", action="store_true", help="skip the figures")
    learn.add_argument("--json", action="store_true",
                       help="print gains and summary as JSON on stdout")
    learn.set_defaults(func=cmd_learn)


def _kernels_note(integrator: str) -> str:
    """``precompiled`` or ``just in time``; says on stderr when numba must compile the loop
    first (not precompiled at install and not in numba's cache: 10-20 s, once)."""
    from rcac_companion.learning import learn
    from sim import aot

    status = aot.status("rcac_companion.learning.learn")
    if status.precompiled:
        return "precompiled"
    integrate = learn.rk4_integrate if integrator == "rk4" else learn.dopri5_integrate
    if aot.jit_cache_warm(integrate) is False:
        print(f"compiling the learning loop, first run only (numba, cached afterwards; not "
              f"precompiled: {status.reason}) ...", file=sys.stderr, flush=True)
    return "just in time"


def cmd_learn(args: argparse.Namespace) -> int:
    from rcac_companion.gains import save_gains
    from rcac_companion.learning.hyperparameters import load_hyperparameters
    from rcac_companion.learning.learn import RMS_WINDOW_S, learn_gains
    from rcac_companion.missions import load_mission
    from rcac_companion.paths import default_gains_path, default_learning_plots_dir
    from rcac_companion.progress import progress_bar
    from sim.vehicles import get_vehicle

    mission = load_mission(args.mission)
    hp = load_hyperparameters(args.hyperparameters
                              or ("px4-ready" if args.px4_ready else "default"))
    try:
        vehicle = get_vehicle(args.vehicle or "paper")
    except ValueError as exc:
        raise RcacError(str(exc)) from None
    plant_kind = args.plant or ("ideal" if args.vehicle is None else "vehicle")
    if args.px4_ready and args.vehicle is None:
        raise RcacError("--px4-ready needs --vehicle: the profile whose PX4 ranges, torque per "
                        "unit and motor lag the gains are learned in (x500, sih-quadx or a "
                        "vehicle .toml file)")
    from rcac_companion.transfer.px4_mapping import learning_setup, px4_ready_check

    hp, plant, feasible = learning_setup(hp, vehicle, plant_kind, args.environment,
                                         args.px4_ready, args.min_phase_margin, args.lags)
    duration = mission.duration_s if args.duration is None else args.duration
    if args.step > duration:
        raise RcacError(f"--step {args.step:g} s is longer than the run ({duration:g} s)")
    from rcac_companion.learning.learn import MAX_DURATION_S, check_step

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
    check_writable_folder(out.parent)  # fail before the work, not after it
    if plot_dir is not None:
        check_writable_folder(plot_dir)
    kernels = _kernels_note(args.integrator)
    started = time.perf_counter()
    try:
        with progress_bar(f"learning {mission.name}, {duration:g} s", enabled=True) as advance:
            run, gains = learn_gains(mission, hp, vehicle, duration, args.step,
                                     progress=advance, integrator=args.integrator, plant=plant,
                                     feasible=feasible)
    except DivergedError as exc:
        if feasible is None and hp.made_for == "px4-ready":
            raise DivergedError(f"{exc} (hyperparameters {hp.name!r} are made for learn "
                                "--px4-ready --vehicle V: their weights rely on that "
                                "projection)") from None
        raise
    compute_s = time.perf_counter() - started

    plots: list[Path] = []
    if plot_dir is not None:
        from rcac_companion.learning.plots import write_learning_plots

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
        "kernels": kernels,
    }
    if plant is not None:
        summary["learning_plant"] = plant.as_dict()
    if feasible is not None:
        summary["px4_ready"] = px4_ready_check(gains.values, vehicle, feasible, args.environment)
        for line in summary["px4_ready"]["changed"]:
            print(f"WARNING --px4-ready: the mapping still changes {line}", file=sys.stderr)
    elif args.vehicle is not None and vehicle.rotors is not None:
        from rcac_companion.transfer.px4_mapping import mapping_changes

        summary["px4_mapping_changes"] = changed = mapping_changes(gains.values, vehicle)
        if changed:
            print(f"note: as PX4 parameters for {vehicle.name} these gains need fly --clamp: "
                  f"the mapping changes {len(changed)} values ({', '.join(changed)}), so PX4 "
                  "would not fly the learned loop (validate predicts what it flies); "
                  "--px4-ready learns inside PX4's ranges", file=sys.stderr)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        from rcac_companion.cli.tables import print_learning_summary

        print_learning_summary(summary, mission.name)
        if feasible is not None and not summary["px4_ready"]["changed"]:
            print(f"px4-ready: every mapped value within PX4's range for {vehicle.name}, the "
                  "attitude margin held: fly needs no --clamp and lowers nothing")
    return 0

