"""Figures of a transfer comparison: the paper's two bar charts and time histories."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rcac_companion.transfer.validate import Comparison

COLORS = {"baseline": "tab:blue", "degraded": "tab:red", "learned_px4": "tab:green",
          "learned_ppi": "tab:purple"}


def write_validation_plots(cmp: Comparison, directory: Path) -> list[Path]:
    """Bar charts (position/yaw RMS; thrust/torque RMS) and time histories into ``directory``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    labels = list(cmp.runs)
    summaries = {label: cmp.summary(label) for label in labels}
    title = (f"{cmp.scenario.mission.name}, {cmp.scenario.vehicle.name}, {len(cmp.seeds)} seeds"
             f"{', velocity feed-forward' if cmp.scenario.feedforward else ''}")

    def save(fig, name):
        fig.tight_layout()
        path = directory / f"{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    for name, groups in (
        ("rms_position_yaw", (("x", "x [m]"), ("y", "y [m]"), ("z", "z [m]"),
                              ("yaw", "yaw [rad]"))),
        ("rms_thrust_torque", (("thrust", "thrust [N]"), ("tau_x", "tau_x [N m]"),
                               ("tau_y", "tau_y [N m]"), ("tau_z", "tau_z [N m]"))),
    ):
        fig, axes = plt.subplots(1, len(groups), figsize=(3 * len(groups), 3.4))
        for ax, (metric, label) in zip(axes, groups):
            for i, lab in enumerate(labels):
                s = summaries[lab]
                if s["stable"]:
                    ax.bar(i, s["rms"][metric], yerr=s["spread"][metric], color=COLORS.get(lab),
                           capsize=3)
                else:
                    ax.text(i, 0.0, "unstable", rotation=90, ha="center", va="bottom",
                            color=COLORS.get(lab))
            ax.set_xticks(range(len(labels)), labels, rotation=35, ha="right", fontsize=8)
            ax.set_title(f"RMS {label}", fontsize=9)
            ax.grid(axis="y", alpha=0.3)
        fig.suptitle(title, fontsize=10)
        save(fig, name)

    fig, ax = plt.subplots(figsize=(8, 3.5))
    for lab in labels:
        run = cmp.runs[lab][0]
        err = np.hypot(*(run.position[:, :2] - run.reference[:, :2]).T)
        ax.plot(run.t, err, lw=1.0, color=COLORS.get(lab),
                label=lab + ("" if run.stable else " (unstable)"))
    ax.axvline(cmp.scenario.settle_s, color="k", ls=":", lw=1)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("horizontal error [m]")
    ax.set_title(f"{title}: seed {cmp.seeds[0]}", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    save(fig, "horizontal_error")

    for lab in labels:
        fig, axes = plt.subplots(4, 1, sharex=True, figsize=(8, 7))
        for run in cmp.runs[lab]:
            e = run.position - run.reference
            for i, ax in enumerate(axes[:3]):
                ax.plot(run.t, e[:, i], lw=0.8, alpha=0.8)
            axes[3].plot(run.t, run.thrust, lw=0.8, alpha=0.8)
        for ax, label in zip(axes, ("x error [m]", "y error [m]", "z error [m]", "thrust [N]")):
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        axes[-1].set_xlabel("time [s]")
        axes[0].set_title(f"{lab}: {title}", fontsize=10)
        save(fig, f"history_{lab}")
    return written
