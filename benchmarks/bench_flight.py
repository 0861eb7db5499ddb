"""Flight speed: the setpoint stream as the vehicle receives it, a whole helix with a speed
factor, and the simulated vehicle's CPU at speed factor 1.

Runs `rcac-companion sim-vehicle` and `rcac-companion fly --connect` as two processes, as a
user would, and reads the vehicle's statistics file (setpoint arrival times on the vehicle's
wall clock, its CPU time). Targets (issue 7): setpoints at the configured rate with a 99th
percentile gap at most 2x the nominal period; a full helix (~63 s of flight plus take-off and
landing) in at most a tenth of that with the speed factor; the vehicle at speed factor 1 at
most 25 % of one core.

    python benchmarks/bench_flight.py                 # speed factors 1, 10, 20 (about 2 min)
    python benchmarks/bench_flight.py --speeds 10 --duration 60
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from rcac_companion.flight.embedded_vehicle import free_instance  # noqa: E402


def run(speed: float, duration: float, rate: float, tmp: Path) -> dict:
    n = free_instance(first=30)
    stats = tmp / f"vehicle-{speed:g}.json"
    env = dict(os.environ, RCAC_COMPANION_LOGS=str(tmp / "logs"), PYTHONUNBUFFERED="1")
    cli = [sys.executable, "-m", "rcac_companion.cli"]
    vehicle = subprocess.Popen([*cli, "sim-vehicle", "--instance", str(n), "--speed-factor",
                                str(speed), "--boot-time", "0.5", "--stats", str(stats)],
                               stdout=subprocess.PIPE, text=True, env=env)
    assert vehicle.stdout.readline().startswith("ready")
    t0 = time.monotonic()
    fly = subprocess.run([*cli, "fly", "helix", "--params", "baseline", "--connect",
                          f"udpin://127.0.0.1:{14540 + n}", "--speed-factor", str(speed),
                          "--duration", str(duration), "--rate", str(rate), "--no-record",
                          "--json"], capture_output=True, text=True, env=env)
    wall = time.monotonic() - t0
    vehicle.terminate()
    vehicle.wait(timeout=20)
    doc = json.loads(fly.stdout)
    st = json.loads(stats.read_text())
    events = {e["text"]: e["t_s"] for e in doc["events"]}
    start = events[next(k for k in events if k.startswith("mission"))]
    flight_s = doc["events"][-1]["t_s"] - events["armed"]
    t_sp = np.array(st["setpoints_wall_s"])
    # the mission's stream: the last `duration` seconds of setpoints before the landing
    gaps_vehicle = np.diff(t_sp) * speed
    mission = gaps_vehicle[-int(duration * rate):]
    period = 1.0 / rate
    return {
        "speed_factor": speed, "result": doc["result"], "rms_horizontal_m":
        doc["rms"]["horizontal"] if doc["rms"] else None,
        "flight_s (arm to disarm, vehicle time)": round(flight_s, 1),
        "fly command wall s": round(wall, 2),
        "flight wall s": round(flight_s / speed, 2),
        "setpoint rate Hz (vehicle time)": round(1.0 / float(np.mean(mission)), 2),
        "gap p50 / p99 / max in periods": [round(float(np.percentile(mission, 50)) / period, 2),
                                           round(float(np.percentile(mission, 99)) / period, 2),
                                           round(float(mission.max()) / period, 2)],
        "vehicle CPU % of one core": round(100 * st["run_cpu_s"] / st["run_wall_s"], 1),
        "mission starts at (flight s)": start,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speeds", default="1,10,20")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=50.0)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for s in (float(x) for x in args.speeds.split(",")):
            d = args.duration if s > 1 else min(args.duration, 30.0)
            print(json.dumps(run(s, d, args.rate, Path(tmp))), flush=True)


if __name__ == "__main__":
    main()
