"""The experiments' CSV series and figures, written atomically (`twfbip_jax.files`)."""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import Mapping

import numpy as np

from twfbip_jax.files import atomic_path, write_json, write_text

__all__ = ["atomic_path", "save_figure", "write_csv", "write_json", "write_text"]


def write_csv(path: str | os.PathLike, columns: Mapping[str, np.ndarray]) -> Path:
    """Columns of equal length, header from the keys (put the unit in the name: `X_m`).

    NaN (samples after a fall) is written as an empty cell.
    """
    names = list(columns)
    arrays = [np.asarray(columns[n]) for n in names]
    lengths = {a.shape[0] for a in arrays}
    if len(lengths) != 1 or any(a.ndim != 1 for a in arrays):
        raise ValueError(f"{os.fspath(path)}: columns must be 1-D of one length, got shapes {[a.shape for a in arrays]}")

    def cell(v) -> str:
        if isinstance(v, (bool, np.bool_)):
            return "1" if v else "0"
        v = float(v)
        return "" if not np.isfinite(v) else repr(v)

    with atomic_path(path) as tmp:
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh)
            writer.writerow(names)
            for row in zip(*arrays):
                writer.writerow([cell(v) for v in row])
    return Path(path)


def save_figure(fig, path: str | os.PathLike, dpi: int = 150) -> Path:
    """`fig.savefig` through a temporary file, then close the figure."""
    import matplotlib.pyplot as plt

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format=Path(path).suffix.lstrip(".") or "png")
    plt.close(fig)
    return Path(path)
