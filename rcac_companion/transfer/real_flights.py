"""Predicting real PX4 flights: a real flight's setpoints and parameters flown in the target
model, scored the way the real flight is scored.

For each real flight (a PX4 ULog, ``.ulg.gz``, or an ``.npz`` extract of one):

1. **The flight**: the estimate (vehicle_local_position) and the setpoint sent
   (trajectory_setpoint, held onto the estimate's times), read by
   :func:`rcac_companion.records.read_log.read_flight_log`. The mission is found in the
   setpoint stream: its start is the end of the longest stretch, while in Offboard, during
   which the setpoint did not move (the flights hold 5 s at the helix start); the score is the
   horizontal, x, y, z and yaw RMS of estimate minus setpoint over mission time
   [settle_s, settle_s + score_s] (10-60 s), time-weighted (:func:`records.metrics.error_stats`).
   Attitude: roll and pitch standard deviation, the largest tilt, roll- and pitch-rate RMS over
   the same window.
2. **The prediction**: the target model (:func:`rcac_companion.transfer.target.fly_target`) hovering
   at the hold's setpoint, flying the recorded setpoint stream from the start of the hold
   (:func:`rcac_companion.missions.sampled_mission`, position only, as the flights were flown),
   with the PX4 parameters the flight flew (the log's parameters at the start of the hold), on
   the given vehicle profile and environment; scored on the model's *estimate* (what its
   controller saw) over the same window, mean over seeds.

Nothing of the real flight but its setpoints, its parameters and its start enters the
prediction: the model's numbers are set beforehand (vehicle profile, sensors, estimator,
command delay).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from rcac_companion.errors import RcacError
from sim.px4_parameters import CONTROL_PARAMETERS

AXES = ("horizontal", "x", "y", "z", "yaw")
ATTITUDE = ("roll_std_deg", "pitch_std_deg", "tilt_max_deg", "roll_rate_rms", "pitch_rate_rms")
MOVING_M = 1e-4  # a setpoint change smaller than this between samples is no motion


@dataclass
class RealFlight:
    """A real flight prepared for the comparison (times in the log's seconds).

    Attributes:
        path, label: the file and its name in tables (the file's stem).
        hold_start_s, mission_start_s: start of the hold at the mission's start point and of
            the mission itself.
        window: the scored interval (mission time settle_s .. settle_s + score_s).
        parameters: the PX4 control parameters flown (name -> value).
        setpoint_t, setpoint: the setpoint stream from the hold on (n,), (n, 3) NED [m].
        real: RMS per axis (:data:`AXES`) and attitude figures (:data:`ATTITUDE`).
    """

    path: Path
    label: str
    hold_start_s: float
    mission_start_s: float
    window: tuple[float, float]
    parameters: dict[str, float]
    setpoint_t: np.ndarray
    setpoint: np.ndarray
    yaw_setpoint: float
    real: dict[str, float | None] = field(default_factory=dict)
    estimator_error: tuple[np.ndarray, np.ndarray] | None = None


def recorded_estimator_error(path: Path, log) -> tuple[np.ndarray, np.ndarray] | None:
    """The flight's own estimator error, when the log has the simulator's ground truth
    (vehicle_local_position_groundtruth, as PX4 SITL logs it): ``(t_s (m,), error (m, 6))``,
    estimate minus truth (position, velocity; NED) on the log's time, the constant offset
    between the two local origins removed (the mean over the airborne part). None without
    ground truth."""
    ulog = _open_raw(path)
    if ulog is None:
        return None
    try:
        truth = ulog.get_dataset("vehicle_local_position_groundtruth").data
        est = ulog.get_dataset("vehicle_local_position").data
    except (IndexError, KeyError, ValueError):
        return None
    te = (np.asarray(est["timestamp"], dtype=np.int64) - ulog.start_timestamp) / 1e6
    tt = (np.asarray(truth["timestamp"], dtype=np.int64) - ulog.start_timestamp) / 1e6
    cols = ("x", "y", "z", "vx", "vy", "vz")
    err = np.column_stack([np.asarray(est[c], dtype=float) - np.interp(te, tt, truth[c])
                           for c in cols])
    airborne = np.zeros(te.size, dtype=bool)
    for a, b in log.airborne_intervals:
        airborne |= (te >= a) & (te <= b)
    if airborne.sum() < 10:
        return None
    err[:, :3] -= np.nanmean(err[airborne, :3], axis=0)
    ok = np.all(np.isfinite(err), axis=1)
    return te[ok], err[ok]


def _open_raw(path: Path):
    """The log's topics (pyulog's ULog, or an .npz extract read like one); None if the
    file is neither."""
    from rcac_companion.records.ulog_extract import UlogExtract

    if path.suffix == ".npz":
        return UlogExtract(path)
    import gzip
    import tempfile

    from pyulog import ULog

    topics = ["vehicle_local_position", "vehicle_local_position_groundtruth"]
    try:
        if path.name.endswith(".gz"):
            with tempfile.NamedTemporaryFile(suffix=".ulg") as tmp:
                with gzip.open(path, "rb") as src:
                    tmp.write(src.read())
                tmp.flush()
                return ULog(tmp.name, message_name_filter_list=topics)
        return ULog(str(path), message_name_filter_list=topics)
    except Exception:  # noqa: BLE001 - the flight itself was read; no truth, no replay
        return None


def _mission_start(log) -> tuple[float, float]:
    """(hold start, mission start): the longest stretch with a still setpoint while in
    Offboard (or anywhere airborne if the log has no modes)."""
    t, sp = log.t, log.position_setpoint
    offboard = [(s.start_s, s.end_s) for s in log.modes if s.name.lower() == "offboard"]
    spans = offboard or [(float(t[0]), float(t[-1]))]
    best = None
    for a, b in spans:
        sel = np.flatnonzero((t >= a) & (t <= b) & np.all(np.isfinite(sp), axis=1))
        if sel.size < 3:
            continue
        step = np.linalg.norm(np.diff(sp[sel], axis=0), axis=1)
        still = step < MOVING_M
        run_start = None
        for i, s in enumerate(still):
            if s and run_start is None:
                run_start = i
            if (not s or i == still.size - 1) and run_start is not None:
                end = i + 1 if s else i
                t0, t1 = float(t[sel[run_start]]), float(t[sel[end]])
                if best is None or t1 - t0 > best[1] - best[0]:
                    best = (t0, t1)
                run_start = None
    if best is None or best[1] - best[0] < 1.0:
        raise RcacError(f"{log.source}: no hold before a mission found in the setpoints "
                        "(the comparison needs a still setpoint, then the mission)")
    return best


def _attitude_figures(t, euler, rates, window) -> dict[str, float | None]:
    if euler is None or rates is None:
        return dict.fromkeys(ATTITUDE)
    sel = (t >= window[0]) & (t <= window[1])
    if sel.sum() < 3:
        return dict.fromkeys(ATTITUDE)
    roll, pitch = euler[sel, 0], euler[sel, 1]
    tilt = np.degrees(np.arccos(np.clip(np.cos(roll) * np.cos(pitch), -1.0, 1.0)))
    w = rates[sel]
    return {"roll_std_deg": float(np.degrees(np.std(roll))),
            "pitch_std_deg": float(np.degrees(np.std(pitch))),
            "tilt_max_deg": float(tilt.max()),
            "roll_rate_rms": float(np.sqrt(np.mean(w[:, 0] ** 2))),
            "pitch_rate_rms": float(np.sqrt(np.mean(w[:, 1] ** 2)))}


def load_real_flight(path: Path, settle_s: float = 10.0, score_s: float = 50.0) -> RealFlight:
    """Read a real flight and score it (see the module docstring)."""
    from rcac_companion.records.metrics import error_stats
    from rcac_companion.records.read_log import read_flight_log

    path = Path(path)
    log = read_flight_log(path)
    hold_start, start = _mission_start(log)
    window = (start + settle_s, start + settle_s + score_s)
    if log.t[-1] < window[1]:
        raise RcacError(f"{path}: the flight ends {window[1] - log.t[-1]:.1f} s before the "
                        "end of the scored window")
    err = np.column_stack((log.position - log.position_setpoint,
                           log.yaw - log.yaw_setpoint))
    stats = error_stats(log.t, err, window)
    real = {a: stats["rms"][a] for a in AXES}
    att = log.attitude
    rates = log.rates
    rates_on_att = None
    if att is not None and rates is not None:
        rates_on_att = np.column_stack([np.interp(att.t, rates.t, rates.value[:, i])
                                        for i in range(3)])
    real |= _attitude_figures(att.t if att is not None else None,
                              att.value if att is not None else None, rates_on_att, window)
    params = dict(log.parameters)
    for t, name, value in log.parameter_changes:
        if t <= hold_start:
            params[name] = value
    flown = {n: params[n] for n in CONTROL_PARAMETERS if n in params}
    keep = (log.t >= hold_start) & np.all(np.isfinite(log.position_setpoint), axis=1)
    yaw_sp = log.yaw_setpoint[keep]
    return RealFlight(path=path, label=path.name.split(".")[0], hold_start_s=hold_start,
                      mission_start_s=start, window=window, parameters=flown,
                      setpoint_t=log.t[keep], setpoint=log.position_setpoint[keep],
                      yaw_setpoint=float(np.nanmedian(yaw_sp)) if yaw_sp.size else 0.0,
                      real=real, estimator_error=recorded_estimator_error(path, log))


def predict(flight: RealFlight, vehicle, environment, seeds: int = 3,
            estimator: str = "drawn") -> dict:
    """The target model's figures for ``flight`` (mean over seeds 0..seeds-1); keys as
    ``flight.real``, plus ``"unstable"`` (messages) when a seed was unstable.

    ``estimator``: ``"drawn"``, the environment's estimator error, a new draw per seed (a
    prediction); ``"recorded"``, the flight's own estimator error where its log has the
    simulator's truth (a hindcast: what the model does with the error the flight had)."""
    from rcac_companion.missions import sampled_mission
    from rcac_companion.transfer.target import (
        ControllerKind,
        TargetController,
        TargetScenario,
        fly_target,
    )
    from sim.px4_parameters import px4_defaults

    t0 = flight.hold_start_s
    mission = sampled_mission(flight.label, flight.setpoint_t - t0, flight.setpoint,
                              yaw_rad=flight.yaw_setpoint, source=str(flight.path))
    duration = flight.window[1] - t0
    scenario = TargetScenario(mission, vehicle, environment, duration_s=duration,
                              feedforward=False, settle_s=flight.window[0] - t0,
                              start_ned_m=tuple(float(v) for v in flight.setpoint[0]))
    params = px4_defaults(vehicle.px4_airframe) | flight.parameters
    ctrl = TargetController(flight.label, ControllerKind.PX4, params)
    replay = None
    if estimator == "recorded":
        if flight.estimator_error is None:
            raise RcacError(f"{flight.path}: no ground truth in the log: its estimator error "
                            "cannot be replayed (use the drawn one)")
        t_err, err = flight.estimator_error
        replay = (t_err - t0, err)
    rows, unstable = [], []
    for seed in range(seeds):
        run = fly_target(scenario, ctrl, seed, estimate_error=replay)
        if not run.stable:
            unstable.append(f"seed {seed}: {run.message}")
            continue
        m = run.metrics(of="estimate")
        row = {a: m[a] for a in AXES}
        row |= _attitude_figures(run.t, run.euler, run.rates,
                                 (scenario.settle_s, scenario.duration_s))
        rows.append(row)
    out: dict = {k: (float(np.mean([r[k] for r in rows])) if rows else None)
                 for k in (*AXES, *ATTITUDE)}
    if unstable:
        out["unstable"] = unstable
    return out


