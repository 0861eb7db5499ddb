"""What the simulated vehicle's identification support costs: the per-tick record of the
vehicle model, and the stream rates a ``fly identify`` asks for.

1. The model alone: CPU time per vehicle second of ``VehicleModel.advance_frame`` (hovering,
   precompiled kernel), with ``record_ticks`` off and on (on: plus reading ``tick_samples``
   every frame, as the vehicle and a logger do).
2. The vehicle on the wire: ``rcac-companion sim-vehicle`` as its own process (as a user runs
   it), a pymavlink client on its API link sending heartbeats, standing armed-less on the
   ground; its CPU seconds per vehicle second (its statistics file) with PX4's default
   streams, then with the identification rates (SERVO_OUTPUT_RAW 100 Hz,
   ACTUATOR_OUTPUT_STATUS 100, HIGHRES_IMU 200, ATTITUDE 250, ATTITUDE_TARGET 50 Hz), and the
   rates received.

    python benchmarks/bench_sim_streams.py [--seconds 20] [--speed 4]

Run it with another checkout on PYTHONPATH to compare (the model part needs the tick record).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

IDENT_REQUESTS = ((36, 10000), (375, 10000), (105, 5000), (30, 4000), (83, 20000))


def model_cost(seconds: float) -> dict:
    from sim.px4_parameters import px4_defaults
    from sim.vehicle_model import Setpoint, VehicleModel
    from sim.vehicles import X500

    out = {}
    for record in (False, True):
        m = VehicleModel(X500, seed=1, start_ned_m=(0.0, 0.0, 0.0))
        m.set_parameters(px4_defaults(X500.px4_airframe))
        m.set_active(True)
        m.set_setpoint(Setpoint((0.0, 0.0, -2.0)))
        if hasattr(m, "record_ticks"):
            m.record_ticks = record
        elif record:
            continue
        m.advance_frame()
        frames = int(seconds / m.frame_s)
        best = float("inf")
        for _ in range(3):
            t0 = time.process_time()
            for _ in range(frames):
                m.advance_frame()
                if record:
                    m.tick_samples  # noqa: B018 - read as a consumer does
            best = min(best, time.process_time() - t0)
        out["record" if record else "plain"] = best / (frames * m.frame_s)
    return out


def vehicle_cost(seconds: float, speed: float, ident: bool, tmp: Path) -> dict:
    from pymavlink import mavutil

    from rcac_companion.flight.embedded_vehicle import free_instance

    n, conn = 60, None
    while conn is None:  # the vehicle's ports and the client's free
        n = free_instance(first=n)
        try:
            conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14540 + n}",
                                              source_system=245, source_component=190,
                                              dialect="development")
        except OSError:
            n += 1
    stats = tmp / f"vehicle-{int(ident)}.json"
    proc = subprocess.Popen([sys.executable, "-m", "rcac_companion.cli", "sim-vehicle",
                             "--instance", str(n), "--speed-factor", str(speed),
                             "--boot-time", "0.5", "--stats", str(stats)],
                            stdout=subprocess.PIPE, text=True)
    try:
        while not proc.stdout.readline().startswith("ready"):
            pass
        counts: Counter = Counter()
        start = None
        t_end = time.monotonic() + seconds / speed + 2.0
        hb = 0.0
        sent = False
        while time.monotonic() < t_end:
            if time.monotonic() - hb > 1.0 / speed:
                conn.mav.heartbeat_send(6, 8, 0, 0, 0)
                hb = time.monotonic()
            m = conn.recv_match(blocking=True, timeout=0.05)
            if m is None:
                continue
            if ident and not sent:
                for msgid, us in IDENT_REQUESTS:
                    conn.mav.command_long_send(1, 1, 511, 0, msgid, us, 0, 0, 0, 0, 0)
                sent = True
            if m.get_type() == "SYSTEM_TIME":  # 1 Hz: count between the first and last
                start = start if start is not None else m.time_boot_ms * 1e-3
                last = m.time_boot_ms * 1e-3
                counted = Counter(counts)
            elif start is not None:
                counts[m.get_type()] += 1
    finally:
        proc.terminate()
        proc.wait(timeout=20)
    st = json.loads(stats.read_text())
    span = last - start
    counts = counted
    rates = {k: round(counts[k] / span, 1) for k in ("SERVO_OUTPUT_RAW", "ACTUATOR_OUTPUT_STATUS",
                                                    "HIGHRES_IMU", "ATTITUDE", "ATTITUDE_TARGET")}
    return {"cpu_per_vehicle_s": st["run_cpu_s"] / st["vehicle_time_s"],
            "messages_per_vehicle_s": round(sum(counts.values()) / span), "rates_hz": rates}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="vehicle seconds per run")
    ap.add_argument("--speed", type=float, default=4.0, help="speed factor of the vehicle")
    args = ap.parse_args()
    mc = model_cost(args.seconds)
    print("model, CPU per vehicle second: " + ", ".join(
        f"{k} {v * 1e3:.2f} ms" for k, v in mc.items()))
    with tempfile.TemporaryDirectory() as tmp:
        for ident in (False, True):
            r = vehicle_cost(args.seconds, args.speed, ident, Path(tmp))
            print(f"vehicle, {'identification' if ident else 'default'} streams: "
                  f"{r['cpu_per_vehicle_s'] * 1e3:.0f} ms CPU per vehicle second, "
                  f"{r['messages_per_vehicle_s']} messages/s on the API link, {r['rates_hz']}")


if __name__ == "__main__":
    main()
