"""Learning in flight (``fly --learn-in-flight``) on the simulated vehicle: tracking with and
without the adaptation, on the vehicle the gains were learned for and on one that differs
from it, and the setpoint loop's timing at 50 and 100 Hz.

Runs ``rcac-companion learn --vehicle x500`` (the sim-learned helix gains), then
``rcac-companion sim-vehicle`` and ``rcac-companion fly --connect`` as two processes per
flight, as a user would. Every flight flies the helix for ``--duration`` s with the companion's
outer law (``--learn-in-flight``), from the sim-learned gains, with (``learn``) or without
(``fixed``, ``--no-adapt``) CT-RCAC, the same seed per vehicle. The ``fly`` side always
believes the vehicle is the x500 profile (``--vehicle x500``); the simulated vehicle is the
x500 or the x500 with ``--mass-factor`` (1.15) times its mass (MPC_THR_HOVER left at the x500's,
as a user who did not re-tune it).

Figures: horizontal RMS of the tracking error over the last 20 s of the mission (the
recording's ``/samples/tracking_error``), the largest relative change of the outer gains, and
the setpoint period as the vehicle received the stream (its statistics file: arrival times on
its wall clock x the speed factor) p50 / p99 over the mission, and on the companion's side
(flight time) the setpoint period and the estimate's age at each setpoint p50 / p99.

    python benchmarks/bench_inflight.py                    # about 3 min
    python benchmarks/bench_inflight.py --speed 5 --duration 60 --mass-factor 1.3
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from rcac_companion.flight.embedded_vehicle import free_instance  # noqa: E402

CLI = [sys.executable, "-m", "rcac_companion.cli"]


def heavy_profile(factor: float, tmp: Path, lag_factor: float = 1.0) -> Path:
    """The x500 profile with ``factor`` times its mass and ``lag_factor`` times its motor
    time constants."""
    text = (ROOT / "sim" / "vehicle_profiles" / "x500.toml").read_text()
    mass = float(re.search(r"^mass_kg = ([0-9.]+)", text, re.M).group(1))
    text = re.sub(r"^mass_kg = [0-9.]+", f"mass_kg = {mass * factor:.4f}", text, count=1,
                  flags=re.M)
    for key in ("time_constant_up_s", "time_constant_down_s"):
        value = float(re.search(rf"^{key} = ([0-9.]+)", text, re.M).group(1))
        text = re.sub(rf"^{key} = [0-9.]+", f"{key} = {value * lag_factor:.5f}", text,
                      count=1, flags=re.M)
    path = tmp / f"x500-mass-x{factor:g}-lag-x{lag_factor:g}.toml"
    path.write_text(text)
    return path


def flight(tmp: Path, gains: Path, vehicle: str, seed: int, speed: float, duration: float,
           rate: float, adapt: bool, tag: str, extra: tuple = ()) -> dict:
    n = free_instance(first=30, last=34)
    stats = tmp / f"vehicle-{tag}.json"
    env = dict(os.environ, RCAC_COMPANION_LOGS=str(tmp / "logs"), PYTHONUNBUFFERED="1")
    sim = subprocess.Popen([*CLI, "sim-vehicle", "--instance", str(n), "--speed-factor",
                            str(speed), "--boot-time", "0.5", "--seed", str(seed), "--vehicle",
                            vehicle, "--stats", str(stats)], stdout=subprocess.PIPE, text=True,
                           env=env)
    while not (line := sim.stdout.readline()).startswith("ready"):
        assert line, "the simulated vehicle did not start"
    record = tmp / f"{tag}.mcap"
    t0 = time.monotonic()
    fly = subprocess.run([*CLI, "fly", "helix", "--gains", str(gains), "--clamp", "--vehicle",
                          "x500", "--connect", f"udpin://127.0.0.1:{14540 + n}",
                          "--speed-factor", str(speed), "--duration", str(duration), "--rate",
                          str(rate), "--learn-in-flight", "--learn-watchdog", "0.5",
                          "--record", str(record), "--json", *extra,
                          *([] if adapt else ["--no-adapt"])],
                         capture_output=True, text=True, env=env)
    wall = time.monotonic() - t0
    sim.terminate()
    sim.wait(timeout=20)
    if not fly.stdout.strip():
        return {"tag": tag, "result": "error", "reason": fly.stderr.strip()[-500:]}
    doc = json.loads(fly.stdout)
    out = {"tag": tag, "result": doc["result"], "reason": doc["reason"], "wall_s": wall}
    if doc["result"] != "completed":
        return out
    from rcac_companion.records.metrics import error_stats
    from rcac_companion.records.read_log import read_flight_log

    log = read_flight_log(record)
    start, end = log.scoring_window
    last20 = error_stats(log.tracking.t, log.tracking.value, (end - 20.0, end))
    out["rms_last20_horizontal_m"] = last20["rms"]["horizontal"]
    out["rms_last20_z_m"] = last20["rms"]["z"]
    out["max_change_floored"] = doc["learning"]["max_change_floored"]
    out["final_outer"] = np.round(doc["learning"]["final_outer"], 4).tolist()
    t_sp = np.array(json.loads(stats.read_text())["setpoints_wall_s"])
    gaps = np.diff(t_sp)[-int(duration * rate):] * speed
    out["period_p50_ms"] = 1e3 * float(np.percentile(gaps, 50))
    out["period_p99_ms"] = 1e3 * float(np.percentile(gaps, 99))
    out["max_gap_ms"] = 1e3 * float(gaps.max())
    for name, v in doc["learning"].get("loop_timing", {}).items():  # the companion's side
        out[f"companion_{name}_p50_ms"] = 1e3 * v["p50_s"]
        out[f"companion_{name}_p99_ms"] = 1e3 * v["p99_s"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speed", type=float, default=5.0)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--mass-factor", type=float, default=1.15)
    ap.add_argument("--lag-factor", type=float, default=1.0,
                    help="the heavy vehicle's motor time constants x this (default 1)")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--r-theta-scale", type=float, default=None,
                    help="--learn-r-theta-scale of the learning flights (default: fly's)")
    ap.add_argument("--only", default="", help="comma-separated tags to run")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        gains = tmp / "x500-helix.toml"
        subprocess.run([*CLI, "learn", "--vehicle", "x500", "--out", str(gains), "--no-plots"],
                       check=True, capture_output=True)
        heavy = str(heavy_profile(args.mass_factor, tmp, args.lag_factor))
        cases = [("x500-fixed-50", "x500", 50.0, False), ("x500-learn-50", "x500", 50.0, True),
                 ("heavy-fixed-50", heavy, 50.0, False), ("heavy-learn-50", heavy, 50.0, True),
                 ("x500-learn-100", "x500", 100.0, True)]
        only = set(filter(None, args.only.split(",")))
        rows = []
        for tag, vehicle, rate, adapt in cases:
            if only and tag not in only:
                continue
            extra = () if args.r_theta_scale is None else (
                "--learn-r-theta-scale", str(args.r_theta_scale))
            row = flight(tmp, gains, vehicle, args.seed, args.speed, args.duration, rate,
                         adapt, tag, extra)
            rows.append(row)
            time.sleep(2.0)  # the vehicle's ports released before the next one binds
            print(json.dumps(row), flush=True)
        print(json.dumps({"speed": args.speed, "duration": args.duration,
                          "mass_factor": args.mass_factor, "lag_factor": args.lag_factor,
                          "seed": args.seed,
                          "flights": rows}, indent=1))


if __name__ == "__main__":
    main()
