"""Error statistics of a flight: RMS, max and 95th percentile per axis, time-weighted.

For a series ``e(t_i)`` the statistics over the selected samples S are

    RMS = sqrt( sum_S w_i e_i^2 / sum_S w_i )
    max = max_S |e_i|
    p95 = the smallest |e_i| such that the samples at or below it hold >= 95 % of sum_S w_i

with ``w_i`` the time each sample stands for: half the interval to each neighbour, the first
and last samples taking their one interval in full (so on uniform samples every weight is
equal and the RMS is the plain mean of :meth:`rcac_companion.transfer.target.TargetRun.metrics`),
and each half-interval capped at four median intervals (a logging dropout counts as missing
time, not as the neighbours' values). Weights come from the whole series before any
selection, so dropping samples (landed, NaN setpoint, outside the window) never stretches
their neighbours. Angle errors (yaw, roll, pitch) are wrapped to (-pi, pi] first;
``horizontal`` is ``hypot(x, y)`` per sample.

Which samples are scored (:func:`flight_metrics`): with a scoring window recorded (``fly``,
``validate --record``), exactly the window, so replay reports the numbers the flight printed;
without one, the airborne samples whose setpoint is finite. The headline position error is
the recorded tracking error when the recording carries it, else the estimate minus the held
setpoint. :func:`error_stats` is the one function both ``fly`` and replay call.
"""

from __future__ import annotations

import numpy as np

from rcac_companion.records.attitude import wrap_angle
from rcac_companion.records.flight_log import FlightLog, Segment, Track

ANGULAR = ("yaw", "roll", "pitch")
HEADLINE = ("x", "y", "z", "horizontal", "yaw")
GAP_FACTOR = 4.0
PERCENTILE = 95.0


def sample_weights(t_s: np.ndarray) -> np.ndarray:
    """Time each sample stands for [s] (see the module docstring); (n,) for sorted ``t_s``."""
    t = np.asarray(t_s, dtype=float)
    if t.size < 2:
        return np.ones(t.size)
    dt = np.diff(t)
    positive = dt[dt > 0]
    if positive.size:
        dt = np.minimum(dt, GAP_FACTOR * float(np.median(positive)))
    left = np.concatenate((dt[:1], dt))
    right = np.concatenate((dt, dt[-1:]))
    return 0.5 * (left + right)


def _weighted_percentile(values: np.ndarray, weights: np.ndarray, q: float) -> float:
    order = np.argsort(values)
    cw = np.cumsum(weights[order])
    idx = int(np.searchsorted(cw, q / 100.0 * cw[-1] * (1.0 - 1e-12), side="left"))
    return float(values[order][min(idx, values.size - 1)])


def _stats(e: np.ndarray, w: np.ndarray) -> tuple[float, float, float] | None:
    if e.size == 0 or not np.any(w > 0):
        return None
    a = np.abs(e)
    rms = float(np.sqrt(np.sum(w * e * e) / np.sum(w)))
    return rms, float(a.max()), _weighted_percentile(a, w, PERCENTILE)


