"""Learning in flight (``fly --learn-in-flight``) on the simulated vehicle: tracking with and
without the adaptation, on the vehicle the gains were learned for and on vehicles that differ
from it, and the setpoint loop's timing at 50 and 100 Hz, the transport included, on an idle
and on a deliberately loaded machine.

Runs ``rcac-companion learn --vehicle x500 --plant ideal`` (the sim-learned helix gains;
``--plant vehicle`` for gains learned on the x500's rotor model, ``--plant px4-ready`` for
``learn --vehicle x500 --px4-ready --environment px4-gps``), then
``rcac-companion sim-vehicle`` and ``rcac-companion fly --connect`` as two processes per
flight, as a user would. Every flight flies the helix for ``--duration`` s with the companion's
outer law (``--learn-in-flight``), from the sim-learned gains, with (``learn``) or without
(``fixed``, ``--no-adapt``) CT-RCAC, the same seed for every flight; PX4's attitude loops fly
the sim-learned inner gains mapped and uploaded (``--gains FILE --clamp``) or, with
``--inner px4``, PX4's defaults (``--params baseline --start-gains FILE``). The ``fly`` side always
believes the vehicle is the x500 profile (``--vehicle x500``); the simulated vehicle is the
x500, or the x500 changed by a ``--vehicles`` spec (comma-separated ``key=factor``, specs
separated by ``;``): ``mass`` (mass x factor; MPC_THR_HOVER stays the x500's, as a user who
did not re-tune it), ``lag`` (motor time constants), ``inertia`` (the inertia), ``drag``
(linear and quadratic drag), ``hover`` (MPC_THR_HOVER x factor, the vehicle unchanged),
``thrust`` (the rotors' thrust coefficient: a weaker or stronger motor).

Figures: horizontal and vertical RMS of the tracking error over the last 20 s of the mission
(the recording's ``/samples/tracking_error``), the largest relative change of the outer gains,
the hover thrust the law used; for the timing (``--timing``): the setpoint period as the
vehicle received the stream (its wall clock x the speed factor), and the end-to-end delay
from a position estimate (the vehicle sending its LOCAL_POSITION_NED) to the vehicle
receiving the SET_ATTITUDE_TARGET computed from it: the vehicle's statistics file holds both
(wall times, the estimate's north and the thrust as on the wire), the companion's trace
(``RCAC_COMPANION_INFLIGHT_TRACE``) which estimate each setpoint used; they are matched on
those float32 values. Delays are in flight time (wall x the speed factor), so a timing run is
best at ``--speed 1``. ``--load N`` runs N busy processes (a pure-Python spin each) for the
whole run.

    python benchmarks/bench_inflight.py                                  # the tracking table
    python benchmarks/bench_inflight.py --vehicles "mass=1.5;lag=2,inertia=1.5"
    python benchmarks/bench_inflight.py --timing --speed 1 --duration 30 [--load 2]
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
from rcac_companion.flight.inflight_learning import TRACE_ENV  # noqa: E402

CLI = [sys.executable, "-m", "rcac_companion.cli"]
SPEC_KEYS = ("mass", "lag", "inertia", "drag", "hover", "thrust")


def _scale(text: str, key: str, factor: float, fmt: str = ".6g") -> str:
    """``key = number`` or ``key = [numbers]`` (first occurrence) times ``factor``."""
    m = re.search(rf"^{key} = (\[[^\]]*\]|[0-9.e+-]+)", text, re.M)
    assert m, key
    value = m.group(1)
    if value.startswith("["):
        nums = [float(x) for x in value.strip("[]").split(",")]
        new = "[" + ", ".join(f"{x * factor:{fmt}}" for x in nums) + "]"
    else:
        new = f"{float(value) * factor:{fmt}}"
    return text[:m.start(1)] + new + text[m.end(1):]


def parse_spec(spec: str) -> dict[str, float]:
    out = {}
    for part in filter(None, (p.strip() for p in spec.split(","))):
        key, _, value = part.partition("=")
        if key not in SPEC_KEYS:
            raise SystemExit(f"unknown vehicle change {key!r}: one of {', '.join(SPEC_KEYS)}")
        out[key] = float(value)
    return out


def vehicle_profile(spec: dict[str, float], tmp: Path) -> Path:
    """The x500 profile changed as ``spec`` says (module docstring)."""
    text = (ROOT / "sim" / "vehicle_profiles" / "x500.toml").read_text()
    for key, factor in spec.items():
        if key == "mass":
            text = _scale(text, "mass_kg", factor)
        elif key == "lag":
            text = _scale(_scale(text, "time_constant_up_s", factor), "time_constant_down_s",
                          factor)
        elif key == "inertia":
            text = _scale(text, "inertia_kg_m2", factor)
        elif key == "drag":
            text = _scale(_scale(text, "linear_n_per_m_s", factor), "quadratic_n_per_m2_s2",
                          factor)
        elif key == "hover":
            text = _scale(text, "MPC_THR_HOVER", factor, ".4f")
        elif key == "thrust":
            text = _scale(text, "thrust_coefficient", factor)
    name = "x500-" + "-".join(f"{k}{v:g}" for k, v in spec.items())
    text = re.sub(r'^name = "x500"', f'name = "{name}"', text, count=1, flags=re.M)
    path = tmp / f"{name}.toml"
    path.write_text(text)
    return path


def end_to_end(stats: dict, trace: list, speed: float) -> dict:
    """The delay from each estimate the companion used (the vehicle's send of that
    LOCAL_POSITION_NED) to the vehicle's receipt of the setpoint computed from it, matched
    on the float32 north and thrust; flight time [ms] p50 / p99 / max and how many matched."""
    sent: dict[float, list[float]] = {}
    for wall, x in stats["positions_sent"]:
        sent.setdefault(float(np.float32(x)), []).append(wall)
    received: dict[float, float] = {}
    for wall, thrust in stats["attitude_targets"]:
        received.setdefault(float(np.float32(thrust)), wall)  # MAVSDK repeats: the first
    delays = []
    for x, thrust in trace:
        rx = received.get(float(np.float32(thrust)))
        tx = sent.get(float(np.float32(x)))
        if rx is None or tx is None:
            continue
        before = [w for w in tx if w <= rx]
        if before:
            delays.append((rx - before[-1]) * speed)
    if not delays:
        return {"matched": 0, "setpoints": len(trace)}
    a = 1e3 * np.asarray(delays)
    return {"matched": len(delays), "setpoints": len(trace), "p50_ms": float(np.median(a)),
            "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max())}


def peak_error(recording: Path, until_s: float) -> float:
    """The largest |estimate - setpoint| [m] from the first offboard setpoint to ``until_s``
    (the transfer, the hold and the mission's settling time)."""
    from rcac_companion.records.mcap_format import SETPOINT_COLUMNS, STATE_COLUMNS
    from rcac_companion.records.mcap_reader import sample_columns
    from rcac_companion.records.mcap_scan import scan_mcap

    scan = scan_mcap(recording, ["/samples/state", "/samples/setpoint"])
    st = sample_columns(scan, "/samples/state", tuple(k for k, _ in STATE_COLUMNS))
    sp = sample_columns(scan, "/samples/setpoint", tuple(k for k, _ in SETPOINT_COLUMNS))
    keep = (st["t_s"] >= sp["t_s"][0]) & (st["t_s"] <= until_s)
    idx = np.clip(np.searchsorted(sp["t_s"], st["t_s"][keep], side="right") - 1, 0, None)
    d = np.column_stack([st[k][keep] - sp[k][idx] for k in ("x_m", "y_m", "z_m")])
    return float(np.linalg.norm(d, axis=1).max())


def flight(tmp: Path, gains: Path, vehicle: str, seed: int, speed: float, duration: float,
           rate: float, adapt: bool, tag: str, extra: tuple = (), inner: str = "learned",
           start: Path | None = None) -> dict:
    n = free_instance(first=30, last=39)
    stats = tmp / f"vehicle-{tag}.json"
    trace = tmp / f"trace-{tag}.json"
    env = dict(os.environ, RCAC_COMPANION_LOGS=str(tmp / "logs"), PYTHONUNBUFFERED="1")
    sim = subprocess.Popen([*CLI, "sim-vehicle", "--instance", str(n), "--speed-factor",
                            str(speed), "--boot-time", "0.5", "--seed", str(seed), "--vehicle",
                            vehicle, "--stats", str(stats)], stdout=subprocess.PIPE, text=True,
                           env=env)
    while not (line := sim.stdout.readline()).startswith("ready"):
        assert line, "the simulated vehicle did not start"
    record = tmp / f"{tag}.mcap"
    t0 = time.monotonic()
    upload = ["--gains", str(gains), "--clamp"] if inner == "learned" else [
        "--params", "baseline"]
    if start is not None or inner != "learned":
        upload += ["--start-gains", str(start or gains)]
    fly = subprocess.run([*CLI, "fly", "helix", *upload, "--vehicle",
                          "x500", "--connect", f"udpin://127.0.0.1:{14540 + n}",
                          "--speed-factor", str(speed), "--duration", str(duration), "--rate",
                          str(rate), "--learn-in-flight", "--learn-watchdog", "0.5",
                          "--record", str(record), "--json", *extra,
                          *([] if adapt else ["--no-adapt"])],
                         capture_output=True, text=True, env={**env, TRACE_ENV: str(trace)})
    wall = time.monotonic() - t0
    sim.terminate()
    sim.wait(timeout=20)
    if not fly.stdout.strip():
        return {"tag": tag, "result": "error", "reason": fly.stderr.strip()[-500:]}
    doc = json.loads(fly.stdout)
    learn = doc.get("learning") or {}
    out = {"tag": tag, "result": doc["result"], "reason": doc["reason"], "wall_s": wall,
           "hover": learn.get("hover"), "hover_from": learn.get("hover_from"),
           "hover_measured": learn.get("hover_measured"), "swing": learn.get("swing")}
    if doc["result"] != "completed":
        out["events"] = [f"{e['t_s']:.2f} {e['text']}" for e in doc.get("events", [])][-8:]
        return out
    from rcac_companion.records.metrics import error_stats
    from rcac_companion.records.read_log import read_flight_log

    log = read_flight_log(record)
    start, end = log.scoring_window
    last20 = error_stats(log.tracking.t, log.tracking.value, (end - 20.0, end))
    out["before_mission_peak_m"] = peak_error(record, start)
    out["rms_last20_horizontal_m"] = last20["rms"]["horizontal"]
    out["rms_last20_z_m"] = last20["rms"]["z"]
    out["max_change_floored"] = learn["max_change_floored"]
    out["final_outer"] = np.round(learn["final_outer"], 4).tolist()
    st = json.loads(stats.read_text())
    t_sp = np.array(st["setpoints_wall_s"])
    gaps = np.diff(t_sp)[-int(duration * rate):] * speed
    out["period_p50_ms"] = 1e3 * float(np.percentile(gaps, 50))
    out["period_p99_ms"] = 1e3 * float(np.percentile(gaps, 99))
    out["max_gap_ms"] = 1e3 * float(gaps.max())
    for name, v in learn.get("loop_timing", {}).items():  # the companion's side
        out[f"companion_{name}_p50_ms"] = 1e3 * v["p50_s"]
        out[f"companion_{name}_p99_ms"] = 1e3 * v["p99_s"]
    if trace.exists():
        out["end_to_end"] = end_to_end(st, json.loads(trace.read_text()), speed)
    return out


def spin() -> None:  # a busy process for --load
    while True:
        pass


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speed", type=float, default=2.0)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--vehicles", default="mass=1.15",
                    help="the differing vehicles: specs separated by ';' (module docstring)")
    ap.add_argument("--no-x500", action="store_true", help="only the differing vehicles")
    ap.add_argument("--timing", action="store_true",
                    help="only the timing flights: the x500 learning at 50 and 100 Hz")
    ap.add_argument("--load", type=int, default=0, help="busy processes during the run")
    ap.add_argument("--plant", choices=("ideal", "vehicle", "px4-ready"), default="ideal",
                    help="learn's plant for the start gains (default ideal: the paper's model, "
                         "as the tests' gains; `vehicle`: learn --vehicle's default now; "
                         "`px4-ready`: learn --vehicle x500 --px4-ready --environment px4-gps)")
    ap.add_argument("--inner", choices=("learned", "px4"), default="learned",
                    help="PX4's attitude loops: the sim-learned ones mapped and uploaded "
                         "(--gains FILE --clamp, default) or PX4's defaults (--params baseline "
                         "--start-gains FILE)")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--r-theta-scale", type=float, default=None,
                    help="--learn-r-theta-scale of the learning flights (default: fly's)")
    ap.add_argument("--hover", choices=("hold", "parameter"), default="hold",
                    help="fly's --learn-hover: the law's thrust scale measured in PX4's Hold "
                    "(default) or MPC_THR_HOVER as the vehicle has it")
    ap.add_argument("--hyperparameters", default=None,
                    help="fly's --learn-hyperparameters (default: fly's)")
    ap.add_argument("--outer-scale", type=float, default=1.0,
                    help="start the companion's law from the sim-learned outer gains times this "
                    "(the attitude gains uploaded as learned)")
    ap.add_argument("--only", default="", help="comma-separated tags to run")
    args = ap.parse_args()
    busy = [subprocess.Popen([sys.executable, "-c", "from benchmarks.bench_inflight import "
                              "spin; spin()"], cwd=ROOT) for _ in range(args.load)]
    try:
        run(args)
    finally:
        for p in busy:
            p.terminate()
            p.wait(timeout=10)


