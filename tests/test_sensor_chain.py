"""Fits through real sensor chains, on clamped-rig logs the fit did not make.

The truth is simulated at tight tolerance under a chirp; its clean outputs pass through a
sensor chain written here, independently of `sysid.problem.measurement`: an exact delay
(a second tight solve at the delayed times, not an interpolation), a gain, an offset, a
drift, a quantiser and a spike injector (a laser losing its target), then Gaussian noise.
One defect at a time and all together: with the terms free, every physical estimate and
every term is within 3 standard errors of the truth; without them the fit is inadequate
and the diagnosis names the term. A robust loss keeps the estimates within 3 standard
errors of the truth under 0.5 % spikes of 10-40 sigma, and on a log without spikes it
lands within 0.1 standard errors of least squares.

Three compiled fits serve every log (the free sets `PHYSICS`, `TERMS`, `TERMS_DELAY`):
the logs share one shape, and the sigmas and the robust weights are runtime arrays.
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import twfbip_jax as tj
from daq import TIGHT
from sysid import Experiment, Problem, build_free, fit_noise, levenberg_marquardt, load_log, start_points, summarize, write_log
from sysid.problem.noise import resolution
from sysid.problem.robust import Loss
from sysid.results.residual_analysis import analyse_logs
from twfbip_jax.structure.outputs import output_columns

CLAMPED = tj.Model(rig=tj.Clamped())
OUTPUTS = ("w1_tip", "w2_tip", "strain1", "strain2")
T = np.arange(1000) / 500.0  # 2 s at 500 Hz
NOISE = 0.01  # of each output's spread
PHYSICS = "zeta,gamma"
TERMS = PHYSICS + ",offset.w1_tip,gain.strain1,offset.strain1,drift.w2_tip"
TERMS_DELAY = PHYSICS + ",offset.w1_tip,gain.strain1,offset.strain1,delay.w1_tip"
# The sensor chain's true terms when a log has them.
DELAY, OFFSET_W1, GAIN_S1, OFFSET_S1, DRIFT_W2 = 0.0046, 4e-6, 1.06, 2e-8, 3e-6
TIMES: dict[str, float] = {}


def make_truth_runs():
    """The truth's clean outputs at the sample times and at the times a 4.6 ms latency shows
    (also `benchmarks/sensor_chain.py`'s logs)."""
    p = tj.Params.paper(1)
    truth = p.replace(zeta=np.asarray(p.zeta) * 1.3, gamma=np.asarray(p.gamma) * 0.85)
    chirp = tj.LinearChirp([1.0, 0.8], 2.0, 60.0, T[-1])
    V = np.asarray(jax.vmap(chirp)(jnp.asarray(T)))
    piezo = tj.Sampled(T, V, "spline")  # as the fit reads the logged chirp (`auto`)

    def clean(ts):
        sim = tj.simulate(truth, piezo, tj.NoMotor(), model=CLAMPED, options=TIGHT, ts=ts, check=True,
                          fields=tj.fields_for(OUTPUTS))
        return np.asarray(output_columns(sim, OUTPUTS))

    y = clean(T)
    late = T >= DELAY
    delayed = np.empty_like(y)
    delayed[late] = clean(T[late] - DELAY)
    delayed[~late] = y[0]  # the rig at rest before the first sample
    return truth, V, y, delayed


@pytest.fixture(scope="module")
def truth_runs():
    return make_truth_runs()


def sensor_log(path, truth_runs, *, delay=False, offset=False, gain=False, drift=False, spikes=False,
               quantum=False, seed=0, lag=0, offset_scale=1.0, quantum_sigmas=2.0):
    """A log through the named defects (the laser w1_tip: delay, offset, spikes; the strain
    gauge strain1: gain, bridge offset; the laser w2_tip: drift; both gauges quantised).
    `lag`: instead of `delay`, a latency of that many whole samples (exact: the truth's own
    samples, shifted); `quantum_sigmas`: the gauges' ADC step in noise sigmas."""
    _, V, y, delayed = truth_runs
    spread = y.std(axis=0)
    logged = y.copy()
    if delay:  # the laser's latency; the other columns are on time
        logged[:, 0] = delayed[:, 0]
    if lag:
        logged[:, 0] = np.concatenate([np.full(lag, y[0, 0]), y[:-lag, 0]])
    # The gauge factor scales the strain, not the bridge's imbalance: the gain acts before
    # the offset is added (the measurement model's `gain * y + offset`).
    if gain:
        logged[:, 2] *= GAIN_S1
    if offset:
        logged[:, 0] += offset_scale * OFFSET_W1
        logged[:, 2] += offset_scale * OFFSET_S1
    if drift:
        logged[:, 1] += DRIFT_W2 * (T - T[0])
    rng = np.random.default_rng(seed)
    logged += rng.normal(size=y.shape) * NOISE * spread
    if quantum:  # a coarse ADC on the gauges: by default a step of 2 noise sigmas (the noise dithers it)
        q = quantum_sigmas * NOISE * spread[2:]
        logged[:, 2:] = np.round(logged[:, 2:] / q) * q
    if spikes:  # 0.5 % of the laser's samples lose the target, 10-40 sigma out
        idx = rng.choice(len(T), size=len(T) // 200, replace=False)
        logged[idx, 0] += rng.choice([-1, 1], idx.size) * rng.uniform(10, 40, idx.size) * NOISE * spread[0]
    write_log(path, T, {n: logged[:, j] for j, n in enumerate(OUTPUTS)}, piezo=V)
    return str(path)


def fit(path, spec, loss=None, key=None, tol=0.1):
    """The fit of one log; `tol`: the Levenberg-Marquardt stop in standard errors (a runtime
    value: no new compile)."""
    log = load_log(path)
    exp = Experiment(log, model=CLAMPED, n_modes=1)
    free = build_free(spec, [exp])
    started = time.perf_counter()
    problem, out, noise = fit_noise(Problem.build([exp], free), [exp], start_points(len(free)),
                                    lambda p, z: levenberg_marquardt(p, z, tol=tol), Loss.parse(loss))
    result = summarize(problem, [exp], out, noise_model=True, loss=Loss.parse(loss))
    TIMES[key or f"{path} {spec} {loss}"] = time.perf_counter() - started
    floors = [{n: resolution(exp, n) for n in log.output_names}]
    terms = [e.name for e in free.elements if e.is_measurement]
    analysis = analyse_logs([log], result.simulated, floors=floors, free=terms, robust=Loss.parse(loss).robust)
    assert out.converged, out.message
    return result, analysis, noise


def errors(result, truth, terms=None):
    """Each estimate's error in standard errors: physical ones against `truth`, terms against `terms`."""
    out = {}
    for label, v, s in zip(result.labels, result.values, result.stderr):
        e = next(e for e in result.problem.free.elements if e.label == label)
        if e.is_measurement:
            want = (terms or {}).get(e.name, {"gain": 1.0}.get(e.name.split(".")[0], 0.0))
        else:
            want = float(np.asarray(getattr(truth, e.name))[e.index])
        out[label] = (v - want) / s
    return out


CASES = {
    "offset": (dict(offset=True), TERMS, {"offset.w1_tip": OFFSET_W1, "offset.strain1": OFFSET_S1}, {"offset"}),
    "gain": (dict(gain=True), TERMS, {"gain.strain1": GAIN_S1}, {"gain"}),
    "drift": (dict(drift=True), TERMS, {"drift.w2_tip": DRIFT_W2}, {"drift"}),
    "delay": (dict(delay=True), TERMS_DELAY, {"delay.w1_tip": DELAY}, {"delay"}),
}


@pytest.mark.parametrize("case", list(CASES))
def test_one_defect(case, truth_runs, tmp_path):
    defects, spec, terms, named = CASES[case]
    truth = truth_runs[0]
    path = sensor_log(tmp_path / f"{case}.csv", truth_runs, seed=11, **defects)
    result, analysis, _ = fit(path, spec, key=f"{case}: with terms")
    err = errors(result, truth, terms)
    print(f"{case} with terms ({TIMES[f'{case}: with terms']:.1f} s): errors in stderr",
          {k: round(float(v), 2) for k, v in err.items()})
    assert all(abs(v) < 3 for v in err.values()), err
    assert analysis.adequate, analysis.summary
    # Without the terms: inadequate, and the diagnosis names the defect.
    bare, analysis, _ = fit(path, PHYSICS, key=f"{case}: without terms")
    print(f"{case} without terms ({TIMES[f'{case}: without terms']:.1f} s): errors in stderr",
          {k: round(float(v), 2) for k, v in errors(bare, truth).items()})
    for d in analysis.diagnoses:
        print("  diagnosis:", d.message)
    assert not analysis.adequate
    assert named <= {d.term for d in analysis.diagnoses}, analysis.summary
    assert not {d.term for d in analysis.diagnoses} & ({"spikes", "delay"} - named), analysis.summary


def test_spikes_robust_loss_and_diagnosis(truth_runs, tmp_path):
    truth = truth_runs[0]
    clean = sensor_log(tmp_path / "clean.csv", truth_runs, seed=21)
    spiky = sensor_log(tmp_path / "spikes.csv", truth_runs, spikes=True, seed=21)
    # Converged to 0.01 standard errors: the comparison with the robust fits below is at 0.1.
    ls, analysis, _ = fit(clean, PHYSICS, key="clean: least squares", tol=0.01)
    assert analysis.adequate, analysis.summary
    bare, analysis, _ = fit(spiky, PHYSICS, key="spikes: least squares")
    print("spikes, least squares: errors in stderr", {k: round(float(v), 2) for k, v in errors(bare, truth).items()})
    for d in analysis.diagnoses:
        print("  diagnosis:", d.message)
    assert "spikes" in {d.term for d in analysis.diagnoses}, analysis.summary
    for loss in ("huber", "cauchy"):
        robust, analysis, noise = fit(spiky, PHYSICS, loss, key=f"spikes: {loss}")
        err = errors(robust, truth)
        print(f"spikes, {loss} ({TIMES[f'spikes: {loss}']:.1f} s, {noise.rounds} rounds): errors in stderr",
              {k: round(float(v), 2) for k, v in err.items()}, noise.outliers.summary)
        assert all(abs(v) < 3 for v in err.values()), err
        # The tests see the residual clipped (residual_analysis.ROBUST_CLIP): the spikes the
        # loss down-weighted do not fail a right model.
        assert analysis.adequate, analysis.summary
        found = noise.outliers.rows[0][0]
        assert len(found) >= 4 and noise.outliers.rows[0][1].size == 0, noise.outliers.summary
    # Without spikes a robust loss costs little: huber:2.5 within 0.1 stderr of least squares
    # (the default K = 1.345 keeps 95 % efficiency, which leaves about 0.23 stderr between them).
    for loss, bound in (("huber:2.5", 0.1), ("huber", 0.75)):
        robust, _, _ = fit(clean, PHYSICS, loss, key=f"clean: {loss}", tol=0.01)
        diff = (robust.values - ls.values) / ls.stderr
        print(f"clean, {loss} - least squares in stderr: {np.round(diff, 3)}; stderr ratio "
              f"{np.round(robust.stderr / ls.stderr, 3)}")
        assert np.all(np.abs(diff) < bound), diff
        np.testing.assert_allclose(robust.stderr, ls.stderr, rtol=0.15)


def test_all_defects_together(truth_runs, tmp_path):
    truth = truth_runs[0]
    path = sensor_log(tmp_path / "all.csv", truth_runs, delay=True, offset=True, gain=True, spikes=True, quantum=True,
                      seed=31)
    terms = {"offset.w1_tip": OFFSET_W1, "offset.strain1": OFFSET_S1, "gain.strain1": GAIN_S1, "delay.w1_tip": DELAY}
    result, analysis, noise = fit(path, TERMS_DELAY, "huber", key="all: with terms, huber")
    err = errors(result, truth, terms)
    print(f"all defects, terms and huber ({TIMES['all: with terms, huber']:.1f} s): errors in stderr",
          {k: round(float(v), 2) for k, v in err.items()}, noise.outliers.summary)
    assert all(abs(v) < 3 for v in err.values()), err
    bare, analysis, _ = fit(path, PHYSICS, key="all: without terms")
    print(f"all defects, without terms ({TIMES['all: without terms']:.1f} s): errors in stderr",
          {k: round(float(v), 2) for k, v in errors(bare, truth).items()})
    for d in analysis.diagnoses:
        print("  diagnosis:", d.message)
    named = {(d.term, d.output) for d in analysis.diagnoses}
    assert {("delay", "w1_tip"), ("spikes", "w1_tip"), ("offset", "w1_tip"), ("offset", "strain1")} <= named, \
        analysis.summary
    # Without the terms, beam 1's coupling gamma[0] scales both w1_tip and strain1: the bare
    # fit sees only their ratio, and puts it on the column its weights favour (here gamma[0]
    # follows strain1 and w1_tip shows a gain of 1 / 1.06).
    assert named & {("gain", "w1_tip"), ("gain", "strain1")}, analysis.summary
    assert not analysis.adequate


def test_a_long_latency_starts_where_the_data_put_it(truth_runs, tmp_path):
    """A 16 ms latency on the laser (a period of the chirp's top): `sysid.fit` starts the delay
    at the lag the data put it (`sensor_starts`, not the default one sample interval), and
    every estimate is within 3 standard errors of the truth. (Where the default start fails,
    on a strain gauge dominated by the second mode: `benchmarks/delay_search.py`.)"""
    import sysid

    lag = 8
    truth, delay = truth_runs[0], lag * float(T[1] - T[0])
    path = sensor_log(tmp_path / "late.csv", truth_runs, offset=True, gain=True, lag=lag, seed=51)
    terms = {"offset.w1_tip": OFFSET_W1, "offset.strain1": OFFSET_S1, "gain.strain1": GAIN_S1, "delay.w1_tip": delay}
    result = sysid.fit([path], TERMS_DELAY, sysid.FitSettings(model=CLAMPED, n_modes=1))
    searched = result.extra["sensor_starts"]["delay.w1_tip"]
    err = errors(result, truth, terms)
    print(f"searched start {searched}; errors in stderr", {k: round(float(v), 2) for k, v in err.items()})
    assert searched["adopted"] and abs(searched["value"] - delay) < 0.5e-3, searched
    assert searched["rss_ratio"] < 0.1, searched
    assert all(abs(v) < 3 for v in err.values()), err
    assert result.extra["adequate"], result.extra["adequacy"]
    # The offsets start at the log's mean less the simulation's (its least-squares value there).
    for name in ("offset.w1_tip", "offset.strain1"):
        start = result.extra["sensor_starts"][name]["value"]
        print(f"{name} starts at {start:.4g} (truth {terms[name]:.4g}, estimate {result.estimate(name):.4g})")
        assert abs(start - terms[name]) < 0.2 * abs(terms[name]), (name, start)
    # An initial guess is kept as given: nothing is started (nor simulated).
    from sysid.problem.sensor_starts import start_sensor_terms

    exp = Experiment(load_log(path), model=CLAMPED, n_modes=1)
    free = build_free(TERMS_DELAY, [exp])
    kept, starts = start_sensor_terms([exp], free, {"delay.w1_tip": 0.002, "offset.w1_tip": 0.0, "offset.strain1": 0.0})
    assert starts == [] and kept is free


def test_offsets_far_above_the_signal_start_at_the_data(truth_runs, tmp_path):
    """Offsets 10,000 times the truth's (a zero error far above the signal): from zero
    Levenberg-Marquardt, moving an unknown three scales per iteration,
    runs out of iterations; started at the data's offset (`sensor_starts`) it converges and every
    value is within 3 standard errors."""
    import sysid

    truth = truth_runs[0]
    path = sensor_log(tmp_path / "far.csv", truth_runs, offset=True, gain=True, seed=61, offset_scale=1e4)
    terms = {"offset.w1_tip": 1e4 * OFFSET_W1, "offset.strain1": 1e4 * OFFSET_S1, "gain.strain1": GAIN_S1}
    settings = sysid.FitSettings(model=CLAMPED, n_modes=1)
    result = sysid.fit([path], TERMS, settings)
    err = errors(result, truth, terms)
    print("offsets x1e4, started at the data: errors in stderr", {k: round(float(v), 2) for k, v in err.items()},
          "iterations", result.iterations)
    assert all(abs(v) < 3 for v in err.values()), err
    with pytest.raises(sysid.FitError, match="did not converge"):
        sysid.fit([path], TERMS, dataclasses.replace(settings, init={"offset.w1_tip": 0.0, "offset.strain1": 0.0}))


def test_the_delay_search_finds_a_lag_between_samples():
    """`lag_scores` on a signal of its own: a two-tone signal 23.4 samples late, scaled, offset and
    noisy; the parabola's vertex puts the lag within a tenth of a sample."""
    from sysid.problem.sensor_starts import _refined, lag_scores

    t = np.arange(2000) / 1000.0
    signal = lambda s: np.sin(2 * np.pi * 13 * s) + 0.5 * np.sin(2 * np.pi * 71 * s + 1.0)
    logged = 0.8 * signal(t - 0.0234) + 0.3 + 0.01 * np.random.default_rng(3).normal(size=t.size)
    logged[::37] = np.nan  # missing samples are left out
    lags = np.arange(60) / 1000.0
    rss, slope = lag_scores(t, logged, signal(t), lags)
    j = int(np.argmin(rss))
    assert j == 23 and slope[j] == pytest.approx(0.8, rel=0.02)
    assert abs(_refined(lags, rss, j) - 0.0234) < 1e-4
    # A negative slope (half a period off) is not a gain: `start_sensor_terms` skips such lags.
    rss, slope = lag_scores(t, -logged, signal(t), lags)
    assert slope[23] < 0


def test_command_line_fit_and_compare_through_the_chain(truth_runs, tmp_path, capsys):
    """`twfbip fit --free ...,delay.w1_tip,... --loss huber` (the compiled fit of the tests above),
    the terms in the JSON under their names, the outliers marked; `twfbip compare` simulates
    through the fitted chain."""
    import json

    from twfbip_cli.main import main

    path = sensor_log(tmp_path / "rig.csv", truth_runs, delay=True, offset=True, gain=True, spikes=True, seed=41)
    (tmp_path / "rig.json").write_text(json.dumps({"rig": "clamped", "channels": {"strain2": {"quantum": 1e-12}}}))
    out, fig = tmp_path / "fit.json", tmp_path / "fit.png"
    started = time.perf_counter()
    rc = main(["fit", path, "--modes", "1", "--free", TERMS_DELAY, "--loss", "huber", "--out", str(out),
               "--plot", str(fig), "--quiet"])
    TIMES["command line: with terms, huber"] = time.perf_counter() - started
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    data = json.loads(out.read_text())
    for name in ("delay.w1_tip", "offset.w1_tip", "gain.strain1", "offset.strain1"):
        assert name in data["estimates"] and name in data["stderr"] and name in data["correlation"]["labels"]
        assert len(data["ci95"][name]) == 2
    assert abs(data["estimates"]["delay.w1_tip"] - DELAY) < 3 * data["stderr"]["delay.w1_tip"]
    assert data["measurement"]["gain.strain1"] == data["estimates"]["gain.strain1"]
    robust = data["robust"]["logs"][0]["w1_tip"]
    assert robust["outliers"] >= 4 and data["robust"]["loss"] == "huber:1.345", data["robust"]
    assert "robust loss huber:1.345: outliers" in captured.out and fig.stat().st_size > 0
    assert data["residual_analysis"]["diagnosis"] == [], data["residual_analysis"]["diagnosis"]
    cmp = tmp_path / "cmp.json"
    rc = main(["compare", str(out), path, "--json", str(cmp)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    compared = json.loads(cmp.read_text())
    for name, pct in data["fit_percent"].items():
        assert compared["fit_percent"][name] == pytest.approx(pct, abs=0.5), (name, compared["fit_percent"])
    print("times [s]:", {k: round(v, 1) for k, v in TIMES.items()})
