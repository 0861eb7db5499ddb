"""Speed of the Rerun view (issue 8, item 2).

Measures, on this machine (compare ratios, the machine is noisy):

1. the flight loop's cost of ``LiveView.sample`` [us per call] and samples/s through the
   view into a saved recording (save:FILE.rrd, the worker sending in columns);
2. the same with no viewer at the URL (connect to a closed loopback port): call cost and
   ``close()`` time;
3. ``log_recorded_flight`` of a 10-minute flight at 250 Hz (150 000 samples) to a file, and
   the same with one ``log`` call per row for comparison (a 10-s slice, scaled).

    python benchmarks/bench_live.py [--samples N] [--json]
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rcac_companion.records import live, rerun_entities, rerun_sinks  # noqa: E402


def flight(n: int, rate_hz: float = 250.0):
    """t [s], position, quaternion (w, x, y, z), setpoint [m] NED of a helix."""
    t = np.arange(n) / rate_hz
    setpoint = np.column_stack((np.cos(0.5 * t), np.sin(0.5 * t), -0.2 * t))
    position = setpoint + 0.05 * np.column_stack((np.sin(t), np.cos(t), 0 * t))
    yaw = 0.5 * t
    quaternion = np.column_stack((np.cos(yaw / 2), 0 * t, 0 * t, np.sin(yaw / 2)))
    return t, position, quaternion, setpoint


def push(view: live.LiveView, n: int, rate_hz: float | None) -> dict:
    """Push n samples (paced at rate_hz, or as fast as possible) and close."""
    t, position, quaternion, setpoint = flight(n)
    error = position - setpoint
    calls = 0.0
    start = time.perf_counter()
    for i in range(n):
        before = time.perf_counter()
        view.sample(t[i], position[i], quaternion[i], setpoint[i], error[i], 0.0)
        calls += time.perf_counter() - before
        if rate_hz is not None:  # the flight loop sleeps between samples
            time.sleep(max(0.0, start + (i + 1) / rate_hz - time.perf_counter()))
    pushed_s = time.perf_counter() - start
    before = time.perf_counter()
    report = view.close()
    close_s = time.perf_counter() - before
    return {"samples": n, "us_per_sample_call": 1e6 * calls / n,
            "samples_per_s": report["sent"] / (pushed_s + close_s), "close_s": close_s,
            "sent": report["sent"], "dropped": report["dropped"]}


def replay(folder: Path, n: int) -> dict:
    t, position, quaternion, setpoint = flight(n)
    start = time.perf_counter()
    report = live.log_recorded_flight(
        f"save:{folder / 'replay.rrd'}", name="bench", t_s=t, position_ned_m=position,
        setpoint_ned_m=setpoint, error_ned_m=position - setpoint, yaw_error_rad=0 * t,
        quaternion_wxyz=quaternion)
    columns_s = time.perf_counter() - start
    rr = rerun_sinks.import_rerun()
    rec = rr.RecordingStream("bench")
    rec.save(folder / "rows.rrd")
    m = min(n, 2500)
    start = time.perf_counter()
    for i in range(m):
        rec.set_time(rerun_entities.TIMELINE, duration=t[i])
        rec.log(rerun_entities.VEHICLE, rr.Transform3D(translation=position[i],
                                             quaternion=quaternion[i, [1, 2, 3, 0]]))
        rec.log(rerun_entities.SETPOINT, rr.Points3D([setpoint[i]]))
        for k, axis in enumerate("xyz"):
            rec.log(rerun_entities.ERRORS[axis], rr.Scalars(position[i, k] - setpoint[i, k]))
        rec.log(rerun_entities.ERRORS["yaw"], rr.Scalars(0.0))
    rows_s = (time.perf_counter() - start) * n / m
    rec.flush(timeout_sec=5.0)
    rec.disconnect()
    return {"samples": n, "send_columns_s": columns_s, "log_per_row_s_scaled": rows_s,
            "rows": report["rows"]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=20000)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        results = {
            "save_burst": push(live.LiveView.open(f"save:{folder / 'a.rrd'}", name="burst",
                                                  queue_size=args.samples), args.samples,
                               None),
            "save_250hz_4s": push(live.LiveView.open(f"save:{folder / 'b.rrd'}", name="paced"),
                                  1000, 250.0),
            "no_viewer": push(live.LiveView.open(
                f"connect:rerun+http://127.0.0.1:{port}/proxy", name="none"), args.samples,
                None),
            "replay_10min_250hz": replay(folder, 150_000),
        }
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        for name, row in results.items():
            print(name, {k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