def run(args) -> None:
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        gains = tmp / "x500-helix.toml"
        how = (["--px4-ready", "--environment", "px4-gps"] if args.plant == "px4-ready"
               else ["--plant", args.plant])
        subprocess.run([*CLI, "learn", "--vehicle", "x500", *how, "--out", str(gains),
                        "--no-plots"], check=True, capture_output=True)
        start = None
        if args.outer_scale != 1.0:
            from rcac_companion.gains import GainSet, load_gains, save_gains

            learned = load_gains(gains)
            values = learned.values.copy()
            values[:3] *= args.outer_scale
            start = save_gains(GainSet(values, dict(learned.provenance)), tmp / "start.toml")
        if args.timing:
            cases = [("x500-learn-50", "x500", 50.0, True),
                     ("x500-learn-100", "x500", 100.0, True)]
        else:
            cases = [] if args.no_x500 else [("x500-fixed-50", "x500", 50.0, False),
                                             ("x500-learn-50", "x500", 50.0, True)]
            for spec in filter(None, (s.strip() for s in args.vehicles.split(";"))):
                path = str(vehicle_profile(parse_spec(spec), tmp))
                cases += [(f"{spec}-fixed-50", path, 50.0, False),
                          (f"{spec}-learn-50", path, 50.0, True)]
        only = set(filter(None, args.only.split(",")))
        rows = []
        for tag, vehicle, rate, adapt in cases:
            if only and tag not in only:
                continue
            extra = ("--learn-hover", args.hover)
            if args.r_theta_scale is not None:
                extra += ("--learn-r-theta-scale", str(args.r_theta_scale))
            if args.hyperparameters is not None:
                extra += ("--learn-hyperparameters", args.hyperparameters)
            row = flight(tmp, gains, vehicle, args.seed, args.speed, args.duration, rate,
                         adapt, tag, extra, args.inner, start)
            rows.append(row)
            time.sleep(2.0)  # the vehicle's ports released before the next one binds
            print(json.dumps(row), flush=True)
        print(json.dumps({"speed": args.speed, "duration": args.duration,
                          "vehicles": args.vehicles, "load": args.load, "seed": args.seed,
                          "plant": args.plant, "inner": args.inner, "hover": args.hover,
                          "outer_scale": args.outer_scale,
                          "hyperparameters": args.hyperparameters,
                          "load_average": os.getloadavg(),
                          "flights": rows}, indent=1))


if __name__ == "__main__":
    main()
