"""Value and rate of a noisy logged signal at one sample: local quadratic, window from the noise.

Multiple shooting starts every segment from the data (docs/shooting.md), so it needs
each measured coordinate's rate at the segment's first sample. A local quadratic
least-squares fit gives it, but its window decides everything: too short and the
noise dominates (the rate of a quadratic through `K` samples `dt` apart carries noise
of order `sigma / (K^1.5 dt)`, one-sided at a log's first sample worse still), too
long and the curvature of the signal biases it. With a fixed 5 ms window a 1 kHz
balancing log with 1.5 % noise started its first segment at 0.46 m/s where the robot
was at rest, and the fit stalled (BENCHMARKS.md).

So the half-width is chosen per signal and per sample by the intersection of confidence
intervals (Goldenshluger and Nemirovski's ICI rule, a Lepski method): each candidate
window's rate has a standard error that follows from the noise sigma and its design
matrix; windows are widened while their intervals keep a common point. A plug-in
rule (bias from a cubic over a wide window) was tried first and failed on a 40 Hz
beam mode, whose curvature a wide cubic does not see (tests/test_smoothing.py).
"""

from __future__ import annotations

import numpy as np
from jaxtyping import Float

# Candidate half-widths [s]; at least 2 samples each, at most `MAX_HALF_WIDTH_S`.
HALF_WIDTHS_S = (0.002, 0.003, 0.005, 0.008, 0.012, 0.02, 0.03, 0.05, 0.08)
MAX_HALF_WIDTH_S = 0.08
ICI_SIGMAS = 3.0  # half-width of each window's rate interval, in standard errors


def _window(t, y, i, half):
    lo, hi = max(0, i - half), min(t.size, i + half + 1)
    tt, yy = t[lo:hi] - t[i], y[lo:hi]
    ok = np.isfinite(yy)
    return tt[ok], yy[ok]


def local_quadratic(t: Float[np.ndarray, " K"], y: Float[np.ndarray, " K"], i: int, half: int) -> tuple[float, float]:
    """Value and rate at sample `i` from a quadratic least-squares fit over `i +- half`
    samples (the finite ones; NaN when fewer than 3)."""
    tt, yy = _window(t, y, i, half)
    if tt.size < 3:
        return np.nan, np.nan
    c = np.polyfit(tt, yy, 2)
    return float(c[2]), float(c[1])


def _rate_and_stderr(t, y, i, half, sigma):
    tt, yy = _window(t, y, i, half)
    if tt.size < 4:
        return np.nan, np.inf
    X = np.stack([np.ones_like(tt), tt, tt**2], axis=1)
    coef, *_ = np.linalg.lstsq(X, yy, rcond=None)
    return float(coef[1]), float(sigma * np.sqrt(np.linalg.inv(X.T @ X)[1, 1]))


def choose_half_width(t: Float[np.ndarray, " K"], y: Float[np.ndarray, " K"], i: int, sigma: float) -> int:
    """The half-width [samples] of the local quadratic for the rate at `i`, by the
    intersection of confidence intervals: the widest window whose rate interval
    (`rate +- ICI_SIGMAS` standard errors from `sigma`) still overlaps those of all
    shorter windows. Where only noise separates the windows' estimates they all
    overlap and the widest wins; where the signal's curvature biases the longer
    ones, their estimates leave the short windows' intervals and are not taken."""
    dt = float(np.median(np.diff(t)))
    halves = sorted({max(2, int(round(h / dt))) for h in HALF_WIDTHS_S if h <= MAX_HALF_WIDTH_S})
    lo, hi, best = -np.inf, np.inf, halves[0]
    for h in halves:
        rate, se = _rate_and_stderr(t, y, i, h, sigma)
        if not np.isfinite(rate):
            continue
        lo, hi = max(lo, rate - ICI_SIGMAS * se), min(hi, rate + ICI_SIGMAS * se)
        if lo > hi:
            break
        best = h
    return best


def value_and_rate(t: Float[np.ndarray, " K"], y: Float[np.ndarray, " K"], i: int, sigma: float) -> tuple[float, float]:
    """Value and rate at sample `i`, the window chosen by `choose_half_width`."""
    return local_quadratic(t, y, i, choose_half_width(t, y, i, sigma))