def error_stats(t_s: np.ndarray, error: np.ndarray, window: tuple[float, float] | None = None,
                *, labels: tuple[str, ...] = ("x", "y", "z", "yaw"),
                mask: np.ndarray | None = None) -> dict:
    """RMS, max |e| and 95th percentile of |e| per column of ``error``, time-weighted.

    Args:
        t_s: (n,) sample times [s], sorted.
        error: (n, k) errors (or (n,) for k = 1), one column per label; NaN samples are left
            out of that column. Columns named yaw, roll or pitch are wrapped to (-pi, pi].
        window: score only ``start_s <= t <= end_s`` [s]; None: every sample.
        labels: the column names; with ``x`` and ``y`` a ``horizontal`` entry is added.
        mask: (n,) bool, further samples to score (e.g. airborne); None: all.

    Returns:
        ``{"rms": {label: value | None}, "max": {...}, "p95": {...}, "samples": N rows scored
        (any finite column), "samples_per_axis": {label: n}, "duration_s": their summed
        weight [s]}``; None where a column has no scored sample.
    """
    t = np.asarray(t_s, dtype=float)
    e = np.asarray(error, dtype=float).reshape(t.size, -1)
    if e.shape[1] != len(labels):
        raise ValueError(f"error has {e.shape[1]} columns for {len(labels)} labels")
    sel = np.ones(t.size, dtype=bool) if mask is None else np.asarray(mask, dtype=bool).copy()
    if window is not None:
        sel &= (t >= window[0]) & (t <= window[1])
    w = sample_weights(t)
    columns = {lab: (wrap_angle(e[:, j]) if lab in ANGULAR else e[:, j])
               for j, lab in enumerate(labels)}
    if "x" in columns and "y" in columns:
        columns["horizontal"] = np.hypot(columns["x"], columns["y"])
    out: dict = {"rms": {}, "max": {}, "p95": {}, "samples_per_axis": {}}
    scored = np.zeros(t.size, dtype=bool)
    for lab, col in columns.items():
        ok = sel & np.isfinite(col)
        scored |= ok
        s = _stats(col[ok], w[ok])
        out["rms"][lab], out["max"][lab], out["p95"][lab] = s if s else (None, None, None)
        out["samples_per_axis"][lab] = int(ok.sum())
    out["samples"] = int(scored.sum())
    out["duration_s"] = float(w[scored].sum()) if scored.any() else 0.0
    return out


# -- a whole flight --------------------------------------------------------------------------


def _scope(log: FlightLog, t: np.ndarray) -> np.ndarray | None:
    """The mask beside the window: airborne samples, unless a scoring window is recorded."""
    return None if log.scoring_window is not None else log.airborne_at(t)


def headline_series(log: FlightLog) -> tuple[np.ndarray, np.ndarray, str]:
    """(t, (n, 4) x, y, z [m] NED and yaw [rad] errors, where they come from)."""
    if log.tracking is not None:
        return log.tracking.t, log.tracking.value, "recorded tracking error"
    e = np.column_stack((log.position - log.position_setpoint,
                         wrap_angle(log.yaw - log.yaw_setpoint)))
    return log.t, e, f"estimate minus held setpoint ({log.setpoint_source or 'none'})"


def _track_stats(log: FlightLog, track: Track | None, values: bool = False) -> dict | None:
    """Stats of a track's error (or of its values, for thrust and torque)."""
    if track is None:
        return None
    series = track.value if values else track.error()
    if series is None:
        return None
    stats = error_stats(track.t, series, log.scoring_window, labels=track.labels,
                        mask=_scope(log, track.t))
    stats["units"] = dict(zip(track.labels, track.units))
    return stats


def _segment_entry(kind: str, seg: Segment, stats: dict) -> dict:
    entry = {"kind": kind, "name": seg.name, "start_s": seg.start_s, "end_s": seg.end_s,
             "samples": stats["samples"], "duration_s": stats["duration_s"],
             "rms": stats["rms"], "max": stats["max"], "p95": stats["p95"]}
    if seg.detail:
        entry["changed"] = dict(seg.detail)
    return entry


def segment_stats(log: FlightLog, t: np.ndarray, e: np.ndarray,
                  headline: dict | None = None) -> list[dict]:
    """Headline statistics per flight-mode segment and per parameter segment (``headline``:
    the whole flight's, reused for a segment that holds every scored sample)."""
    base = _scope(log, t)
    base = np.ones(t.size, dtype=bool) if base is None else base
    whole = base & in_scope(log, t)
    out = []
    for kind, segments in (("mode", log.modes), ("parameters", log.parameter_segments())):
        last = len(segments) - 1
        for i, seg in enumerate(segments):
            inside = (t >= seg.start_s) & ((t < seg.end_s) if i < last else (t <= seg.end_s))
            mask = base & inside
            if headline is not None and np.array_equal(mask & whole, whole):
                stats = headline
            else:
                stats = error_stats(t, e, log.scoring_window, mask=mask)
            out.append(_segment_entry(kind, seg, stats))
    return out


