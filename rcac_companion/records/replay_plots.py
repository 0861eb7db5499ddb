"""Figures of one replayed flight (PNG, matplotlib Agg, imported when called).

- ``tracking.png``: per axis (x, y, z [m] NED, yaw [rad]) the estimate and the held setpoint
  over time (left) and the error (right, scored samples in red); airborne time shaded, the
  scoring window marked;
- ``xy_track.png``: the track seen from above (east right, north up) with the setpoints;
- ``error_distribution.png``: histograms of |error| per axis with RMS and 95th percentile;
- ``attitude.png``: roll, pitch, yaw and their setpoints, when the log has them.

Time histories with more than :data:`MAX_POINTS` samples are drawn as their envelope (the
minimum and maximum of each run of k samples), the XY track from every k-th sample; the
statistics always use every sample. Layouts are fixed (no tight_layout) and PNGs are
written with fast compression: the figures are most of replay's time.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from rcac_companion.records.flight_log import FlightLog
from rcac_companion.records.metrics import headline_series, in_scope

MAX_POINTS = 4_000
AXES = (("x", "x (north) [m]"), ("y", "y (east) [m]"), ("z", "z (down) [m]"),
        ("yaw", "yaw [rad]"))


def _thin(n: int) -> slice:
    return slice(None, None, max(1, -(-n // MAX_POINTS)))


def _envelope(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) reduced to about MAX_POINTS points: per run of k samples its min and max (NaN
    where the whole run is NaN)."""
    k = -(-t.size // (MAX_POINTS // 2))
    if k <= 1:
        return t, y
    m = t.size // k
    runs = y[:m * k].reshape(m, k)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN runs stay NaN
        lo, hi = np.nanmin(runs, axis=1), np.nanmax(runs, axis=1)
    tt = t[:m * k].reshape(m, k)
    return (np.column_stack((tt[:, 0], tt[:, -1])).ravel(),
            np.column_stack((lo, hi)).ravel())


def _shade(ax, log: FlightLog) -> None:
    if not log.t.size:
        return
    first, last = float(log.t[0]), float(log.t[-1])
    for t0, t1 in log.airborne_intervals:
        ax.axvspan(max(t0, first), min(t1, last), color="tab:blue", alpha=0.06, lw=0)
    if log.scoring_window:
        for edge in log.scoring_window:
            ax.axvline(edge, color="k", ls=":", lw=0.8)


def _tracking(plt, log: FlightLog, title: str, source: str):
    fig, axes = plt.subplots(4, 2, sharex=True, figsize=(12, 8))
    fig.subplots_adjust(left=0.07, right=0.99, top=0.94, bottom=0.07, hspace=0.12, wspace=0.2)
    estimate = np.column_stack((log.position, log.yaw))
    setpoint = np.column_stack((log.position_setpoint, log.yaw_setpoint))
    t, e, _ = headline_series(log)
    scored = in_scope(log, t)
    for i, (name, label) in enumerate(AXES):
        left, right = axes[i]
        left.plot(*_envelope(log.t, estimate[:, i]), lw=0.9, label="estimate")
        left.plot(*_envelope(log.t, setpoint[:, i]), lw=0.9, ls="--", label="setpoint")
        left.set_ylabel(label)
        right.plot(*_envelope(t, e[:, i]), lw=0.6, color="0.7")
        right.plot(*_envelope(t, np.where(scored, e[:, i], np.nan)), lw=0.8, color="tab:red")
        right.set_ylabel(f"{name} error [{label.rsplit('[', 1)[1]}")
        for ax in (left, right):
            _shade(ax, log)
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8, loc="upper right")
    axes[0, 0].set_title(f"{title}: estimate vs setpoint (shaded: airborne)", fontsize=10)
    axes[0, 1].set_title(f"{source} (red: scored)", fontsize=10)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    return fig


