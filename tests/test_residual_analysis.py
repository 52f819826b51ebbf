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


def test_a_residual_at_the_quantisation_floor_is_not_counted_and_missed_dynamics_are():
    """An undithered ADC (step q, noise of q / 20) on a slow signal: the residual of the right
    model is the rounding error, coloured, at the floor q / sqrt(12): tested, not counted. A
    missed component of half a step lifts the residual's RMS above the floor: counted, failed."""
    from sysid.results.residual_analysis import ResidualAnalysis

    q = 1e-3
    y = 0.01 * np.sin(2 * np.pi * 3 * t)
    logged = np.round((y + q / 20 * np.random.default_rng(4).normal(size=N)) / q) * q
    floor = q / np.sqrt(12.0)
    right = analyse_output("log", "strain1", logged - y, {"V1": CHIRP}, floor=floor)
    assert right.at_resolution and not right.white
    assert ResidualAnalysis([right]).passed and right.problems() == []
    missed = y + 0.5 * q * np.sin(2 * np.pi * 40 * t)
    wrong = analyse_output("log", "strain1", logged - missed, {"V1": CHIRP}, floor=floor)
    assert not wrong.at_resolution and not wrong.white
    assert not ResidualAnalysis([wrong]).passed and wrong.problems()
    # Without a floor (none known) nothing is set aside.
    assert not analyse_output("log", "strain1", logged - y, {"V1": CHIRP}).at_resolution


def test_after_a_robust_loss_spikes_do_not_decide_the_tests_and_missed_dynamics_still_do():
    """0.5 % spikes of 10-40 sigma in white noise: raw, they fail the independence test of a
    smooth input in a sixth of the draws, not 1 %; clipped at `ROBUST_CLIP` robust sigmas (what a robust
    fit's residuals are tested as) the tests hold their level, and a residual driven by the
    input still fails."""
    from sysid.results.residual_analysis import ROBUST_CLIP, clipped

    rng = np.random.default_rng(5)
    draws, raw_pass, clipped_white, clipped_independent, missed = 60, 0, 0, 0, 0
    for _ in range(draws):
        e = rng.normal(size=N)
        idx = rng.choice(N, size=N // 200, replace=False)
        e[idx] += rng.choice([-1, 1], idx.size) * rng.uniform(10, 40, idx.size)
        raw_pass += cross_correlation_test(e, CHIRP).passed
        c = clipped(e)
        assert np.max(np.abs(c - np.median(e))) <= ROBUST_CLIP * 1.5  # the robust sigma is near 1
        clipped_white += autocorrelation_test(c).passed
        clipped_independent += cross_correlation_test(c, CHIRP).passed
        missed += cross_correlation_test(clipped(e + 0.6 * np.roll(CHIRP, 4)), CHIRP).passed
    print(f"raw independent {raw_pass}/{draws}; clipped white {clipped_white}, independent {clipped_independent}; "
          f"missed dynamics passed {missed}")
    assert raw_pass <= draws - 6  # measured: 50 of 60 passed
    assert clipped_white >= draws - 3 and clipped_independent >= draws - 3
    assert missed == 0
    gaps = np.full(N, np.nan)
    assert np.all(np.isnan(clipped(gaps)))  # nothing measured: nothing to clip


def test_the_verdict_holds_its_level_for_all_tests_together():
    """Four white residuals against two chirps: 12 tests. Each at 99 % (`resid`'s per-plot
    level) some test fails a right model in about 11 % of the logs; taken at 0.99^(1/12)
    (what `analyse_logs` counts and sets) the verdict fails it in about 1 %."""
    from sysid.data.logs import Log
    from sysid.results.residual_analysis import CONFIDENCE, _chi2_quantile, analyse_logs, test_confidence

    rng = np.random.default_rng(6)
    piezo = np.stack([CHIRP, np.roll(CHIRP, 37)], axis=1)
    names = ("w1_tip", "w2_tip", "strain1", "strain2")
    noise = 1e-6 * rng.normal(size=(N, len(names)))  # within each column's physical range
    log = Log("right.csv", t, piezo, None, {n: noise[:, j] for j, n in enumerate(names)})
    analysis = analyse_logs([log], [np.zeros((N, len(names)))])
    each = CONFIDENCE ** (1 / 12)
    assert analysis.n_tests == 12 and analysis.each_confidence == pytest.approx(each)
    assert analysis.outputs[0].autocorrelation.threshold == pytest.approx(_chi2_quantile(MAX_LAG, each))
    assert "for its 12 tests together" in analysis.summary and analysis.to_json()["residual_analysis"]["tests"] == 12
    assert test_confidence(1) == CONFIDENCE
    draws, per_test_failed, verdict_failed = 100, 0, 0
    inputs = {"V1": piezo[:, 0], "V2": piezo[:, 1]}
    for _ in range(draws):
        residuals = rng.normal(size=(len(names), N))
        tests = [analyse_output("right.csv", n, e, inputs, confidence=each) for n, e in zip(names, residuals)]
        verdict_failed += not all(o.white and o.independent for o in tests)
        per_test_failed += any(c.statistic > _chi2_quantile(c.dof) for o in tests
                               for c in [o.autocorrelation, *o.cross.values()])
    print(f"right model failed: each test at 99 % {per_test_failed}/{draws}, "
          f"the 12 together at 99 % {verdict_failed}/{draws}")
    assert verdict_failed <= 4 and per_test_failed >= 5