def compare_flights(paths, vehicle, environment, seeds: int = 3, progress=None,
                    estimator: str = "drawn") -> dict:
    """``{"flights": [{"file", "label", "real", "predicted", "ratio"}], "ratios_to_baseline":
    {...}}`` for the real flights at ``paths``; ratios to the mean of the flights whose label
    starts with ``baseline`` when there are any."""
    flights = []
    for i, p in enumerate(paths):
        f = load_real_flight(Path(p))
        pred = predict(f, vehicle, environment, seeds, estimator)
        ratio = {a: (pred[a] / f.real[a] if pred.get(a) and f.real.get(a) else None)
                 for a in (*AXES, *ATTITUDE)}
        flights.append({"file": str(p), "label": f.label, "real": f.real, "predicted": pred,
                        "ratio": ratio, "window_s": list(f.window),
                        "mission_start_s": f.mission_start_s})
        if progress is not None:
            progress((i + 1) / len(paths))
    return {"flights": flights, "ratios_to_baseline": _ratios_to_baseline(flights),
            "vehicle": vehicle.name, "seeds": seeds, "estimator": estimator}


def _group(label: str) -> str:
    """``baseline_2`` -> ``baseline``: flights of one parameter set."""
    head, _, tail = label.rpartition("_")
    return head if tail.isdigit() and head else label


def _ratios_to_baseline(flights: list[dict]) -> dict:
    groups: dict[str, list[dict]] = {}
    for f in flights:
        groups.setdefault(_group(f["label"]), []).append(f)
    if "baseline" not in groups:
        return {}

    def mean(fs, which):
        vals = [f[which]["horizontal"] for f in fs if f[which].get("horizontal")]
        return float(np.mean(vals)) if vals else math.nan

    base_real, base_pred = mean(groups["baseline"], "real"), mean(groups["baseline"],
                                                                    "predicted")
    return {g: {"real": mean(fs, "real") / base_real,
                "predicted": mean(fs, "predicted") / base_pred}
            for g, fs in groups.items() if g != "baseline"}
