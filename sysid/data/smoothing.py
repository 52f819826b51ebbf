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

# Candidate half-widths [s]; at least 2 samples each.
HALF_WIDTHS_S = (0.002, 0.003, 0.005, 0.008, 0.012, 0.02, 0.03, 0.05, 0.08)
ICI_SIGMAS = 3.0  # half-width of each window's rate interval, in standard errors


def _fit(t, y, i, half, min_samples=3):
    """`(value, rate, rate standard error per unit noise sigma)` of the quadratic over
    `i +- half` samples (the finite ones); NaNs when fewer than `min_samples`."""
    lo, hi = max(0, i - half), min(t.size, i + half + 1)
    tt, yy = t[lo:hi] - t[i], y[lo:hi]
    ok = np.isfinite(yy)
    tt, yy = tt[ok], yy[ok]
    if tt.size < min_samples:
        return np.nan, np.nan, np.nan
    X = np.stack([np.ones_like(tt), tt, tt**2], axis=1)
    coef, *_ = np.linalg.lstsq(X, yy, rcond=None)
    return float(coef[0]), float(coef[1]), float(np.sqrt(np.linalg.inv(X.T @ X)[1, 1]))


def local_quadratic(t: Float[np.ndarray, " K"], y: Float[np.ndarray, " K"], i: int, half: int) -> tuple[float, float]:
    """Value and rate at sample `i` from a quadratic least-squares fit over `i +- half`
    samples (the finite ones; NaN when fewer than 3)."""
    value, rate, _ = _fit(t, y, i, half)
    return value, rate


def _ici(t, y, i, sigma):
    """`(half-width, value, rate)` of the widest window whose rate interval overlaps those of all shorter ones."""
    dt = float(np.median(np.diff(t)))
    halves = sorted({max(2, int(round(h / dt))) for h in HALF_WIDTHS_S})
    lo, hi = -np.inf, np.inf
    best = (halves[0], *_fit(t, y, i, halves[0])[:2])
    for h in halves:
        # A quadratic through three samples is an interpolation, not a fit: no window of it.
        value, rate, unit_se = _fit(t, y, i, h, min_samples=4)
        if not np.isfinite(rate):
            continue
        lo, hi = max(lo, rate - ICI_SIGMAS * sigma * unit_se), min(hi, rate + ICI_SIGMAS * sigma * unit_se)
        if lo > hi:
            break
        best = (h, value, rate)
    return best


def choose_half_width(t: Float[np.ndarray, " K"], y: Float[np.ndarray, " K"], i: int, sigma: float) -> int:
    """The half-width [samples] of the local quadratic for the rate at `i`, by the
    intersection of confidence intervals: the widest window whose rate interval
    (`rate +- ICI_SIGMAS` standard errors from `sigma`) still overlaps those of all
    shorter windows. Where only noise separates the windows' estimates they all
    overlap and the widest wins; where the signal's curvature biases the longer
    ones, their estimates leave the short windows' intervals and are not taken."""
    return _ici(t, y, i, sigma)[0]


def value_and_rate(t: Float[np.ndarray, " K"], y: Float[np.ndarray, " K"], i: int, sigma: float) -> tuple[float, float]:
    """Value and rate at sample `i`, from the window `choose_half_width` picks."""
    _, value, rate = _ici(t, y, i, sigma)
    return value, rate
