"""Figures of an identification (PNG, matplotlib Agg, imported when called): per log, the
measured body rates against the model's (simulated block by block from the measured rate at
each block's start, as the fit quality VAF is scored) per axis, and the measured specific
force along body z against the thrust model's, over the excitation."""

from __future__ import annotations

from pathlib import Path

from rcac_companion.identification.fits import AXES


def _thin(n: int, most: int = 20000) -> slice:
    return slice(None, None, max(1, n // most))


def write_identification_plots(result, directory: Path) -> list[Path]:
    """Write ``rates-<log>.png`` and ``thrust-<log>.png`` for every log of ``result`` (an
    :class:`~.identify.IdentificationResult`) into ``directory``; returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    out = []
    for k, lf in enumerate(result.logs):
        stem = f"{k}-{Path(lf.data.source).name.split('.')[0]}"
        r = lf.rotation
        if r is not None:
            tr = r.trace
            sl = _thin(tr["t"].size)
            fig, axes = plt.subplots(3, 1, figsize=(11, 8), sharex=True)
            for a, name in enumerate(AXES):
                fit = r.axes[name]
                ax = axes[a]
                ax.plot(tr["t"][sl], tr["measured"][sl, a], ".", ms=1.5, label="measured")
                ax.plot(tr["t"][sl], tr["modelled"][sl, a], ".", ms=1.5, label="model")
                status = "identified" if fit.identified else "not identified"
                ax.set_ylabel(f"{name} rate [rad/s]")
                ax.set_title(f"{name}: b {fit.effectiveness.value:.4g} rad/s^2/unit, d "
                             f"{fit.damping.value:.3g} 1/s, VAF {fit.vaf:.3f} ({status})",
                             fontsize=9)
            axes[0].legend(loc="upper right", markerscale=6)
            axes[-1].set_xlabel("log time [s] (excitation windows, 2-s blocks)")
            fig.suptitle(f"{Path(lf.data.source).name}: body rates, measured and modelled "
                         f"(T {r.time_constant.value * 1e3:.1f} ms, delay "
                         f"{lf.command_delay_s * 1e3:.1f} ms)", fontsize=10)
            path = directory / f"rates-{stem}.png"
            fig.savefig(path, dpi=80)
            plt.close(fig)
            out.append(path)
        t = lf.thrust
        if t is not None and t.trace:
            tr = t.trace
            sl = _thin(tr["t"].size)
            fig, ax = plt.subplots(figsize=(11, 4))
            ax.plot(tr["t"][sl], tr["measured"][sl], ".", ms=1.5, label="measured -a_z")
            ax.plot(tr["t"][sl], tr["modelled"][sl], ".", ms=1.5, label="thrust model")
            ax.set_xlabel("log time [s]")
            ax.set_ylabel("specific force -a_z [m/s^2]")
            ax.set_title(f"{Path(lf.data.source).name}: vertical, F_max/m "
                         f"{t.thrust_over_mass.value:.3f} m/s^2 per rotor, R2 {t.r2:.2f}",
                         fontsize=9)
            ax.legend(loc="upper right", markerscale=6)
            path = directory / f"thrust-{stem}.png"
            fig.savefig(path, dpi=80)
            plt.close(fig)
            out.append(path)
    return out
