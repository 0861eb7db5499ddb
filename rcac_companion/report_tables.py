"""Terminal tables of results (rich; plain text when stdout is not a terminal)."""

from __future__ import annotations

from rich.console import Console
from rich.table import Table

from rcac_companion.controller import LOOPS
from rcac_companion.paper import PAPER_GAINS


def _fmt(v: float) -> str:
    return f"{v:.4g}"


def print_learning_summary(summary: dict, mission_name: str) -> None:
    """The 18 learned gains next to the paper's table, the final errors, and where files went."""
    console = Console()
    paper = PAPER_GAINS.get(mission_name)
    table = Table(title=f"learned gains, {mission_name} ({summary['duration_s']:g} s, "
                  f"hyperparameters {summary['hyperparameters']})")
    table.add_column("loop")
    for g in ("k_p1", "k_p2", "k_i"):
        table.add_column(g, justify="right")
    if paper:
        table.add_column(f"paper \\[k_p1, k_p2, k_i] ({mission_name})", justify="right")
    for loop in LOOPS:
        row = [loop, *(_fmt(v) for v in summary["gains"][loop])]
        if paper:
            row.append("\\[" + ", ".join(_fmt(v) for v in paper[loop]) + "]")
        table.add_row(*row)
    console.print(table)
    key = next(k for k in summary if k.startswith("rms_last_"))
    rms = summary[key]
    window = key.removeprefix("rms_last_")
    console.print(
        f"RMS error over the last {window}: x {rms['x'] * 100:.2f} cm, y {rms['y'] * 100:.2f} cm, "
        f"z {rms['z'] * 100:.2f} cm, yaw {rms['yaw']:.2g} rad"
    )
    console.print(f"compute {summary['compute_s']:.2f} s; gains written to {summary['gains_file']}")
    if summary["plots"]:
        console.print(f"{len(summary['plots'])} figures in {summary['plots'][0].rsplit('/', 1)[0]}")
