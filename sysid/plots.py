"""Plots of a fit: measured against simulated for each output, and the residuals.

One row per (log, output): the left panel overlays the measured samples and the
simulated response with the fit percent in the title, the right one shows the
residual (simulated minus measured). Uses matplotlib's Agg backend (no display).
"""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .result import FitResult  # noqa: E402

UNITS = {
    "X": "m", "Y": "m", "phi": "rad", "theta1": "rad", "theta2": "rad",
    "w1_tip": "m", "w2_tip": "m", "Fs": "N", "i1": "A", "i2": "A",
}


def fit_figure(result: FitResult):
    """The figure of a fit, not yet saved (tests inspect its labels and layout)."""
    rows = [
        (k, j, name)
        for k, data in enumerate(result.problem.experiments)
        for j, name in enumerate(data.outputs)
    ]
    # Constrained layout: tight_layout warns (and gives up) on a suptitle over many rows.
    fig, axes = plt.subplots(
        len(rows), 2, figsize=(11, 2.4 * len(rows) + 1.0), squeeze=False,
        gridspec_kw=dict(width_ratios=(3, 2)), layout="constrained",
    )
    for ax_row, (k, j, name) in zip(axes, rows):
        exp = result.experiments[k]
        data = result.problem.experiments[k]
        t = exp.log.t
        measured = exp.log.outputs[name]
        simulated = result.simulated[k][:, j]
        pct = result.fit_percent_per_log[k][name]
        unit = UNITS[name]
        # Tip deflections are tens of micrometres: plot them in um, not as 1e-5 m.
        if unit == "m" and np.nanmax(np.abs(measured)) < 1e-3:
            scale, unit = 1e6, "\u00b5m"
        elif unit == "m" and np.nanmax(np.abs(measured)) < 1.0:
            scale, unit = 1e3, "mm"
        else:
            scale = 1.0
        measured, simulated = measured * scale, simulated * scale
        ax, ax_r = ax_row
        ax.plot(t, measured, ".", ms=2, color="0.45", label="measured")
        ax.plot(t, simulated, "-", lw=1.2, color="C0", label="simulated")
        ax.set_title(f"{exp.log.name}: {name}, fit {pct:.1f} %", fontsize=9)
        ax.set_ylabel(f"{name} [{unit}]")
        mask = np.asarray(data.mask)[:, j]
        resid = np.where(mask, simulated - measured, np.nan)
        ax_r.plot(t, resid, "-", lw=0.8, color="C3")
        ax_r.axhline(0.0, color="0.3", lw=0.6)
        ax_r.set_title(f"residual (simulated - measured), rms {np.sqrt(np.nanmean(resid**2)):.3g} {unit}", fontsize=9)
        ax_r.set_ylabel(f"residual of {name} [{unit}]")
    for ax in axes.ravel():
        ax.set_xlabel("time t [s]")
    status = "converged" if result.converged else "NOT converged"
    fig.suptitle(f"fit of {', '.join(result.labels)}: {status}, cost {result.cost:.4g}", fontsize=10)
    # One legend for all rows, below them: inside a panel it covered the largest response.
    fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="outside lower center", ncol=2, fontsize=8)
    return fig


def plot_fit(result: FitResult, path: str | os.PathLike) -> None:
    """Write the figure to `path` (format from the extension), atomically."""
    fig = fit_figure(result)
    path = os.fspath(path)
    root, ext = os.path.splitext(path)
    tmp = f"{root}.tmp{os.getpid()}{ext}"
    try:
        fig.savefig(tmp, dpi=110)
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        if os.path.exists(tmp):
            os.remove(tmp)