def _track(plt, log: FlightLog, title: str):
    fig, ax = plt.subplots(figsize=(6, 6))
    fig.subplots_adjust(left=0.13, right=0.97, top=0.93, bottom=0.09)
    k = _thin(log.t.size)
    ax.plot(log.position[k, 1], log.position[k, 0], lw=0.9, label="estimate")
    ax.plot(log.position_setpoint[k, 1], log.position_setpoint[k, 0], lw=0.9, ls="--",
            label="setpoint")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"{title}: track from above", fontsize=10)
    return fig


def _distribution(plt, log: FlightLog, result: dict, title: str):
    t, e, _ = headline_series(log)
    scored = in_scope(log, t)
    fig, axes = plt.subplots(1, 4, figsize=(12, 3.2))
    fig.subplots_adjust(left=0.06, right=0.99, top=0.86, bottom=0.16, wspace=0.25)
    for i, (ax, (name, label)) in enumerate(zip(axes, AXES)):
        values = np.abs(e[scored, i])
        values = values[np.isfinite(values)]
        unit = label.rsplit("[", 1)[1].rstrip("]")
        if values.size:
            counts, edges = np.histogram(values, bins=50)
            ax.stairs(counts, edges, fill=True, color="tab:blue", alpha=0.8)  # one artist
            for key, style in (("rms", "-"), ("p95", "--")):
                value = result[key][name]
                if value is not None:
                    ax.axvline(value, color="k", ls=style, lw=1, label=f"{key} {value:.3g}")
            ax.legend(fontsize=7)
        else:
            ax.text(0.5, 0.5, "not available", ha="center", va="center",
                    transform=ax.transAxes)
        ax.set_xlabel(f"|{name} error| [{unit}]")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("samples")
    fig.suptitle(f"{title}: error distributions (scored samples)", fontsize=10)
    return fig


def _attitude(plt, log: FlightLog, title: str):
    att = log.attitude
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(9, 6))
    fig.subplots_adjust(left=0.09, right=0.98, top=0.94, bottom=0.08, hspace=0.1)
    for i, (ax, name) in enumerate(zip(axes, att.labels)):
        ax.plot(*_envelope(att.t, att.value[:, i]), lw=0.8, label="estimate")
        ax.plot(*_envelope(att.t, att.setpoint[:, i]), lw=0.8, ls="--", label="setpoint")
        _shade(ax, log)
        ax.set_ylabel(f"{name} [rad]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    axes[0].set_title(f"{title}: attitude", fontsize=10)
    axes[-1].set_xlabel("time [s]")
    return fig


_JOB: tuple | None = None  # (log, result, directory) for the forked figure workers


def _figure(name: str) -> Path:
    """Draw and save one figure of :data:`_JOB` (in this process or a forked worker)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    log, result, directory = _JOB
    title = log.source.name
    fig = {"tracking": lambda: _tracking(plt, log, title, result["source"]),
           "xy_track": lambda: _track(plt, log, title),
           "error_distribution": lambda: _distribution(plt, log, result, title),
           "attitude": lambda: _attitude(plt, log, title)}[name]()
    path = directory / f"{name}.png"
    fig.savefig(path, dpi=90, pil_kwargs={"compress_level": 1})
    plt.close(fig)
    return path


def write_replay_plots(log: FlightLog, result: dict, directory: Path) -> list[Path]:
    """Write the figures of one flight into ``directory``; returns their paths.

    Drawing is most of replay's time, so with two cores and no other thread running the
    figures are drawn by two forked workers (matplotlib is imported before the fork)."""
    import os
    import threading

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401 - imported once, before any fork

    global _JOB
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    names = ["tracking", "xy_track", "error_distribution"]
    if log.attitude is not None and log.attitude.setpoint is not None:
        names.append("attitude")
    _JOB = (log, result, directory)
    try:
        if (os.cpu_count() or 1) > 1 and hasattr(os, "fork") and threading.active_count() == 1:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("fork")) as pool:
                return list(pool.map(_figure, names))
        return [_figure(n) for n in names]
    finally:
        _JOB = None
