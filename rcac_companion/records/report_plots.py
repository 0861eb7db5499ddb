"""The report's two bar charts, in the style of the paper's comparison figures (and of
``validate``'s, rcac_companion/transfer/plots.py): RMS of each position error component
and yaw; RMS of thrust and each torque component. A flight without a value gets "n/a" where
its bar would be.

The colours of the validate labels are repeated here rather than imported: importing
validation_plots pulls in the target plant and numba (about a second), which replay and
report do not otherwise need.
"""

from __future__ import annotations

from pathlib import Path

COLORS = {"baseline": "tab:blue", "degraded": "tab:red", "learned_px4": "tab:green",
          "learned_ppi": "tab:purple", "learned": "tab:green"}
GROUPS = (
    ("rms_position_yaw", (("x", "x"), ("y", "y"), ("z", "z"), ("yaw", "yaw"))),
    ("rms_thrust_torque", (("thrust", "thrust"), ("tau_x", "tau_x"), ("tau_y", "tau_y"),
                           ("tau_z", "tau_z"))),
)


def _color(label: str, i: int) -> str:
    return COLORS.get(label, f"C{i % 10}")


def _unit(flights: dict, metric: str) -> str:
    units = {row["units"].get(metric) for row in flights.values() if row["rms"].get(metric)
             is not None}
    return units.pop() if len(units) == 1 else "mixed units, see report.json" if units else ""


def write_report_plots(flights: dict[str, dict], directory: Path) -> list[Path]:
    """Bar charts ``rms_position_yaw.png`` and ``rms_thrust_torque.png`` of the report's
    flights (label -> row of :func:`report.flight_row`) into ``directory``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    labels = list(flights)
    written = []
    for name, group in GROUPS:
        fig, axes = plt.subplots(1, len(group), figsize=(3 * len(group), 3.4))
        for ax, (metric, title) in zip(axes, group):
            for i, label in enumerate(labels):
                value = flights[label]["rms"].get(metric)
                if value is None:
                    ax.text(i, 0.0, "n/a", rotation=90, ha="center", va="bottom",
                            color=_color(label, i))
                else:
                    ax.bar(i, value, color=_color(label, i))
            ax.set_xticks(range(len(labels)), labels, rotation=35, ha="right", fontsize=8)
            unit = _unit(flights, metric)
            ax.set_title(f"RMS {title}" + (f" [{unit}]" if unit else ""), fontsize=9)
            ax.grid(axis="y", alpha=0.3)
        fig.suptitle(", ".join(labels), fontsize=10)
        fig.tight_layout()
        path = directory / f"{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written