def _airborne_reason(log: FlightLog) -> str:
    if log.scoring_window is not None:
        return f"no samples in the scoring window {log.scoring_window}"
    why = log.unavailable.get("airborne", "")
    if not log.airborne_intervals:
        armed = log.metadata.get("armed")
        tail = "; never armed" if armed == "never" else ""
        return f"never airborne (landed for the whole log{tail})"
    return why or "no airborne samples"


def _axis_reason(log: FlightLog, axis: str, source: str) -> str:
    if source == "recorded tracking error":
        return f"no finite {axis} error in the scored samples"
    if "setpoint" in log.unavailable:
        return log.unavailable["setpoint"]
    kind = {"x": "position", "y": "position", "horizontal": "position", "z": "altitude",
            "yaw": "heading"}[axis]
    flown = sorted({m.name for m in log.modes if any(
        m.start_s <= t1 and t0 <= m.end_s for t0, t1 in log.airborne_intervals)})
    modes = f"; modes flown: {', '.join(flown)}" if flown else ""
    what = "the x/y setpoints are" if axis == "horizontal" else f"the {axis} setpoint is"
    return f"no {kind} setpoint: {what} NaN whenever airborne (no {kind} control{modes})"


def in_scope(log: FlightLog, t: np.ndarray) -> np.ndarray:
    """(n,) bool: the samples at times ``t`` that are scored, setpoints aside (the window if
    one is recorded, else the airborne samples)."""
    if log.scoring_window is None:
        return log.airborne_at(t)
    w0, w1 = log.scoring_window
    return (t >= w0) & (t <= w1)


def unavailable_reasons(log: FlightLog, t: np.ndarray, stats: dict,
                        source: str) -> dict[str, str]:
    """Why each headline entry that is None is None."""
    nothing = not np.any(in_scope(log, t))
    return {axis: _airborne_reason(log) if nothing else _axis_reason(log, axis, source)
            for axis in HEADLINE if stats["rms"].get(axis) is None}


def flight_metrics(log: FlightLog) -> dict:
    """Everything replay reports about one flight, JSON-ready (see docs/records.md)."""
    t, e, source = headline_series(log)
    stats = error_stats(t, e, log.scoring_window, mask=_scope(log, t))
    unavailable = {**{k: v for k, v in log.unavailable.items() if k not in HEADLINE},
                   **unavailable_reasons(log, t, stats, source)}
    attitude = _track_stats(log, log.attitude)
    rates = _track_stats(log, log.rates)
    thrust = _track_stats(log, log.thrust, values=True)
    torque = _track_stats(log, log.torque, values=True)
    actuation = None
    if thrust or torque:
        actuation = {"rms": {}, "units": {}}
        for name, track, part in (("thrust", log.thrust, thrust), ("torque", log.torque,
                                                                    torque)):
            if part:
                actuation["rms"].update(part["rms"])
                actuation["units"].update(part["units"])
                if None in part["rms"].values():
                    unavailable.setdefault(name, _airborne_reason(log) if not np.any(
                        in_scope(log, track.t)) else "no finite values in the scored samples")
    return {
        "file": str(log.source), "kind": log.kind, "source": source,
        "window": list(log.scoring_window) if log.scoring_window else None,
        "rms": stats["rms"], "max": stats["max"], "p95": stats["p95"],
        "samples": stats["samples"], "duration_s": stats["duration_s"],
        "samples_per_axis": stats["samples_per_axis"],
        "attitude": attitude, "rates": rates, "actuation": actuation,
        "segments": segment_stats(log, t, e, stats),
        "flight": {"duration_s": log.duration_s, "airborne_s": log.airborne_s,
                   "modes": [[m.start_s, m.end_s, m.name] for m in log.modes],
                   "parameter_changes": len(log.parameter_changes),
                   "events": len(log.events), "attachments": [a[0] for a in log.attachments],
                   "metadata": log.metadata},
        "unavailable": unavailable,
        "recovery": log.recovery.as_json() if log.recovery else None,
    }
