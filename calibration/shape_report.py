"""The shape model report (as the paper's figure 3): mean ± 1 SD per component, and variance bars."""
from __future__ import annotations

import os

import numpy as np

from lipcap.host.shape_model import LipShapeModel


def shape_report(model: LipShapeModel, path: str | os.PathLike) -> None:
    """Write a PNG: one panel per component (mean, mean − 1 SD, mean + 1 SD) and a bar chart."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = model.n_components
    fig, axes = plt.subplots(1, n + 1, figsize=(3.6 * (n + 1), 3.4), constrained_layout=True)
    mean = model.reconstruct(np.zeros(n))
    for i in range(n):
        ax = axes[i]
        for a, style, label in ((-1.0, "--", "mean − 1 SD"), (1.0, "-", "mean + 1 SD")):
            alpha = np.zeros(n)
            alpha[i] = a
            c = model.reconstruct(alpha)
            ax.plot(*np.vstack([c, c[:1]]).T, style, lw=1.6, label=label)
        ax.plot(*np.vstack([mean, mean[:1]]).T, color="0.55", lw=1.0, label="mean")
        ax.plot(*mean[0], "o", color="red", ms=3)
        ax.set_title(f"component {i + 1}: {100 * model.explained_variance_ratio[i]:.1f} %")
        ax.set_aspect("equal")
        ax.invert_yaxis()  # image rows grow downwards
        ax.set_xlabel("x (px)")
        if i == 0:
            ax.set_ylabel("y (px)")
            ax.legend(fontsize=7, loc="lower right")
    ratio = model.explained_variance_ratio[: max(n, min(10, model.explained_variance_ratio.size))]
    ax = axes[n]
    ax.bar(np.arange(1, ratio.size + 1), 100 * ratio, color=["C0"] * n + ["0.7"] * (ratio.size - n))
    ax.plot(np.arange(1, ratio.size + 1), 100 * np.cumsum(ratio), "k.-", lw=1, label="cumulative")
    ax.set_xlabel("component")
    ax.set_ylabel("explained variance (%)")
    ax.set_title(f"kept {n} (blue) of the fit's components")
    ax.legend(fontsize=7)
    fig.suptitle(f"lip shape model: {model.meta.get('n_frames', '?')} frames, N = {model.n_points} points")
    fig.savefig(path, dpi=90)
    plt.close(fig)
