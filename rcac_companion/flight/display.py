"""What a person sees during a flight: one live status line (phase, flight time, tracking
error) on a terminal, and the summary table at the end in the style of ``validate``'s."""

from __future__ import annotations

import time

from rich.console import Console
from rich.live import Live
from rich.text import Text

REFRESH_S = 0.25


class FlightDisplay:
    """A context manager; ``update(phase, t_s, error_m)`` may be called as often as wanted
    (it redraws at most four times a second). Silent when stderr is not a terminal."""

    def __init__(self, enabled: bool = True) -> None:
        self.console = Console(stderr=True)
        self.enabled = enabled and self.console.is_terminal
        self.live: Live | None = None
        self._last = 0.0

    def __enter__(self) -> FlightDisplay:
        if self.enabled:
            self.live = Live(Text(""), console=self.console, transient=True,
                             refresh_per_second=4)
            self.live.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        if self.live is not None:
            self.live.__exit__(*exc)
            self.live = None

    def update(self, phase: str, t_s: float, error_m: float | None) -> None:
        if self.live is None:
            return
        now = time.monotonic()
        if now - self._last < REFRESH_S:
            return
        self._last = now
        err = "" if error_m is None else f"   tracking error {100 * error_m:6.1f} cm"
        self.live.update(Text(f"{phase:<9} t = {t_s:6.1f} s{err}"))


def print_flight_summary(summary: dict, console: Console | None = None) -> None:
    """The flight's table: result, RMS per axis (cm, mrad) with max and p95, the speed factor
    achieved and the scored seconds affected (the WARNING line of a flight that fell behind
    its clock is said on stderr when it lands), where the recording and the backup went, what
    was restored."""
    from rich import box

    from rcac_companion.fitted_tables import FittedTable

    console = console or Console()
    result = summary.get("result")
    title = (f"fly {summary['mission']} ({summary['parameters']}) on {summary['vehicle']}: "
             f"{result}" + (f" - {summary['reason']}" if summary.get("reason") else ""))
    stats = summary.get("stats") or {}
    # the unit under each axis (a header "x [cm]" was read as rich markup and lost "[cm]");
    # FittedTable: a narrow console splits the table rather than cutting a number
    table = FittedTable(title=title, box=box.SIMPLE_HEAD, padding=(0, 0, 0, 1))
    table.add_column("", justify="left", key=True)
    axes = ("x", "y", "z", "horizontal", "yaw")
    for a in axes:
        table.add_column(f"{'xy' if a == 'horizontal' else a}\n{'mrad' if a == 'yaw' else 'cm'}")
    for key in ("rms", "max", "p95"):
        row = stats.get(key) or {}
        cells = []
        for a in axes:
            v = row.get(a)
            cells.append("-" if v is None else f"{v * (1e3 if a == 'yaw' else 100):.2f}")
        table.add_row(key, *cells)
    console.print(table)
    window = f"mission time {summary['settle_s']:g}-{summary['duration_s']:g} s"
    setpoints = ("position + velocity" if summary.get("feedforward") else "position-only")
    console.print(f"scored over {window}, {setpoints} setpoints; {summary.get('autopilot')}")
    for key, label in (("recording", "recording"), ("params_backup", "parameter backup")):
        if summary.get(key):
            console.print(f"{label}: {summary[key]}", soft_wrap=True)  # a path, whole
    timing = summary.get("timing") or {}
    if timing.get("achieved_speed_factor") is not None:
        console.print(f"speed factor x{timing['achieved_speed_factor']:.3g} achieved of "
                      f"x{timing['asked_speed_factor']:g} asked"
                      + (f"; {timing['affected_s']:.1f} of the {timing['scored_s']:g} scored "
                         "seconds affected" if timing.get("scored_s") else ""))
    if summary.get("left_changed"):
        console.print(f"[bold]left changed on the vehicle:[/bold] "
                      f"{', '.join(summary['left_changed'])}")
