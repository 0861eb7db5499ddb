"""Flights side by side (e.g. baseline, degraded, learned), from MCAP recordings or PX4 ULogs.

Each file is read and scored as replay scores it (:func:`metrics.flight_metrics`); the report
keeps, per flight, the RMS of each position error component, the horizontal error and yaw,
and the RMS of thrust and each torque component where the log has them, with units (N and
N m for our recordings, PX4's normalized setpoints for ULog) and the reason for every value
it cannot give. It writes ``report.json`` and the two bar charts of :mod:`report_plots` in
the style of the paper's comparison figures.
"""

from __future__ import annotations

import json
from pathlib import Path

from rcac_companion.errors import RcacError
from rcac_companion.records.metrics import flight_metrics
from rcac_companion.records.read_log import read_flight_log
from rcac_companion.records.replay import check_output_folder, flight_stem

METRICS = ("x", "y", "z", "horizontal", "yaw", "thrust", "tau_x", "tau_y", "tau_z")
POSITION_UNITS = {"x": "m", "y": "m", "z": "m", "horizontal": "m", "yaw": "rad"}


def flight_labels(paths: list[Path], labels: str | None) -> list[str]:
    """One label per file: ``labels`` split at commas, else the file stems (made unique)."""
    if labels is not None:
        names = [s.strip() for s in labels.split(",")]
        if len(names) != len(paths) or not all(names):
            raise RcacError(f"--labels: give {len(paths)} non-empty names separated by "
                                 f"commas, one per file (got {labels!r})")
        if len(set(names)) != len(names):
            raise RcacError(f"--labels: names must differ (got {labels!r})")
        return names
    out: list[str] = []
    for p in paths:
        stem, name, i = flight_stem(p), flight_stem(p), 2
        while name in out:
            name, i = f"{stem}-{i}", i + 1
        out.append(name)
    return out


def flight_row(metrics: dict) -> dict:
    """The report's entry of one flight from its replay metrics."""
    rms = dict(metrics["rms"])
    units = dict(POSITION_UNITS)
    act = metrics["actuation"]
    if act is not None:
        rms.update(act["rms"])
        units.update(act["units"])
    unavailable = {}
    for key in METRICS:
        if rms.get(key) is None:
            part = "thrust" if key == "thrust" else "torque" if key.startswith("tau") else key
            reason = metrics["unavailable"].get(key) or metrics["unavailable"].get(part)
            unavailable[key] = reason or "no scored samples"
    rms = {k: rms.get(k) for k in METRICS}
    recovery = metrics["recovery"]
    return {"file": metrics["file"], "kind": metrics["kind"], "source": metrics["source"],
            "window": metrics["window"], "samples": metrics["samples"],
            "duration_s": metrics["duration_s"], "rms": rms, "units": units,
            "unavailable": unavailable,
            "recovery_note": recovery["note"] if recovery and not recovery["complete"] else None}


def default_report_dir() -> Path:
    from rcac_companion.paths import logs_dir

    return logs_dir() / "report"


def report(paths: list[Path], labels: str | None = None, out_dir: Path | None = None, *,
           plots: bool = True) -> dict:
    """Score every flight, write ``report.json`` and the bar charts into ``out_dir`` (default
    ``<logs>/report``); returns ``{"flights": {label: row}, "plots": [...], "out_dir"}``."""
    paths = [Path(p) for p in paths]
    names = flight_labels(paths, labels)
    out = Path(out_dir) if out_dir is not None else default_report_dir()
    check_output_folder(out)
    flights = {name: flight_row(flight_metrics(read_flight_log(p)))
               for name, p in zip(names, paths)}
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    if plots:
        from rcac_companion.records.report_plots import write_report_plots

        written = write_report_plots(flights, out)
    doc = {"flights": flights, "plots": [str(p) for p in written], "out_dir": str(out)}
    (out / "report.json").write_text(json.dumps(doc, indent=2))
    return doc
