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
