"""Plots of a fit or a comparison: measured against simulated for each output, and the residuals.

One row per (log, output): the left panel overlays the measured samples and the
simulated response with the fit percent in the title, the right one shows the
residual (simulated minus measured). A fit with a robust loss marks the samples it
treated as outliers (`sysid.problem.robust`) with red crosses. Units come from `twfbip_jax.structure.outputs`. Uses
matplotlib's Agg backend (no display).
"""

from __future__ import annotations

import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from twfbip_jax.structure.outputs import unit as output_unit  # noqa: E402

from sysid.results.result import FitResult  # noqa: E402

def _display_scale(name: str, measured) -> tuple[float, str]:
    """Scale and unit a panel shows: tip deflections are tens of micrometres, not 1e-5 m."""
    unit = output_unit(name)
    peak = np.nanmax(np.abs(measured))
    if unit == "m" and peak < 1e-3:
        return 1e6, "\u00b5m"
    if unit == "m" and peak < 1.0:
        return 1e3, "mm"
    return 1.0, unit


def response_figure(rows, title: str, marks=None):
    """Measured vs simulated, one row per `(log_name, name, t, measured, simulated, mask, percent)`.

    The left panel overlays the measured samples and the simulated response with the
    fit percent in its title; the right one shows the residual where `mask` is set.
    `marks`: per row, the sample indices to mark as outliers (or None).
    """
    marks = [None] * len(rows) if marks is None else marks
    # Constrained layout: tight_layout warns (and gives up) on a suptitle over many rows.
    fig, axes = plt.subplots(
        len(rows), 2, figsize=(11, 2.4 * len(rows) + 1.0), squeeze=False,
        gridspec_kw=dict(width_ratios=(3, 2)), layout="constrained",
    )
    for ax_row, (log_name, name, t, measured, simulated, mask, pct), marked in zip(axes, rows, marks):
        scale, unit = _display_scale(name, measured)
        measured, simulated = measured * scale, simulated * scale
        ax, ax_r = ax_row
        ax.plot(t, measured, ".", ms=2, color="0.45", label="measured")
        ax.plot(t, simulated, "-", lw=1.2, color="C0", label="simulated")
        ax.set_title(f"{log_name}: {name}, fit {pct:.1f} %", fontsize=9)
        ax.set_ylabel(f"{name} [{unit}]")
        resid = np.where(mask, simulated - measured, np.nan)
        ax_r.plot(t, resid, "-", lw=0.8, color="C3")
        ax_r.axhline(0.0, color="0.3", lw=0.6)
        ax_r.set_title(f"residual (simulated - measured), rms {np.sqrt(np.nanmean(resid**2)):.3g} {unit}", fontsize=9)
        ax_r.set_ylabel(f"residual of {name} [{unit}]")
        if marked is not None and len(marked):
            ax.plot(t[marked], measured[marked], "x", ms=5, color="C3", label="outlier (down-weighted)")
            ax_r.plot(t[marked], resid[marked], "x", ms=5, color="C3")
    for ax in axes.ravel():
        ax.set_xlabel("time t [s]")
    fig.suptitle(title, fontsize=10)
    # One legend for all rows, below them: inside a panel it covered the largest response.
    handles = {}
    for ax in axes[:, 0]:
        handles.update(zip(*reversed(ax.get_legend_handles_labels())))
    fig.legend(list(handles.values()), list(handles), loc="outside lower center", ncol=len(handles), fontsize=8)
    return fig


def fit_figure(result: FitResult):
    """The figure of a fit, not yet saved (tests inspect its labels and layout)."""
    rows, marks = [], []
    robust = result.extra.get("robust")
    for k, data in enumerate(result.problem.experiments):
        exp = result.experiments[k]
        mask = np.asarray(data.mask)
        for j, name in enumerate(data.outputs):
            rows.append((exp.log.name, name, exp.log.t, exp.log.outputs[name], result.simulated[k][:, j], mask[:, j],
                         result.fit_percent_per_log[k][name]))
            times = robust["logs"][k][name]["outlier_times"] if robust else []
            marks.append(np.flatnonzero(np.isin(exp.log.t, times)))
    status = "converged" if result.converged else "NOT converged"
    return response_figure(rows, f"fit of {', '.join(result.labels)}: {status}, cost {result.cost:.4g}", marks)


def save_figure(fig, path: str | os.PathLike) -> None:
    """Write a figure to `path` (format from the extension), atomically, and close it."""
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


def plot_fit(result: FitResult, path: str | os.PathLike) -> None:
    """Write the figure of a fit to `path` (format from the extension), atomically."""
    save_figure(fit_figure(result), path)
