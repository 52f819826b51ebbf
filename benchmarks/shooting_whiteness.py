"""Are the residuals of a multiple-shooting fit of a balancing log white?

    python benchmarks/shooting_whiteness.py [--t1 6 --rate 1000 --modes 2 --segment 0.5] [--dir /tmp/whiteness]

The log is made independently of the fit's path: the `balance` scenario (digital LQR at
200 Hz, motor dither, piezo chirps) simulated at `rtol 1e-10, atol 1e-14` with the
parameters of `benchmarks/shooting.py` (away from the defaults), sampled at `--rate`, and
white Gaussian noise of 1.5 % of each output's standard deviation added (as `tests/daq.py`
does). The clean outputs and the noise are kept (`DIR/log.npz`), so that the Ljung-Box
statistic of the noise alone is known for every column.

The fit is `benchmarks/shooting.py`'s (`K_t, K_B, zeta, gamma` free, held voltages,
multiple shooting, segments of `--segment` s); its residuals (log minus stitched
segments) are written to `DIR/fit.npz`. Printed, one JSON line: each estimate's error in
standard errors, the residual analysis's verdict and diagnosis lines (as `twfbip fit`
prints them), each output's Ljung-Box Q (residual and noise alone, threshold), the
RMS of the residual's slow part (a 25-sample moving mean) in noise sigmas, the first-guess
noise sigmas against the true ones, and the largest residuals in noise sigmas with the
phase of their sample against the controller's ticks.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import numpy as np

from shooting import NOISE, OUTPUTS, TRUTH, truth_params  # noqa: E402

TICK_HZ = 200.0  # the balance scenario's controller rate


def make_log(folder, t1, rate, n, seed=0):
    """The noisy log (`folder/log.csv`) and its clean outputs and noise (`folder/log.npz`)."""
    import twfbip_jax as tj
    from sysid.data.logs import write_log
    from twfbip_jax.control.digital import simulate_digital

    csv, npz = os.path.join(folder, "log.csv"), os.path.join(folder, "log.npz")
    if os.path.exists(csv) and os.path.exists(npz):
        return csv, dict(np.load(npz))
    scenario = tj.SCENARIOS["balance"]
    t = np.arange(int(round(t1 * rate)) + 1) / rate
    tight = tj.SolverOptions.from_names("tsit5", rtol=1e-10, atol=1e-14, max_steps=400_000)
    sim = simulate_digital(truth_params(n), scenario.piezo(t1), scenario.controller(tj.Params.paper(n), t1),
                           options=tight, ts=t, y0=tj.full_state(tj.Robot(), n, dict(scenario.initial)))
    assert bool(np.all(np.asarray(sim.valid))), "the log's simulation failed"
    clean = np.asarray(tj.output_columns(sim, OUTPUTS))
    noise = np.random.default_rng(seed).normal(size=clean.shape) * NOISE * clean.std(axis=0)
    write_log(csv, t, {k: clean[:, j] + noise[:, j] for j, k in enumerate(OUTPUTS)},
              piezo=np.asarray(sim.piezo_voltage), motor=np.asarray(sim.motor_voltage))
    data = dict(t=t, clean=clean, noise=noise, sigma=NOISE * clean.std(axis=0))
    np.savez(npz, **data)
    return csv, data


def fit_log(csv, folder, n, segment_s):
    """The multiple-shooting fit; residuals and estimates to `folder/fit.npz`."""
    import twfbip_jax as tj
    from sysid.data.logs import load_log
    from sysid.problem.experiment import Experiment
    from sysid.problem.free import build_free
    from sysid.problem.noise import first_guess
    from sysid.shooting import multiple as shooting

    started = time.perf_counter()
    exp = Experiment(load_log(csv), model=tj.Model(), n_modes=n)
    free = build_free("K_t,K_B,zeta,gamma", [exp])
    fit = shooting.fit([exp], free, segment_s, hold=True, progress=True)
    result = shooting.summarize(fit, [exp])
    wall = time.perf_counter() - started
    stitched = shooting.stitched(fit, [exp])[0]
    names = exp.log.output_names
    measured = np.stack([exp.log.outputs[k] for k in names], axis=1)
    guess = first_guess(exp)
    truth = truth_params(n)
    true = np.concatenate([[TRUTH["K_t"], TRUTH["K_B"]], np.ravel(truth.zeta), np.ravel(truth.gamma)])
    # The residual analysis and diagnoses as `twfbip fit` makes them (`sysid.fitting._finish`).
    from sysid.problem.noise import resolution
    from sysid.results.residual_analysis import analyse_logs

    analysis = analyse_logs([exp.log], [stitched], floors=[{k: resolution(exp, k) for k in names}])
    out = dict(names=np.array(names), residual=measured - stitched, adequate=analysis.adequate,
               analysis=np.array(analysis.summary), diagnoses=np.array([d.message for d in analysis.diagnoses]), simulated=stitched, labels=np.array(result.labels),
               values=result.values, stderr=result.stderr, true=true, wall=wall, max_defect=fit.max_defect,
               rounds=np.array([(mu, it, dm) for mu, it, dm, _, _ in fit.rounds]),
               first_guess=np.array([guess[k] for k in names]),
               segment_states=np.asarray(fit.solution.s) * np.asarray(fit.problem.state_scale),
               state_scale=np.asarray(fit.problem.state_scale))
    np.savez(os.path.join(folder, "fit.npz"), **out)
    return out


def moving_mean(x, w=25):
    return np.convolve(x, np.ones(w) / w, mode="same")


def analyse(log, fit, rate):
    from sysid.results.residual_analysis import autocorrelation_test

    names = [str(k) for k in fit["names"]]
    order = [list(OUTPUTS).index(k) for k in names]
    sigma = log["sigma"][order]
    noise = log["noise"][:, order]
    residual = fit["residual"]
    t = log["t"]
    phase = np.round((t * TICK_HZ) % 1.0 * rate / TICK_HZ).astype(int)  # samples since the last tick
    row = dict(wall_s=round(float(fit["wall"]), 1), max_defect=float(fit["max_defect"]),
               adequate=bool(fit["adequate"]), analysis=str(fit["analysis"]),
               diagnoses=[str(d) for d in fit["diagnoses"]],
               rounds=fit["rounds"].tolist(),
               error_in_stderr=dict(zip([str(k) for k in fit["labels"]],
                                        np.round((fit["values"] - fit["true"]) / fit["stderr"], 2).tolist())))
    q, slow, guess, worst = {}, {}, {}, {}
    for j, k in enumerate(names):
        test = autocorrelation_test(residual[:, j])
        q[k] = dict(residual=round(test.statistic, 1), noise=round(autocorrelation_test(noise[:, j]).statistic, 1),
                    threshold=round(test.threshold, 1))
        model_error = residual[:, j] - noise[:, j]  # what the fit leaves beside the noise
        slow[k] = dict(residual=round(float(np.std(moving_mean(residual[:, j]))) / sigma[j], 3),
                       model_error_rms=round(float(np.std(model_error)) / sigma[j], 3))
        guess[k] = round(float(fit["first_guess"][j] / sigma[j]), 2)
        i = np.argsort(-np.abs(residual[:, j]))[:5]
        worst[k] = [(round(float(residual[m, j] / sigma[j]), 1), int(m), int(phase[m])) for m in i]
    row.update(ljung_box=q, slow_rms_sigma=slow, first_guess_over_true=guess, largest=worst)
    return row


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--t1", type=float, default=6.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--modes", type=int, default=2)
    ap.add_argument("--segment", type=float, default=0.5)
    ap.add_argument("--dir", default="/tmp/twfbip_whiteness")
    ap.add_argument("--refit", action="store_true", help="fit again even if DIR/fit.npz exists")
    a = ap.parse_args(argv)
    os.makedirs(a.dir, exist_ok=True)
    csv, log = make_log(a.dir, a.t1, a.rate, a.modes)
    path = os.path.join(a.dir, "fit.npz")
    fit = dict(np.load(path)) if os.path.exists(path) and not a.refit else fit_log(csv, a.dir, a.modes, a.segment)
    print(json.dumps(analyse(log, fit, a.rate)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
