"""Terminal tables of replay and report (rich; plain text when stdout is not a terminal).

Position errors in cm, angles in mrad, rates in mrad/s; thrust and torque in their own unit
(N and N m for our recordings, PX4's normalized [-1, 1] for ULog), as in
rcac_companion/cli/tables.py; each a :class:`~rcac_companion.fitted_tables.FittedTable`, split,
never cut, when the console is narrow.
"""

from __future__ import annotations

from rich import box
from rich.console import Console
from rich.markup import escape

from rcac_companion.fitted_tables import FittedTable

POSITION = ("x", "y", "z", "horizontal")
SCALE = {"m": (100.0, "cm"), "rad": (1e3, "mrad"), "rad/s": (1e3, "mrad/s")}


def _value(v: float | None, scale: float = 1.0, fmt: str = ".2f") -> str:
    return "—" if v is None else format(v * scale, fmt)


def _axis_unit(axis: str) -> str:
    return "m" if axis in POSITION else "rad"


def _stats_table(title: str, stats: dict, units: dict[str, str]) -> FittedTable:
    table = FittedTable(title=title, box=box.SIMPLE_HEAD, padding=(0, 0, 0, 1))
    table.add_column("axis", justify="left", key=True)
    for col in ("RMS", "max", "p95", "samples"):
        table.add_column(col)
    for axis in stats["rms"]:
        scale, unit = SCALE.get(units[axis], (1.0, units[axis]))
        fmt = ".2f" if units[axis] in SCALE else ".4g"
        table.add_row(escape(f"{axis} [{unit}]"), *(_value(stats[k][axis], scale, fmt)
                                                    for k in ("rms", "max", "p95")),
                      str(stats.get("samples_per_axis", {}).get(axis, "")))
    return table


def print_replay(result: dict, out_dir, n_plots: int, console: Console | None = None) -> None:
    """The statistics of one replayed flight, its segments, and what is unavailable."""
    console = console or Console()
    window = result["window"]
    scope = (f"window {window[0]:g}-{window[1]:g} s" if window
             else "airborne, finite setpoint")
    console.print(f"[bold]{result['file']}[/bold] ({result['kind']}): {result['source']}; "
                  f"{result['samples']} samples, {result['duration_s']:.1f} s scored ({scope})")
    units = {axis: _axis_unit(axis) for axis in result["rms"]}
    console.print(_stats_table("position and yaw error", result, units))
    for key, title in (("attitude", "attitude error"), ("rates", "body-rate error")):
        if result[key] is not None:
            console.print(_stats_table(title, result[key], result[key]["units"]))
    act = result["actuation"]
    if act is not None:
        parts = [f"{k} {_value(v, 1.0, '.4g')} {act['units'][k]}" for k, v in act["rms"].items()]
        console.print("RMS " + ", ".join(parts))
    segments = [s for s in result["segments"] if s["samples"]]
    modes = [s for s in segments if s["kind"] == "mode"]
    if modes:
        console.print(_segment_table("per flight mode (RMS; position cm, yaw mrad)", "mode",
                                     modes))
    sets = [s for s in segments if s["kind"] != "mode"]
    if sets:
        table = _segment_table("per parameter set (RMS; position cm, yaw mrad; changed: how "
                               "many parameters it set)", "parameters", sets)
        console.print(table)
    for key, reason in result["unavailable"].items():
        console.print(f"[dim]unavailable {key}: {reason}[/dim]")
    if result["recovery"] is not None:
        console.print(f"recovery: {result['recovery']['note']}")
    console.print(f"replay.json and {n_plots} figures in {out_dir}")


def _segment_table(title: str, name: str, segments: list[dict]) -> FittedTable:
    """Per-segment RMS; a parameter set's row names how many parameters it changed."""
    table = FittedTable(title=title, box=box.SIMPLE_HEAD, padding=(0, 0, 0, 1))
    table.add_column(name, justify="left", key=True)
    sets = any(s["kind"] != "mode" for s in segments)
    heads = (*(("changed",) if sets else ()), "from\ns", "to\ns", "samples",
             "x\ncm", "y\ncm", "z\ncm", "xy\ncm", "yaw\nmrad")
    for head in heads:
        table.add_column(head)
    for s in segments:
        changed = (str(len(s.get("changed", {}))),) if sets else ()
        table.add_row(escape(_segment_name(s)), *changed, f"{s['start_s']:.1f}",
                      f"{s['end_s']:.1f}", str(s["samples"]),
                      *(_value(s["rms"][a], 100.0) for a in POSITION),
                      _value(s["rms"]["yaw"], 1e3))
    return table


def _segment_name(segment: dict) -> str:
    """A mode's name, or a parameter set's without the word the table's title says:
    "initial", "#1", ..."""
    if segment["kind"] == "mode":
        return segment["name"]
    return segment["name"].removesuffix(" parameters").removeprefix("parameters ")


def print_report(doc: dict, out_dir, n_plots: int, console: Console | None = None) -> None:
    """Flights side by side: RMS per axis and yaw; thrust and torque when a flight has them
    (in the flight's unit: N and N m for ours, normalized for PX4 setpoints)."""
    console = console or Console()
    flights = doc["flights"]
    actuation = ("thrust", "tau_x", "tau_y", "tau_z")
    shown = [a for a in actuation if any(r["rms"].get(a) is not None for r in flights.values())]
    title = "RMS per flight (position cm, yaw mrad" + ("; thrust and torque in the flight's "
                                                      "unit)" if shown else ")")
    table = FittedTable(title=title, box=box.SIMPLE_HEAD, padding=(0, 0, 0, 1))
    table.add_column("flight", justify="left", key=True)
    for col in ("x", "y", "z", "horizontal", "yaw"):
        head = {"horizontal": "xy"}.get(col, col) + ("\nmrad" if col == "yaw" else "\ncm")
        table.add_column(head, group="error")
    for col in shown:
        table.add_column({"thrust": "T"}.get(col, col), group="actuation")
    if shown:
        table.add_column("unit\nT / tau", justify="left", group="actuation")
    for label, row in flights.items():
        rms = row["rms"]
        cells = [_value(rms.get(a), 100.0) for a in POSITION] + [_value(rms.get("yaw"), 1e3)]
        cells += [_value(rms.get(a), 1.0, ".3g") for a in shown]
        if shown:
            cells.append(_actuation_units(row["units"]))
        table.add_row(escape(label), *cells)
    console.print(table)
    for label, row in flights.items():
        reasons: dict[str, list[str]] = {}
        for key, reason in row["unavailable"].items():
            if key in ("x", "y", "z", "horizontal", "yaw", *actuation):
                reasons.setdefault(reason, []).append(key)
        for reason, keys in reasons.items():
            console.print(f"[dim]{label}: {', '.join(keys)} unavailable: {reason}[/dim]")
        if row.get("recovery_note"):
            console.print(f"{label}: {row['recovery_note']}")
    console.print(f"report.json and {n_plots} figures in {out_dir}")


def _actuation_units(units: dict[str, str]) -> str:
    """A flight's thrust and torque units, once when they are the same ("normalized")."""
    thrust, torque = units.get("thrust"), units.get("tau_x")
    if thrust is None and torque is None:
        return "—"
    return thrust if thrust == torque else f"{thrust or '—'} / {torque or '—'}"
