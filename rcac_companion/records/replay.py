"""Replay one recorded flight (MCAP recording or PX4 ULog): statistics, figures, Rerun.

Stages: read the file into a :class:`FlightLog` (:func:`read_flight_log`; formats told apart
by their first bytes), score it (:func:`metrics.flight_metrics`: RMS, max and 95th
percentile per axis and yaw, per flight-mode and parameter segment, attitude, rates, thrust
and torque where the log has them), write ``replay.json`` and the figures of
:mod:`replay_plots` into the output folder, and optionally send the flight to Rerun through
:func:`rcac_companion.records.live.log_recorded_flight`.

Every failure the user can act on (no such file, a folder, not a flight log, a cut file with
nothing recoverable) is a :class:`FlightLogError`, one line; a cut MCAP file is replayed from
what could be recovered, and the result says how much (``recovery``).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from rcac_companion.errors import RcacError
from rcac_companion.records.flight_log import FlightLog, hold
from rcac_companion.records.metrics import flight_metrics
from rcac_companion.records.read_log import read_flight_log


def flight_stem(path: Path) -> str:
    """A flight's name from its file: ``logs/x.mcap.partial`` -> ``x``."""
    name = Path(path).name.removesuffix(".partial")
    return Path(name).stem or name


def default_replay_dir(path: Path) -> Path:
    """``<logs>/replay-<stem>``."""
    from rcac_companion.paths import logs_dir

    return logs_dir() / f"replay-{flight_stem(path)}"


def check_output_folder(out: Path) -> None:
    """Fail before the work if ``out`` exists and is not a folder."""
    if out.exists() and not out.is_dir():
        raise RcacError(f"--out {out}: exists and is not a folder")


def replay(path: Path, out_dir: Path | None = None, *, plots: bool = True,
           rerun: str | None = None) -> dict:
    """Score one flight; write ``replay.json`` and figures into ``out_dir`` (default
    :func:`default_replay_dir`); returns the result (``flight_metrics`` plus ``plots``,
    ``out_dir`` and, with ``rerun``, what the live view reported)."""
    path = Path(path)
    out = Path(out_dir) if out_dir is not None else default_replay_dir(path)
    check_output_folder(out)
    log = read_flight_log(path)
    result = flight_metrics(log)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    if plots:
        from rcac_companion.records.replay_plots import write_replay_plots

        written = write_replay_plots(log, result, out)
    result["plots"] = [str(p) for p in written]
    result["out_dir"] = str(out)
    if rerun is not None:
        result["rerun"] = send_to_rerun(log, rerun)
    (out / "replay.json").write_text(json.dumps(result, indent=2, default=_json_default))
    return result


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serializable: {type(value).__name__}")


def send_to_rerun(log: FlightLog, spec: str) -> dict:
    """Send the flight to Rerun (``spec``: spawn, serve[:PORT], connect:URL, save:FILE.rrd)
    through the live view's :func:`log_recorded_flight`; returns what it reports."""
    try:
        from rcac_companion.records.live import log_recorded_flight
    except ImportError as exc:
        raise RcacError(f"--rerun: the Rerun view is not available ({exc}); install it with "
                        "pip install 'rcac-companion[rerun]'") from None
    if log.tracking is not None:
        error = hold(log.tracking.t, log.tracking.value, log.t)
    else:
        error = np.column_stack((log.position - log.position_setpoint,
                                 log.yaw - log.yaw_setpoint))
    from rcac_companion.records.attitude import wrap_angle

    try:
        return log_recorded_flight(
            spec, name=flight_stem(log.source), t_s=log.t, position_ned_m=log.position,
            setpoint_ned_m=log.position_setpoint, error_ned_m=error[:, :3],
            yaw_error_rad=wrap_angle(error[:, 3]),
            quaternion_wxyz=log.quaternion,
            attitude_t_s=log.attitude.t if log.attitude is not None else None,
            on_ready=lambda target: print(f"rerun: {target}", file=sys.stderr, flush=True))
    except RcacError:
        raise
    except (RuntimeError, OSError, ValueError) as exc:
        raise RcacError(f"--rerun {spec}: {exc}") from None
