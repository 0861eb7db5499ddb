"""The paper's figure set for a learning run, as PNG files.

a) position vs reference, b) Euler angles vs their references, c) thrust magnitude,
d) torques, e) outer-loop gains over time, f) inner-loop gains over time, and a 3D
trajectory (north, east, altitude up). matplotlib is imported only here, with the Agg
backend, so nothing needs a display.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rcac_companion.gains import GAIN_NAMES, INNER_LOOPS, OUTER_LOOPS
from rcac_companion.learning.learn import Run

FIGURES = ("position", "euler", "thrust", "torque", "gains_outer", "gains_inner", "trajectory_3d")


def write_learning_plots(run: Run, directory: Path, title: str = "") -> list[Path]:
    """Write the figure set of ``run`` into ``directory``; returns the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    t = run.t
    written = []

    def save(fig, name):
        fig.suptitle(f"{title}: {name.replace('_', ' ')}" if title else name.replace("_", " "))
        fig.tight_layout()
        path = directory / f"{name}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)

    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(7, 6))
    for i, (ax, label) in enumerate(zip(axes, ("x north [m]", "y east [m]", "z down [m]"))):
        ax.plot(t, run.reference[:, i], "k--", lw=1, label="reference")
        ax.plot(t, run.position[:, i], lw=1.2, label="response")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    save(fig, "position")

    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(7, 6))
    for i, (ax, label) in enumerate(zip(axes, ("roll [deg]", "pitch [deg]", "yaw [deg]"))):
        ax.plot(t, np.degrees(run.euler_reference[:, i]), "k--", lw=1, label="desired")
        ax.plot(t, np.degrees(run.euler[:, i]), lw=1.2, label="response")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    save(fig, "euler")

    fig, ax = plt.subplots(figsize=(7, 3))
    ax.plot(t, run.thrust, lw=1.2)
    hover = run.loop.vehicle.hover_thrust_n
    ax.axhline(hover, color="k", ls=":", lw=1, label=f"m g = {hover:.2f} N")
    ax.set_ylabel("thrust |F| [N]")
    ax.set_xlabel("time [s]")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    save(fig, "thrust")

    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(7, 6))
    for i, (ax, label) in enumerate(zip(axes, ("tau_x [N m]", "tau_y [N m]", "tau_z [N m]"))):
        ax.plot(t, run.torque[:, i], lw=1.2)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    save(fig, "torque")

    theta = run.theta
    for name, loops, offset in (("gains_outer", OUTER_LOOPS, 0), ("gains_inner", INNER_LOOPS, 3)):
        fig, axes = plt.subplots(3, 1, sharex=True, figsize=(7, 6))
        for j, (ax, gain) in enumerate(zip(axes, GAIN_NAMES)):
            for i, loop in enumerate(loops):
                ax.plot(t, theta[:, offset + i, j], lw=1.2, label=loop)
            ax.set_ylabel(gain)
            ax.grid(alpha=0.3)
        axes[0].legend(loc="best", fontsize=8, ncol=3)
        axes[-1].set_xlabel("time [s]")
        save(fig, name)

    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    ax.plot(run.reference[:, 0], run.reference[:, 1], -run.reference[:, 2], "k--", lw=1,
            label="reference")
    ax.plot(run.position[:, 0], run.position[:, 1], -run.position[:, 2], lw=1.2, label="response")
    ax.set_xlabel("north [m]")
    ax.set_ylabel("east [m]")
    ax.set_zlabel("altitude [m]")
    ax.legend(loc="best", fontsize=8)
    save(fig, "trajectory_3d")
    return written
