"""Helpers shared by the benchmark scripts: the machine line and steady timings."""

from __future__ import annotations

import os
import platform
import time

import jax
import numpy as np


def header(extra: str = "") -> str:
    """One line naming the machine, JAX, its devices and the current load."""
    return (f"# {platform.machine()}, {os.cpu_count()} cores, jax {jax.__version__}, {len(jax.devices())} "
            f"{jax.devices()[0].platform} device(s), load {os.getloadavg()[0]:.1f}{extra}")


def timed(fn, repeats: int = 3) -> tuple[float, float]:
    """(first call [s], best of `repeats` later calls [s]) of a function of no arguments."""
    t = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn())
        best = min(best, time.perf_counter() - t)
    return first, best


def z_score_table(rows: list[dict]) -> str:
    """A Markdown table of replicate fits' z-scores `(estimate - truth) / stderr`, one dict of
    `{label: z}` per replicate: per value the mean and spread (0 and 1 when the standard
    errors are right), how often the 95 % interval held the truth, and the largest |z|."""
    labels = list(rows[0])
    table = np.array([[row[k] for k in labels] for row in rows])
    lines = ["| value | mean z | spread of z | 95 % intervals holding the truth | largest abs z |", "|---|---|---|---|---|"]
    for label, col in zip(labels, table.T):
        lines.append(f"| `{label}` | {col.mean():+.2f} | {col.std(ddof=1):.2f} | {np.mean(np.abs(col) < 1.96):.0%} "
                     f"| {np.max(np.abs(col)):.2f} |")
    return "\n".join(lines)
