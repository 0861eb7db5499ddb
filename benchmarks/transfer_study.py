"""Transfer study: mapping comparison, sensitivity to motor lag and delay, and speed.

    python benchmarks/transfer_study.py [--gains FILE] [--seeds N] [--rotorpy] [--json]

Without --gains it learns the helix gains with the defaults first (as `rcac-companion learn`).
Prints markdown tables (the ones in docs/transfer.md):

1. speed: a 60-s helix in the target plant at 1 kHz physics (real-time factor), the full
   `validate` comparison (4 controllers x 5 seeds), and RotorPy's real-time factor on the
   same flight (with --rotorpy);
2. mappings: one-to-one, structure-aware and matched, unclamped (PX4 would store the values)
   and clamped into PX4's ranges, against the learned law itself and the baseline;
3. sensitivity: baseline vs learned (law and PX4) with motor lag 12.5 / 25 / 50 ms (down
   twice the up constant) and feedback delay 0 / 10 / 20 ms.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rcac_companion.gains import load_gains  # noqa: E402
from rcac_companion.learning.hyperparameters import load_hyperparameters  # noqa: E402
from rcac_companion.learning.learn import learn_gains  # noqa: E402
from rcac_companion.missions import load_mission  # noqa: E402
from rcac_companion.transfer.px4_mapping import Mapping, gains_to_px4  # noqa: E402
from rcac_companion.transfer.target import (  # noqa: E402
    ControllerKind,
    TargetController,
    TargetScenario,
    fly_target,
)
from rcac_companion.transfer.validate import baseline_parameters, compare  # noqa: E402
from sim.environment import TargetEnvironment  # noqa: E402
from sim.sensors import SensorProfile  # noqa: E402
from sim.vehicles import PAPER, X500  # noqa: E402


def horizontal(runs) -> str:
    if not all(r.stable for r in runs):
        return "unstable"
    return f"{statistics.mean(r.metrics()['horizontal'] for r in runs):.3f}"


def mapping_table(gains, seeds: int = 2) -> dict:
    """Horizontal RMS (helix, x500, 60 s; mean of ``seeds``) of the learned law, the baseline
    and each mapping unclamped and clamped: {"learned_ppi": s, "baseline": s, MAPPING:
    [unclamped, clamped]} as printed ("unstable" when a seed was)."""
    sc = TargetScenario(load_mission("helix"), X500, duration_s=60.0)
    seed_list = range(seeds)
    ppi = TargetController("learned_ppi", ControllerKind.PPI, gains=gains.values)
    base = TargetController("baseline", ControllerKind.PX4, baseline_parameters(sc))
    table = {"learned_ppi": horizontal([fly_target(sc, ppi, s) for s in seed_list]),
             "baseline": horizontal([fly_target(sc, base, s) for s in seed_list])}
    for mapping in Mapping:
        mapped = gains_to_px4(gains.values, X500, mapping, clamp=True)
        row = []
        for values in (mapped.unclamped, mapped.values):
            ctrl = TargetController(mapping.value, ControllerKind.PX4,
                                    baseline_parameters(sc) | values)
            row.append(horizontal([fly_target(sc, ctrl, s) for s in seed_list]))
        table[mapping.value] = row
    return table


def sensitivity_table(gains, seeds: int = 2) -> list[dict]:
    """validate's four controllers (helix, x500, 60 s) against motor lag L up / 2L down
    (12.5, 25, 50 ms) and feedback delay (0, 10, 20 ms): horizontal RMS as printed."""
    rows = []
    for lag in (0.0125, 0.025, 0.05):
        for delay in (0.0, 0.010, 0.020):
            vehicle = X500.with_motor_lag(lag, 2 * lag)
            scen = TargetScenario(load_mission("helix"), vehicle, TargetEnvironment(
                sensors=SensorProfile(delay_s=delay)), duration_s=60.0)
            cmp = compare(scen, gains, seeds=seeds)
            rows.append({"lag_s": lag, "delay_s": delay,
                         **{k: horizontal(cmp.runs[k]) for k in cmp.runs}})
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gains", type=Path)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--rotorpy", action="store_true")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.gains:
        gains = load_gains(args.gains)
    else:
        _, gains = learn_gains(load_mission("helix"), load_hyperparameters("default"), PAPER)
    helix = load_mission("helix")
    out: dict = {}

    # 1. speed
    sc = TargetScenario(helix, X500, duration_s=60.0)
    base = TargetController("baseline", ControllerKind.PX4, baseline_parameters(sc))
    fly_target(sc, base, 0)  # compiled and cached
    times = []
    for seed in range(5):
        t = time.perf_counter()
        fly_target(sc, base, seed)
        times.append(time.perf_counter() - t)
    out["plant_60s_s"] = statistics.median(times)
    t = time.perf_counter()
    compare(sc, gains, seeds=5)
    out["validate_4x5_s"] = time.perf_counter() - t
    if args.rotorpy:
        from rcac_companion.transfer.rotorpy_target import fly_rotorpy, rotorpy_environment

        env = rotorpy_environment()
        rsc = TargetScenario(helix, X500, env, duration_s=20.0)
        t = time.perf_counter()
        fly_rotorpy(rsc, base, 0)
        out["rotorpy_20s_s"] = time.perf_counter() - t
    print("## Speed\n")
    print(f"- 60-s helix, x500, 1 kHz physics, PX4-like cascade: {out['plant_60s_s'] * 1e3:.0f} ms"
          f" ({60.0 / out['plant_60s_s']:.0f}x real time, median of 5)")
    print(f"- `validate` comparison, 4 controllers x 5 seeds x 60 s: {out['validate_4x5_s']:.2f} s")
    if "rotorpy_20s_s" in out:
        print(f"- RotorPy, 20-s helix, control at 250 Hz: {out['rotorpy_20s_s']:.1f} s "
              f"({20.0 / out['rotorpy_20s_s']:.1f}x real time)")

    # 2. mappings
    print(f"\n## Mappings (helix, x500, 60 s, RMS horizontal after 10 s [m], {args.seeds} seeds)\n")
    out["mappings"] = mapping_table(gains, args.seeds)
    print(f"learned law itself: {out['mappings'].pop('learned_ppi')}; "
          f"baseline: {out['mappings'].pop('baseline')}\n")
    print("| mapping | unclamped (outside PX4 ranges) | clamped into ranges (compensated) |")
    print("|---|---|---|")
    for mapping, row in out["mappings"].items():
        print(f"| {mapping} | {row[0]} | {row[1]} |")

    # 3. sensitivity
    print(f"\n## Sensitivity (helix, x500, 60 s, RMS horizontal after 10 s [m], {args.seeds} "
          "seeds; motor lag up / down = L / 2L)\n")
    print("| motor lag | delay | baseline | degraded | learned_px4 | learned_ppi |")
    print("|---|---|---|---|---|---|")
    out["sensitivity"] = sensitivity_table(gains, args.seeds)
    for row in out["sensitivity"]:
        cells = [row[k] for k in ("baseline", "degraded", "learned_px4", "learned_ppi")]
        print(f"| {row['lag_s'] * 1e3:g} ms | {row['delay_s'] * 1e3:g} ms | "
              + " | ".join(cells) + " |")
    if args.json:
        print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
