"""Speed of the flight recorder, replay and report (issue: every flight on record).

    python benchmarks/bench_replay.py [--minutes 10] [--repeat 3] [--json]

1. The recorder at 250 Hz: a flight of ``--minutes`` recorded the way ``fly`` records it
   (per tick: setpoint, state with body rates, tracking error, actuation; a flight mode, a log
   line and a parameter set now and then; a chunk flush every second of flight), CPU time per
   tick and the share of one core it costs at 250 Hz; file size.
2. ``rcac-companion replay FILE`` of that recording as a user runs it (a fresh process:
   interpreter start, imports, read, statistics, figures), with and without figures, and the
   in-process split (read, statistics, figures).
3. The same for PX4 ULogs: the 3.4 MB real-hardware log of ../shared/data/ulog and, if
   present, ../shared/data/px4-sitl/flights/baseline_2.ulg.gz (37 MB unpacked).

Times are the best of ``--repeat`` runs (the machine is shared).
"""

from __future__ import annotations

import argparse
import gzip
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rcac_companion.records.recorder import FlightRecorder  # noqa: E402

SHARED = ROOT.parent / "shared" / "data"
HARDWARE_ULOG = SHARED / "ulog" / "fsyrh_log_61_2024-2-6-16-27-02.ulg"
SITL_ULOG_GZ = SHARED / "px4-sitl" / "flights" / "baseline_2.ulg.gz"
RATE_HZ = 250


def record_flight(path: Path, minutes: float) -> dict:
    """Record a helix at 250 Hz; returns CPU seconds spent in the recorder and counts."""
    n = int(minutes * 60 * RATE_HZ)
    ticks = []
    for i in range(n):  # inputs prepared first: only the recorder is timed
        t = i / RATE_HZ
        ref = (math.cos(0.1 * t), math.sin(0.1 * t), -2.0 - 0.1 * t)
        pos = (ref[0] + 0.01 * math.sin(3 * t), ref[1] + 0.01 * math.cos(2 * t), ref[2])
        ticks.append((t, ref, pos, (0.1, 0.1, -0.1), (0.999, 0.01, 0.02, 0.03),
                      (0.01, 0.02, 0.03), (pos[0] - ref[0], pos[1] - ref[1], 0.0), 15.0,
                      (0.01, -0.01, 0.001)))
    cpu = time.process_time()
    with FlightRecorder(path, mission_name="helix", metadata={"benchmark": True},
                        flush_interval_s=3600.0, overwrite=True) as rec:
        rec.parameters(0.0, "backup", {f"P{k}": float(k) for k in range(40)})
        rec.parameters(0.0, "flown", {f"P{k}": float(k) for k in range(40)})
        rec.flight_mode(0.0, "offboard", armed=True, in_air=True)
        for i, (t, ref, pos, vel, q, rates, err, thrust, torque) in enumerate(ticks):
            rec.setpoint(t, ref, None, 0.0)
            rec.state(t, pos, vel, q, rates)
            rec.tracking_error(t, err, 0.001)
            rec.actuation(t, thrust, torque)
            if i % RATE_HZ == 0:
                rec.flush()  # what the 1-s wall-clock flush does in a real-time flight
            if i % (10 * RATE_HZ) == 0:
                rec.event(t, "info", f"t = {t:.0f} s")
        rec.scoring(10.0, n / RATE_HZ)
    cpu = time.process_time() - cpu
    return {"ticks": n, "cpu_s": cpu, "us_per_tick": cpu / n * 1e6,
            "core_share_at_250hz": cpu / n * RATE_HZ, "file_mb": path.stat().st_size / 1e6}


def cli_seconds(args: list[str], repeat: int, env: dict) -> float:
    best = math.inf
    for _ in range(repeat):
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "rcac_companion.cli", *args], check=True,
                       stdout=subprocess.DEVNULL, env=env, cwd=ROOT)
        best = min(best, time.perf_counter() - t)
    return best


def split_seconds(path: Path, out: Path, repeat: int) -> dict:
    from rcac_companion.records.metrics import flight_metrics
    from rcac_companion.records.read_log import read_flight_log
    from rcac_companion.records.replay_plots import write_replay_plots

    best = {"read_s": math.inf, "metrics_s": math.inf, "plots_s": math.inf}
    for _ in range(repeat):
        t0 = time.perf_counter()
        log = read_flight_log(path)
        t1 = time.perf_counter()
        result = flight_metrics(log)
        t2 = time.perf_counter()
        write_replay_plots(log, result, out)
        t3 = time.perf_counter()
        for key, value in zip(best, (t1 - t0, t2 - t1, t3 - t2)):
            best[key] = min(best[key], value)
    return best


def replay_figures(path: Path, tmp: Path, repeat: int) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    out = tmp / f"replay-{path.stem}"
    return {"file_mb": path.stat().st_size / 1e6,
            "replay_s": cli_seconds(["replay", str(path), "--out", str(out)], repeat, env),
            "replay_no_plots_s": cli_seconds(["replay", str(path), "--no-plots", "--out",
                                              str(out)], repeat, env),
            **split_seconds(path, out, repeat)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    results: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        mcap = tmp / "flight.mcap"
        results["recorder"] = min((record_flight(mcap, args.minutes)
                                   for _ in range(args.repeat)), key=lambda r: r["cpu_s"])
        results["replay_mcap"] = replay_figures(mcap, tmp, args.repeat)
        if HARDWARE_ULOG.exists():
            results["replay_ulog_hardware"] = replay_figures(HARDWARE_ULOG, tmp, args.repeat)
        if SITL_ULOG_GZ.exists():
            big = tmp / "baseline_2.ulg"
            with gzip.open(SITL_ULOG_GZ) as src, big.open("wb") as dst:
                shutil.copyfileobj(src, dst)
            results["replay_ulog_sitl"] = replay_figures(big, tmp, args.repeat)
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    rec = results["recorder"]
    print(f"recorder: {rec['ticks']} ticks ({args.minutes:g} min at {RATE_HZ} Hz), "
          f"{rec['us_per_tick']:.1f} us CPU per tick = {100 * rec['core_share_at_250hz']:.2f} % "
          f"of one core at {RATE_HZ} Hz; file {rec['file_mb']:.1f} MB")
    for key, r in results.items():
        if key.startswith("replay"):
            print(f"{key}: {r['file_mb']:.1f} MB; rcac-companion replay {r['replay_s']:.2f} s "
                  f"(without figures {r['replay_no_plots_s']:.2f} s); in process: read "
                  f"{r['read_s']:.3f} s, statistics {r['metrics_s']:.3f} s, figures "
                  f"{r['plots_s']:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
