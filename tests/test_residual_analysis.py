"""The residual analysis' statistics (`sysid.results.residual_analysis`) on made-up residuals, without a simulation."""

from __future__ import annotations

import numpy as np
import pytest

from sysid.results.residual_analysis import (
    CONFIDENCE,
    MAX_LAG,
    Z,
    analyse_output,
    autocorrelation_test,
    cross_correlation_test,
)

N = 600
t = np.arange(N) / 1000.0
CHIRP = np.sin(2 * np.pi * (2 * t + 40 * t**2))  # smooth: neighbouring lags nearly equal


def test_band_and_thresholds_are_the_99_percent_ones():
    assert Z == pytest.approx(2.5758, abs=1e-4) and CONFIDENCE == 0.99
    a = autocorrelation_test(np.random.default_rng(0).normal(size=N))
    assert a.band == pytest.approx(Z / np.sqrt(N))
    assert a.threshold == pytest.approx(44.314, abs=1e-3)  # chi2(0.99, 25)
    assert a.values[0] == pytest.approx(1.0) and a.lags.tolist() == list(range(MAX_LAG + 1))


def test_white_noise_independent_of_a_smooth_input_passes_at_the_stated_rate():
    rng = np.random.default_rng(1)
    draws = 100
    white = sum(autocorrelation_test(e).passed for e in rng.normal(size=(draws, N)))
    independent, stats = 0, []
    for e in rng.normal(size=(draws, N)):
        c = cross_correlation_test(e, CHIRP)
        independent += c.passed
        stats.append(c.statistic / c.dof)
    print(f"white {white}/{draws}, independent {independent}/{draws}, mean S/dof {np.mean(stats):.3f}")
    assert white >= 95 and independent >= 95
    # S is chi-squared under independence even for a smooth input: mean near its dof.
    assert np.mean(stats) == pytest.approx(1.0, abs=0.1)


def test_coloured_residual_fails_whiteness():
    rng = np.random.default_rng(2)
    # A missed lightly damped mode: a decaying 43 Hz ringing in the residual.
    e = rng.normal(size=N) + 1.0 * np.sin(2 * np.pi * 43 * t)
    a = autocorrelation_test(e)
    assert not a.passed and a.outside > 5


def test_residual_driven_by_the_input_fails_independence():
    rng = np.random.default_rng(3)
    e = rng.normal(size=N) + 0.6 * np.roll(CHIRP, 4)
    result = analyse_output("log.csv", "w1_tip", e, {"V1": CHIRP, "V2": np.zeros(N)})
    assert set(result.cross) == {"V1"}  # a constant input carries no information
    assert not result.independent
    assert "correlates with input V1" in result.problems()[-1]


def test_missing_samples_are_left_out():
    rng = np.random.default_rng(4)
    e = rng.normal(size=N)
    e[::7] = np.nan
    result = analyse_output("log.csv", "w1_tip", e, {"V1": CHIRP})
    assert result.n_samples == N - len(range(0, N, 7))
    assert np.isfinite(result.autocorrelation.statistic) and np.isfinite(result.cross["V1"].statistic)
