"""identify's speed on the shared hardware ULog and, with --accuracy, its accuracy on
profiles drawn at random (tests/ident_flights.py), printed as the tables of
docs/identification.md.

    python benchmarks/bench_identify.py [--runs 5] [--accuracy] [--seeds 100,101,102,103]
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HARDWARE = ROOT.parent / "shared" / "data" / "ulog" / "fsyrh_log_61_2024-2-6-16-27-02.ulg"


def speed(runs: int) -> None:
    if not HARDWARE.exists():
        print(f"skipped: {HARDWARE} not present")
        return
    walls = []
    for _ in range(runs):
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "rcac_companion.cli", "identify", str(HARDWARE),
                        "--out", "/tmp/bench_identify.toml"], check=True,
                       capture_output=True)
        walls.append(time.perf_counter() - t)
    from rcac_companion.identification.identify import identify

    inproc = []
    for _ in range(runs):
        t = time.perf_counter()
        identify([HARDWARE])
        inproc.append(time.perf_counter() - t)
    size = HARDWARE.stat().st_size / 1e6
    print(f"{HARDWARE.name} ({size:.1f} MB): command {statistics.median(walls):.2f} s median "
          f"(min {min(walls):.2f}, max {max(walls):.2f}, {runs} runs, Python start and imports "
          f"included); in process {statistics.median(inproc):.2f} s (parse and fit)")


def accuracy(seeds: list[int], log_hz: float) -> None:
    sys.path.insert(0, str(ROOT / "tests"))
    import ident_flights as fl
    import numpy as np

    from rcac_companion.identification.identify import identify_data
    from sim.vehicles import X500

    fl.LOG_HZ = log_hz
    print(f"| seed | mass kg | model | T ms | thrust | b roll | b pitch | b yaw | J roll | "
          f"J pitch | J yaw | T | drag x | damping roll |  (log at {log_hz:g} Hz)")
    print("|---" * 14 + "|")
    for seed in seeds:
        truth = fl.random_profile(np.random.default_rng(seed))
        flight = fl.fly_identification(truth, seed=seed)
        res = identify_data([fl.flight_data(flight)], base=fl.with_base_numbers(truth, X500),
                            mass_kg=truth.mass_kg)
        got = res.profile
        b_true = np.array(truth.rotors.torque_per_unit_nm()) / np.array(truth.inertia_kg_m2)
        ax = res.logs[0].rotation.axes

        def pct(a, b):
            return f"{100 * (a / b - 1):+.1f} %"

        row = [str(seed), f"{truth.mass_kg:.2f}", truth.rotors.thrust_model,
               f"{truth.rotors.time_constant_up_s * 1e3:.0f}",
               pct(got.rotors.max_thrust_per_rotor_n, truth.rotors.max_thrust_per_rotor_n)]
        row += [pct(ax[a].effectiveness.value, b_true[i])
                for i, a in enumerate(("roll", "pitch", "yaw"))]
        row += [pct(got.inertia_kg_m2[i], truth.inertia_kg_m2[i]) for i in range(3)]
        row += [pct(got.rotors.time_constant_up_s, truth.rotors.time_constant_up_s),
                pct(got.drag.linear_n_per_m_s[0], truth.drag.linear_n_per_m_s[0]),
                pct(got.drag.angular_nm_per_rad_s[0], truth.drag.angular_nm_per_rad_s[0])]
        print("| " + " | ".join(row) + " |")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--runs", type=int, default=5)
    p.add_argument("--accuracy", action="store_true")
    p.add_argument("--seeds", default="100,101,102,103,104,105")
    p.add_argument("--log-hz", type=float, default=500.0)
    args = p.parse_args()
    speed(args.runs)
    if args.accuracy:
        accuracy([int(s) for s in args.seeds.split(",")], args.log_hz)


if __name__ == "__main__":
    main()
