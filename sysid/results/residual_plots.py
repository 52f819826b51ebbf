"""The figure of a residual analysis, as MATLAB's `resid` draws it.

One row per (log, output): the residual's autocorrelation at lags 0..M, then its
cross-correlation with each input at lags -M..M, as stems with the 99 % band shaded;
each panel's title gives the joint statistic against its threshold. The figure's
title is the analysis' one-line verdict.
"""

from __future__ import annotations

import os
import textwrap

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from sysid.results.plots import save_figure  # noqa: E402
from sysid.results.residual_analysis import CONFIDENCE, CorrelationTest, ResidualAnalysis  # noqa: E402


def _panel(ax, test: CorrelationTest, title: str, verdict: str) -> None:
    ax.axhspan(-test.band, test.band, color="C0", alpha=0.15, lw=0, label=f"{100 * CONFIDENCE:g} % band")
    ax.vlines(test.lags, 0.0, test.values, color="C3" if not test.passed else "0.2", lw=1.2)
    ax.plot(test.lags, test.values, "o", ms=2.5, color="C3" if not test.passed else "0.2")
    ax.axhline(0.0, color="0.3", lw=0.6)
    word = verdict if test.passed else f"NOT {verdict}"
    ax.set_title(f"{title}: {word} (statistic {test.statistic:.3g} vs {test.threshold:.3g})", fontsize=8)
    ax.set_xlabel("lag [samples]")
    ax.set_ylabel("correlation [-]")


def residual_figure(analysis: ResidualAnalysis):
    """The figure, not yet saved."""
    n_inputs = max((len(o.cross) for o in analysis.outputs), default=0)
    rows = len(analysis.outputs)
    fig, axes = plt.subplots(rows, 1 + n_inputs, figsize=(4.2 * (1 + n_inputs), 2.4 * rows + 1.2),
                             squeeze=False, layout="constrained")
    for ax_row, o in zip(axes, analysis.outputs):
        _panel(ax_row[0], o.autocorrelation, f"{o.log}: {o.output}, autocorrelation", "white")
        for ax, (name, test) in zip(ax_row[1:], o.cross.items()):
            _panel(ax, test, f"{o.output} x input {name}", "independent")
        for ax in ax_row[1 + len(o.cross):]:
            ax.set_axis_off()
    fig.suptitle("\n".join(textwrap.wrap(analysis.summary, 150)), fontsize=9)
    return fig


def plot_residuals(analysis: ResidualAnalysis, path: str | os.PathLike) -> None:
    """Write the figure to `path` (format from the extension), atomically."""
    save_figure(residual_figure(analysis), path)
