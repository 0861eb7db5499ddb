"""Figures of a search: convergence and the objective over 2-D slices of the space."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np


def write_tune_plots(result, space, directory: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    directory = Path(directory)
    written = []
    scores = np.array([r["score"] for r in result.results], dtype=float)
    finite = np.isfinite(scores)
    fig, ax = plt.subplots(figsize=(6, 3.5))
    best = np.minimum.accumulate(np.where(finite, scores, np.inf))
    ax.semilogy(np.arange(1, len(scores) + 1), np.where(np.isfinite(best), best, np.nan))
    ax.axhline(1.0, color="k", ls=":", lw=1)
    ax.set_xlabel("points evaluated")
    ax.set_ylabel("best score so far")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    written.append(directory / "convergence.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    dims = space.dimensions
    pairs = list(itertools.combinations(range(len(dims)), 2))
    if pairs:
        cols = min(3, len(pairs))
        rows = math.ceil(len(pairs) / cols)
        fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3.4 * rows), squeeze=False)
        vals = np.array([[r["values"][d.name] for d in dims] for r in result.results])
        color = np.log10(np.clip(np.where(finite, scores, np.nan), 1e-3, None))
        for ax, (i, j) in zip(axes.flat, pairs):
            ax.scatter(vals[~finite, i], vals[~finite, j], marker="x", c="0.6", s=12,
                       label="failed")
            sc = ax.scatter(vals[finite, i], vals[finite, j], c=color[finite], cmap="viridis_r",
                            s=14)
            for k, scale in ((i, ax.set_xscale), (j, ax.set_yscale)):
                scale("log" if dims[k].scale == "log" else "linear")
            ax.set_xlabel(dims[i].name)
            ax.set_ylabel(dims[j].name)
        for ax in list(axes.flat)[len(pairs):]:
            ax.axis("off")
        fig.colorbar(sc, ax=axes.ravel().tolist(), label="log10 score")
        written.append(directory / "slices.png")
        fig.savefig(written[-1], dpi=100)
        plt.close(fig)
    return written
