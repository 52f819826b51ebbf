"""The experiments' CSV series and figures, written atomically (`twfbip_jax.files`)."""

from __future__ import annotations

import csv
import os
from fractions import Fraction
from pathlib import Path
from typing import Mapping

import numpy as np

from twfbip_jax.files import atomic_path, write_json, write_text

__all__ = ["atomic_path", "save_figure", "write_csv", "write_json", "write_text"]


def is_grid_column(name: str) -> bool:
    """Sample times and frequencies: `t_s`, `f_Hz`, or a prefixed `clamped_t_s`, `robot_f_Hz`."""
    return any(name == unit or name.endswith("_" + unit) for unit in ("t_s", "f_Hz"))


def on_grid(values: np.ndarray, rel: float = 1e-9) -> np.ndarray:
    """A regular grid from 0 rewritten from its formula, `k * end / (K - 1)`.

    Times built as `k * dt` carry binary noise (141 * 0.025 = 3.5250000000000004);
    `k * end / (K - 1)` in integers, with `end` read as the short decimal it prints
    as, is one correctly rounded division, so 3.525 is written as `3.525`. Values that
    are not such a grid (within `rel` of it) are returned unchanged; trailing NaN
    (padding) is kept.
    """
    values = np.asarray(values, dtype=float)
    finite = np.flatnonzero(np.isfinite(values))
    K = finite.size
    if K < 2 or finite[-1] != K - 1 or values[0] != 0.0:
        return values
    num, den = Fraction(f"{values[K - 1]:.12g}").as_integer_ratio()
    grid = np.array([(k * num) / (den * (K - 1)) for k in range(K)])
    if np.max(np.abs(grid - values[:K])) > rel * abs(values[K - 1]):
        return values
    out = values.copy()
    out[:K] = grid
    return out


def _cell(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "1" if v else "0"
    if isinstance(v, (int, np.integer)):  # counts (number of modes) as counts, not 1.0
        return str(int(v))
    v = float(v)
    # `+ 0.0` turns -0.0 (a product with a zero sample) into 0.0.
    return "" if not np.isfinite(v) else repr(v + 0.0)


def write_csv(path: str | os.PathLike, columns: Mapping[str, np.ndarray], *, pad: bool = False) -> Path:
    """Columns of equal length, header from the keys (put the unit in the name: `X_m`).

    NaN (samples after a fall) is written as an empty cell. With `pad`, shorter
    columns (a figure's markers beside its series) are filled with empty cells.
    Time and frequency columns (`is_grid_column`) are written from their grid formula.
    """
    names = list(columns)
    arrays = [np.atleast_1d(np.asarray(columns[n])) for n in names]
    if any(a.ndim != 1 for a in arrays):
        raise ValueError(f"{os.fspath(path)}: columns must be 1-D, got shapes {[a.shape for a in arrays]}")
    if pad:
        longest = max(a.shape[0] for a in arrays)
        arrays = [np.concatenate([a.astype(float), np.full(longest - a.shape[0], np.nan)]) if a.shape[0] < longest
                  else a for a in arrays]
    lengths = {a.shape[0] for a in arrays}
    if len(lengths) != 1:
        raise ValueError(f"{os.fspath(path)}: columns must be of one length, got shapes {[a.shape for a in arrays]}")
    arrays = [on_grid(a) if is_grid_column(n) else a for n, a in zip(names, arrays)]

    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh)
            writer.writerow(names)
            for row in zip(*arrays):
                writer.writerow([_cell(v) for v in row])
    return Path(path)


def save_figure(fig, path: str | os.PathLike, data: Mapping[str, np.ndarray] | None = None, dpi: int = 150) -> Path:
    """`fig.savefig` through a temporary file, then close the figure.

    `data`: the numbers the figure plots, in its units (`t_s`, `phi_mrad`), written
    beside it as a CSV of the same stem (`fig10_heading.csv`), so that a program can
    check what a reader sees. Markers (a fall time, peaks) are short columns, padded.
    """
    import matplotlib.pyplot as plt

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format=Path(path).suffix.lstrip(".") or "png")
    plt.close(fig)
    if data is not None:
        write_csv(Path(path).with_suffix(".csv"), data, pad=True)
    return Path(path)
