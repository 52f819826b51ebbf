"""Shared figure conventions: one look for every figure of `reproduce`.

Beam 1 (right side) is always blue and solid, beam 2 (left side) orange and
dashed, so that two equal curves stay distinguishable; a fall is a grey
vertical band edge with its time written on it.
"""

from __future__ import annotations

import math
import re

import matplotlib

matplotlib.use("Agg")  # files only: no display is needed or wanted

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

BEAM_STYLE = (
    {"color": "tab:blue", "linestyle": "-", "label": "beam 1 (right)"},
    {"color": "tab:orange", "linestyle": "--", "label": "beam 2 (left)"},
)
FIG_SIZE = (7.5, 4.8)

plt.rcParams.update(
    {
        "font.size": 10,
        "axes.titlesize": 11,
        "axes.grid": True,
        "grid.alpha": 0.3,
        "legend.fontsize": 9,
        "figure.constrained_layout.use": True,
    }
)


def figure(nrows: int = 1, ncols: int = 1, *, height: float | None = None, width: float | None = None,
           sharex: bool = False):
    size = (width if width is not None else FIG_SIZE[0], height if height is not None else FIG_SIZE[1])
    fig, axes = plt.subplots(nrows, ncols, figsize=size, sharex=sharex, squeeze=False)
    return fig, axes


def beam_lines(ax, t, values, **extra) -> None:
    """Plot `values (K, 2)` against `t` as beam 1 and beam 2."""
    for j in range(2):
        style = dict(BEAM_STYLE[j])
        style.update(extra)
        ax.plot(t, values[:, j], linewidth=1.2, **style)


def mark_fall(ax, t_fall: float, *, label: bool = True, text: bool = True, text_y: float = 0.5) -> None:
    """A vertical line at the fall, shading the part after it, and its time on the plot."""
    if not math.isfinite(t_fall):
        return
    ax.axvline(t_fall, color="0.3", linewidth=1.0, linestyle=":", label=f"falls at t = {t_fall:.3f} s" if label else None)
    lo, hi = ax.get_xlim()
    if hi > t_fall:
        ax.axvspan(t_fall, hi, color="0.85", alpha=0.5, zorder=0)
        ax.set_xlim(lo, hi)
    if text:
        # Inside the shaded part after the fall, which holds no data, when it is wide
        # enough; else just left of the line.
        room = (hi - t_fall) > 0.06 * (hi - lo)
        ax.annotate(
            f"fall\n{t_fall:.3f} s", xy=(t_fall, text_y), xycoords=("data", "axes fraction"),
            xytext=(4 if room else -4, 0), textcoords="offset points", ha="left" if room else "right",
            va="center" if 0.2 < text_y < 0.8 else ("top" if text_y > 0.5 else "bottom"), fontsize=8, color="0.25",
        )


def finite_until(t: np.ndarray, valid: np.ndarray, *series: np.ndarray):
    """The samples before a fall (`valid`), so that lines end at the fall instead of at a NaN gap."""
    keep = np.asarray(valid, dtype=bool)
    return (np.asarray(t)[keep],) + tuple(np.asarray(s)[keep] for s in series)


def has_unit(label: str) -> bool:
    """A label names its unit in brackets or parentheses: `time t [s]`, `X (mm)`, `ratio [-]`."""
    # Parentheses only around a short word without spaces, so that "(log scale)" is no unit.
    return bool(re.search(r"\[[^\]]+\]|\([^()\s]{1,10}\)", label))


def label_problems(fig) -> list[str]:
    """Axes of `fig` without an x or y label with a unit (text-only panels skipped).

    A twin axis (same place, shared x) needs only its y label: the x label is its
    partner's.
    """
    problems = []
    visible = [ax for ax in fig.axes if ax.axison]
    for i, ax in enumerate(visible):
        name = ax.get_title() or f"axes {i}"
        twin = any(other is not ax and ax.get_shared_x_axes().joined(ax, other)
                   and other.get_position().bounds == ax.get_position().bounds for other in visible)
        labels = {"y": ax.get_ylabel()} if twin and not ax.get_xlabel() else {"x": ax.get_xlabel(), "y": ax.get_ylabel()}
        for axis, label in labels.items():
            if not label:
                problems.append(f"{name!r}: no {axis} label")
            elif not has_unit(label):
                problems.append(f"{name!r}: {axis} label {label!r} has no unit")
    return problems
