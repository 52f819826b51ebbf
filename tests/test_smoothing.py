"""The start states' rates from noisy samples (`sysid.data.smoothing`), against analytic rates.

No simulation: signals with known derivatives, sampled at 1 kHz with noise, as the
balancing log of benchmarks/shooting.py is. The window chosen from the noise must beat the fixed
5 ms window it replaced where noise dominates (a slow coordinate, a log's first
sample), and must stay short where the signal's curvature does (a fast beam mode).
"""

from __future__ import annotations

import numpy as np

from sysid.data.smoothing import choose_half_width, local_quadratic, value_and_rate

T = np.arange(2001) / 1000.0
FIXED_5MS = 5  # samples: the window used before


def rate_errors(y_clean, rate, sigma, points, seeds=range(20)):
    """RMS rate error over noise seeds: the noise-chosen window and the fixed 5 ms one."""
    chosen, fixed = [], []
    for seed in seeds:
        y = y_clean + sigma * np.random.default_rng(seed).normal(size=T.size)
        for i in points:
            chosen.append(value_and_rate(T, y, i, sigma)[1] - rate[i])
            fixed.append(local_quadratic(T, y, i, FIXED_5MS)[1] - rate[i])
    return np.sqrt(np.mean(np.square(chosen))), np.sqrt(np.mean(np.square(fixed)))


def test_a_slow_noisy_coordinate_gets_a_wide_window():
    # A drifting position (0.3 m/s and a 1 Hz wobble) with 0.5 mm noise, the 6 s log's X.
    y = 0.3 * T + 0.02 * np.sin(2 * np.pi * T)
    rate = 0.3 + 0.02 * 2 * np.pi * np.cos(2 * np.pi * T)
    chosen, fixed = rate_errors(y, rate, 5e-4, points=[0, 500, 1000, 1500])
    assert chosen < 0.05 * fixed, (chosen, fixed)  # measured: 0.0042 against 0.27 m/s
    assert chosen < 0.02  # m/s, against a 0.3 m/s speed
    assert choose_half_width(T, y, 1000, 5e-4) >= 50


def test_a_fast_quiet_mode_keeps_a_short_window():
    # A 40 Hz beam mode, 1e-4 m amplitude, noise 1e-7 m: curvature, not noise, limits the window.
    w = 2 * np.pi * 40
    y = 1e-4 * np.sin(w * T)
    rate = 1e-4 * w * np.cos(w * T)
    chosen, fixed = rate_errors(y, rate, 1e-7, points=[0, 333, 1000, 1700], seeds=range(5))
    assert chosen <= 1.1 * fixed, (chosen, fixed)
    assert chosen < 0.1 * np.max(np.abs(rate))  # measured: 3.5 %; even 5 samples leave a few % of curvature bias
    assert choose_half_width(T, y, 1000, 1e-7) <= 8


def test_lost_samples_and_a_noise_free_log():
    y = 0.5 * T**2
    y_lost = y.copy()
    y_lost[995:1003] = np.nan
    value, rate = value_and_rate(T, y_lost, 1000, 1e-4)
    assert abs(value - 0.5) < 1e-4 and abs(rate - 1.0) < 1e-2
    # Noise free: any window is exact for a quadratic; the shortest is taken.
    assert choose_half_width(T, y, 1000, 0.0) == 2
    assert np.allclose(value_and_rate(T, y, 1000, 0.0), (0.5, 1.0), atol=1e-9)
